"""Per-voxel layers on `SparseTensor` features: linear, norms, activations, drop-path."""

from __future__ import annotations

import torch
from torch import nn

from tenext.nn import _fused
from tenext.nn._apply import apply_feats
from tenext.sparse import ops
from tenext.sparse.tensor import SparseTensor

__all__ = ["GELU", "BatchNorm", "DropPath", "LayerNorm", "Linear", "ReLU"]


class Linear(nn.Linear):
    """``torch.nn.Linear`` applied to every voxel's features (no kernel map)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Apply to ``x.feats`` (in the Rust core under inference, see `tenext.nn._fused`)."""
        if isinstance(x, SparseTensor) and _fused.use_fast_path(x.feats, self.weight):
            return x.replace(_fused.linear(x.feats, self))
        return apply_feats(super().forward, x)


class LayerNorm(nn.LayerNorm):
    """Per-voxel channel LayerNorm (``torch.nn.LayerNorm(C)`` on the feature matrix, eps 1e-5)."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Apply to ``x.feats`` (in the Rust core under inference, see `tenext.nn._fused`)."""
        return self.forward_act(x, None)

    def forward_act(self, x: SparseTensor, act: nn.Module | None) -> SparseTensor:
        """``act(LayerNorm(x))`` for a tenext activation ``act`` (or ``None``).

        Under inference it is one fused core pass when ``act`` is ReLU or the exact GELU.
        """
        params = _fused.norm_params(self)
        name = _fused.activation_name(act)
        if isinstance(x, SparseTensor) and params is not None and name is not None and _fused.use_fast_path(x.feats, params[0]):
            return x.replace(ops.fused_layer_norm(x.feats, *params, act=name))
        y = apply_feats(super().forward, x)
        return y if act is None else act(y)


class BatchNorm(nn.BatchNorm1d):
    """BatchNorm over all voxels of the batch, per channel."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Apply to ``x.feats``."""
        return apply_feats(super().forward, x)


class ReLU(nn.ReLU):
    """ReLU on the features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Apply to ``x.feats``."""
        return apply_feats(super().forward, x)


class GELU(nn.GELU):
    """GELU on the features."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Apply to ``x.feats``."""
        return apply_feats(super().forward, x)


class DropPath(nn.Module):
    """Stochastic depth for sparse features.

    As released, one Bernoulli keep-mask per voxel row (shared over channels), survivors scaled by
    ``1 / (1 - p)``. With ``per_sample=True`` the mask is drawn once per scan (batch index) instead,
    the classic stochastic depth. Identity in eval mode or with ``p == 0``.

    Args:
        p: drop probability in ``[0, 1)``.
        per_sample: draw one mask per scan instead of per voxel.
    """

    def __init__(self, p: float = 0.0, per_sample: bool = False) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"drop-path rate must be in [0, 1), got {p}")
        self.p = float(p)
        self.per_sample = per_sample

    def extra_repr(self) -> str:
        """Show the rate and the mode in ``repr``."""
        return f"p={self.p}, per_sample={self.per_sample}"

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Drop rows (or whole scans) of ``x.feats`` at random while training."""
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        f = x.feats
        if self.per_sample:
            batch = x.coords[:, 0].long()
            n = int(batch.max()) + 1 if batch.numel() else 0
            mask = torch.empty(n, 1, dtype=f.dtype, device=f.device).bernoulli_(keep)[batch]
        else:
            mask = torch.empty(f.shape[0], 1, dtype=f.dtype, device=f.device).bernoulli_(keep)
        return x.replace(f * mask / keep)
