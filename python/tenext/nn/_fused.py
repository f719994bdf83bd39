"""The inference fast path of the per-voxel layers: when it applies, and the fused calls themselves.

Under ``torch.no_grad()`` / ``torch.inference_mode()``, float32 CPU features on the fused conv
backend (`tenext.sparse.conv`), a Linear, a LayerNorm and the activation and residual add after it
run as one pass in the Rust core instead of up to four torch kernels. Besides the saved passes over
the feature matrix, the whole forward then stays on tenext's thread pool: torch's OpenMP workers,
which spin for a while after each torch kernel, no longer compete with it for the cores. With
gradients on, or another dtype or device, the torch modules run as usual; the results agree to
float32 rounding (tests compare both).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tenext.sparse import ops
from tenext.sparse.conv import _use_fused

ACTIVATIONS: dict[type, str] = {nn.ReLU: "relu", nn.GELU: "gelu"}


def use_fast_path(feats: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether the fused inference kernels apply: no autograd, float32 CPU, fused backend in force."""
    return not torch.is_grad_enabled() and _use_fused(feats, weight)


def activation_name(act: nn.Module | None) -> str | None:
    """``"identity"`` / ``"relu"`` / ``"gelu"`` for the activations the kernels fuse, else ``None``."""
    if act is None:
        return "identity"
    if isinstance(act, nn.GELU) and act.approximate != "none":
        return None
    return next((name for cls, name in ACTIVATIONS.items() if isinstance(act, cls)), None)


def norm_params(norm: nn.LayerNorm) -> tuple[torch.Tensor, torch.Tensor, float] | None:
    """``(gamma, beta, eps)`` of a LayerNorm over the last dimension, or ``None`` if the kernels cannot run it."""
    if len(norm.normalized_shape) != 1:
        return None
    c = norm.normalized_shape[0]
    gamma = norm.weight if norm.weight is not None else torch.ones(c)
    beta = norm.bias if norm.bias is not None else torch.zeros(c)
    return gamma, beta, float(norm.eps)


def transposed_weight(lin: nn.Linear) -> torch.Tensor:
    """``lin.weight.T`` as a contiguous ``(C_in, C_out)`` tensor (numpy's copy: torch's would run on its OpenMP pool)."""
    return torch.from_numpy(np.ascontiguousarray(lin.weight.detach().numpy().T))


def linear(feats: torch.Tensor, lin: nn.Linear, norm: nn.LayerNorm | None = None, act: str = "identity",
           residual: torch.Tensor | None = None, head: nn.Linear | None = None,
           more: torch.Tensor | None = None) -> torch.Tensor:
    """``act(norm(lin(feats))) + residual`` in one core pass (call only where `use_fast_path` holds).

    With ``head``, that result goes through the head Linear in the same pass and only the head's
    output is returned (the wide intermediate is never written out). With ``more``, the Linear's
    input is ``[feats, more]`` concatenated along the channels, without building it.
    """
    params = None if norm is None else norm_params(norm)
    if norm is not None and params is None:
        raise ValueError("the fused path needs a LayerNorm over the channel dimension")
    head_args = None if head is None else (transposed_weight(head), head.bias)
    weight_t = transposed_weight(lin)
    second = None
    if more is not None:
        split = feats.shape[1]
        if split + more.shape[1] != weight_t.shape[0]:
            raise ValueError(f"{lin} takes {weight_t.shape[0]} input channels, got {split} + {more.shape[1]}")
        weight_t, second = weight_t[:split], (more, weight_t[split:])
    return ops.fused_linear(feats, weight_t, lin.bias, norm=params, act=act, residual=residual, head=head_args, second=second)
