"""Sparse convolution as an autograd function over a cached kernel map.

The reference path is gather-GEMM-scatter in torch: gather every pair's input row once, multiply
each offset's slice by its weight row, and scatter-add all products into the output once. That is
three large torch ops plus one small GEMM per offset, instead of three ops per offset. The backward
is exact: the same map read the other way for the features, and per-offset ``X^T @ dY`` for the
weights.

The fused path (`_FusedConv`) runs the same arithmetic in the Rust core for float32 tensors: an
output-stationary kernel that accumulates every output row in registers, one thread per block of
rows in a fixed order, so its results are identical at any thread count. Its plan (`ConvPlan`) is
built once per map and cached on `MapTensors`. Backend choice, in order:

- `set_conv_backend("torch" | "fused" | "auto")` if called (``None`` resets it);
- else the environment variable ``TENEXT_CONV_BACKEND`` (same values, read at each call);
- else ``"auto"``: fused for float32 CPU tensors when the core's kernels are vectorized
  (``tenext.build_info()["fused_conv"]``), torch otherwise.

``"fused"`` uses the Rust kernels for every float32 CPU call, even unvectorized; other dtypes
(float64 for gradcheck) always take the torch path, which stays the reference.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from tenext import _core
from tenext.sparse import ops as _ops
from tenext.sparse._timing import timed_map_build
from tenext.sparse.ops import KernelMap, indices_to_torch

__all__ = ["MapTensors", "fused_by_default", "get_conv_backend", "set_conv_backend", "sparse_conv"]

_BACKENDS = ("auto", "torch", "fused")
_backend_override: str | None = None
_FUSED_VECTORIZED: bool = bool(_core.build_info().get("fused_conv", False))


def set_conv_backend(backend: str | None) -> None:
    """Choose the sparse-convolution backend: ``"auto"``, ``"torch"`` or ``"fused"``; ``None`` resets.

    This takes precedence over the ``TENEXT_CONV_BACKEND`` environment variable.

    Examples
    --------
    >>> set_conv_backend("torch"); get_conv_backend()
    'torch'
    >>> set_conv_backend(None)
    """
    global _backend_override
    if backend is not None and backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS} or None, got {backend!r}")
    _backend_override = backend


def get_conv_backend() -> str:
    """The backend setting in force: the `set_conv_backend` value, else ``TENEXT_CONV_BACKEND``, else ``"auto"``."""
    if _backend_override is not None:
        return _backend_override
    env = os.environ.get("TENEXT_CONV_BACKEND", "auto").strip().lower() or "auto"
    if env not in _BACKENDS:
        raise ValueError(f"TENEXT_CONV_BACKEND must be one of {_BACKENDS}, got {env!r}")
    return env


@dataclass
class MapTensors:
    """A kernel map ready for both conv backends.

    It holds the core's int32 pairs, the per-offset slices in use, the fused kernels' plan and (built
    only if the torch backend runs) int64 index tensors.
    """

    _pairs_in: np.ndarray | None
    """int32 input row of every pair, grouped by offset (``None`` until `_pairs_fn` makes it)."""
    _pairs_out: np.ndarray | None
    """int32 output row of every pair."""
    offset_ptr: list[int]
    n_out: int
    active: list[tuple[int, int, int]] = field(default_factory=list)
    """(offset k, first pair, end pair) for every offset with at least one pair."""
    n_in: int | None = None
    """Number of input rows (needed by the fused path; ``None``: not known)."""
    _torch_idx: tuple[torch.Tensor, torch.Tensor] | None = field(default=None, repr=False)
    _plan: _core.ConvPlan | None = field(default=None, repr=False)
    _device_idx: dict[str, tuple[torch.Tensor, torch.Tensor]] = field(default_factory=dict, repr=False)
    _sub_of: tuple[MapTensors, list[int]] | None = field(default=None, repr=False)
    """(larger map, its offsets that make up this one): the plan is cut from that map's plan."""
    _pairs_fn: Callable[[], tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)
    """Makes the pairs on first use: a map cut from a larger one needs them only off the fused
    inference path (the torch backend, gradients by input row), so a forward never copies them."""

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        if self._pairs_in is None or self._pairs_out is None:
            if self._pairs_fn is None:
                raise ValueError("this map has neither pairs nor a way to make them")
            self._pairs_in, self._pairs_out = self._pairs_fn()
            self._pairs_fn = None
        return self._pairs_in, self._pairs_out

    @property
    def pairs_in(self) -> np.ndarray:
        """int32 input row of every pair, grouped by offset."""
        return self._pairs()[0]

    @property
    def pairs_out(self) -> np.ndarray:
        """int32 output row of every pair."""
        return self._pairs()[1]

    @classmethod
    def from_map(cls, kmap: KernelMap, n_out: int, n_in: int | None = None) -> MapTensors:
        """Wrap a `KernelMap` from the core (``n_in``: rows of the input set, for the fused path)."""
        ptr = [int(v) for v in kmap.offset_ptr]
        active = [(k, ptr[k], ptr[k + 1]) for k in range(len(ptr) - 1) if ptr[k + 1] > ptr[k]]
        return cls(kmap.in_idx, kmap.out_idx, ptr, n_out, active, n_in)

    @classmethod
    def from_plan(cls, offset_ptr: np.ndarray, plan: _core.ConvPlan, n_out: int) -> MapTensors:
        """Wrap a map built with its plan (`ops.kernel_map_plan`).

        The pairs are copied out of the plan only if something off the fused path asks for them.
        """
        ptr = [int(v) for v in offset_ptr]
        active = [(k, ptr[k], ptr[k + 1]) for k in range(len(ptr) - 1) if ptr[k + 1] > ptr[k]]
        return cls(None, None, ptr, n_out, active, plan.n_in, _plan=plan, _pairs_fn=plan.pairs)

    def _indices(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._torch_idx is None:  # inference on the fused path never needs these (2 x 8 B per pair)
            self._torch_idx = (indices_to_torch(self.pairs_in), indices_to_torch(self.pairs_out))
        return self._torch_idx

    @property
    def in_idx(self) -> torch.Tensor:
        """int64 input rows (for torch's index ops), converted on first use."""
        return self._indices()[0]

    @property
    def out_idx(self) -> torch.Tensor:
        """int64 output rows (for torch's index ops), converted on first use."""
        return self._indices()[1]

    def plan(self, n_in: int) -> _core.ConvPlan:
        """The fused kernels' plan of this map, built on first use and cached.

        A map cut from a larger one (``_sub_of``) takes its plan from that map's plan, which it then
        builds if needed (the larger map's own convolution uses it too).
        """
        if self._plan is None or self._plan.n_in != n_in:
            if self._sub_of is not None:
                big, rows = self._sub_of
                parent = big.plan(n_in)  # times itself: the timer does not nest
                with timed_map_build():
                    self._plan = parent.sub_kernel(rows)
            else:
                ptr = np.asarray(self.offset_ptr, dtype=np.int64)
                with timed_map_build():
                    self._plan = _ops.conv_plan(self.pairs_in, self.pairs_out, ptr, n_in, self.n_out)
        return self._plan

    def indices_on(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """``(in_idx, out_idx)`` on ``device`` (copied once per device: maps are built on the CPU)."""
        if device.type == "cpu":
            return self.in_idx, self.out_idx
        cached = self._device_idx.get(str(device))
        if cached is None:
            cached = self._device_idx[str(device)] = (self.in_idx.to(device), self.out_idx.to(device))
        return cached

    @property
    def n_pairs(self) -> int:
        """Number of (input, output) pairs."""
        return int(self.offset_ptr[-1]) if self.offset_ptr else 0


def _gemm_per_offset(rows: torch.Tensor, weight: torch.Tensor, m: MapTensors, transpose: bool) -> torch.Tensor:
    """Multiply each offset's slice of ``rows`` (P, A) by ``weight[k]`` (or its transpose)."""
    c_out = weight.shape[1] if transpose else weight.shape[2]
    prod = rows.new_empty((rows.shape[0], c_out))
    for k, lo, hi in m.active:
        w = weight[k].t() if transpose else weight[k]
        torch.mm(rows[lo:hi], w, out=prod[lo:hi])
    return prod


class _GatherGemmScatter(torch.autograd.Function):
    @staticmethod
    def forward(ctx, feats: torch.Tensor, weight: torch.Tensor, m: MapTensors) -> torch.Tensor:  # noqa: ANN001
        out = feats.new_zeros((m.n_out, weight.shape[2]))
        if m.n_pairs:
            in_idx, out_idx = m.indices_on(feats.device)
            gathered = feats.index_select(0, in_idx)
            out.index_add_(0, out_idx, _gemm_per_offset(gathered, weight, m, transpose=False))
        ctx.save_for_backward(feats, weight)
        ctx.map = m
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):  # noqa: ANN001, ANN205
        feats, weight = ctx.saved_tensors
        m: MapTensors = ctx.map
        grad_feats = grad_weight = None
        if m.n_pairs == 0:
            if ctx.needs_input_grad[0]:
                grad_feats = torch.zeros_like(feats)
            if ctx.needs_input_grad[1]:
                grad_weight = torch.zeros_like(weight)
            return grad_feats, grad_weight, None
        grad_out = grad_out.contiguous()
        in_idx, out_idx = m.indices_on(feats.device)
        g = grad_out.index_select(0, out_idx)
        if ctx.needs_input_grad[0]:
            grad_feats = torch.zeros_like(feats)
            grad_feats.index_add_(0, in_idx, _gemm_per_offset(g, weight, m, transpose=True))
        if ctx.needs_input_grad[1]:
            x = feats.index_select(0, in_idx)
            grad_weight = torch.zeros_like(weight)
            for k, lo, hi in m.active:
                torch.mm(x[lo:hi].t(), g[lo:hi], out=grad_weight[k])
        return grad_feats, grad_weight, None


class _FusedConv(torch.autograd.Function):
    """The same convolution in the Rust core (float32): forward and both gradients fused."""

    @staticmethod
    def forward(ctx, feats: torch.Tensor, weight: torch.Tensor, m: MapTensors) -> torch.Tensor:  # noqa: ANN001
        plan = m.plan(int(feats.shape[0]))
        ctx.save_for_backward(feats, weight)
        ctx.plan = plan
        return _ops.fused_conv_forward(plan, feats, weight)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):  # noqa: ANN001, ANN205
        feats, weight = ctx.saved_tensors
        plan = ctx.plan
        grad_out = _ops.contiguous_f32(grad_out.to(torch.float32))  # once for both kernels
        grad_feats = grad_weight = None
        if ctx.needs_input_grad[0]:
            grad_feats = _ops.fused_conv_backward_features(plan, grad_out, weight)
        if ctx.needs_input_grad[1]:
            grad_weight = _ops.fused_conv_backward_weight(plan, feats, grad_out)
        return grad_feats, grad_weight, None


def _use_fused(feats: torch.Tensor, weight: torch.Tensor) -> bool:
    if feats.dtype != torch.float32 or feats.device.type != "cpu" or weight.device.type != "cpu":
        return False
    return fused_by_default()


def fused_by_default() -> bool:
    """Whether float32 CPU convolutions take the fused kernels under the backend setting in force.

    A new map is then best built with its plan (`MapTensors.from_plan`).
    """
    backend = get_conv_backend()
    return backend == "fused" or (backend == "auto" and _FUSED_VECTORIZED)


def sparse_conv(feats: torch.Tensor, weight: torch.Tensor, m: MapTensors) -> torch.Tensor:
    """``out[o] = sum over pairs (i, o, k) of feats[i] @ weight[k]``, differentiable in both inputs.

    float32 CPU tensors run in the fused Rust kernels (deterministic at any thread count), other
    dtypes in torch's gather-GEMM-scatter; see the module docs and `set_conv_backend`.

    Parameters
    ----------
    feats
        ``(N_in, C_in)`` input features.
    weight
        ``(K, C_in, C_out)`` kernel, row ``k`` for kernel offset ``k``.
    m
        The kernel map (`MapTensors`) between the input and output coordinate sets.

    Returns
    -------
    torch.Tensor
        ``(N_out, C_out)`` output features.
    """
    if feats.dim() != 2 or weight.dim() != 3 or feats.shape[1] != weight.shape[1]:
        raise ValueError(f"feats {tuple(feats.shape)} do not match weight (K, C_in, C_out) = {tuple(weight.shape)}: "
                         f"need (N, {weight.shape[1] if weight.dim() == 3 else 'C_in'})")
    if weight.shape[0] != len(m.offset_ptr) - 1:
        raise ValueError(f"weight has {weight.shape[0]} kernel rows but the map has {len(m.offset_ptr) - 1} offsets")
    if feats.dtype != weight.dtype:
        raise ValueError(f"feats dtype {feats.dtype} differs from weight dtype {weight.dtype}")
    if _use_fused(feats, weight):
        if not torch.is_grad_enabled():
            # nothing to record for autograd: call the kernel, not Function.apply's machinery
            return _ops.fused_conv_forward(m.plan(int(feats.shape[0])), feats, weight)
        return _FusedConv.apply(feats, weight, m)
    return _GatherGemmScatter.apply(feats, weight, m)


