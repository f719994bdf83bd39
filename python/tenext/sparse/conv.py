"""Sparse convolution as an autograd function over a cached kernel map.

The reference path is gather-GEMM-scatter in torch: gather every pair's input row once, multiply
each offset's slice by its weight row, and scatter-add all products into the output once. That is
three large torch ops plus one small GEMM per offset, instead of three ops per offset. The backward
is exact: the same map read the other way for the features, and per-offset ``X^T @ dY`` for the
weights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from tenext.sparse.ops import KernelMap, indices_to_torch

__all__ = ["MapTensors", "sparse_conv"]


@dataclass
class MapTensors:
    """A kernel map converted once for torch: int64 index tensors and the per-offset slices in use."""

    in_idx: torch.Tensor
    out_idx: torch.Tensor
    offset_ptr: list[int]
    n_out: int
    active: list[tuple[int, int, int]] = field(default_factory=list)
    """(offset k, first pair, end pair) for every offset with at least one pair."""

    @classmethod
    def from_map(cls, kmap: KernelMap, n_out: int) -> MapTensors:
        """Convert a `KernelMap` from the core."""
        ptr = [int(v) for v in kmap.offset_ptr]
        active = [(k, ptr[k], ptr[k + 1]) for k in range(len(ptr) - 1) if ptr[k + 1] > ptr[k]]
        return cls(indices_to_torch(kmap.in_idx), indices_to_torch(kmap.out_idx), ptr, n_out, active)

    @property
    def n_pairs(self) -> int:
        """Number of (input, output) pairs."""
        return int(self.in_idx.shape[0])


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
            gathered = feats.index_select(0, m.in_idx)
            out.index_add_(0, m.out_idx, _gemm_per_offset(gathered, weight, m, transpose=False))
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
        g = grad_out.index_select(0, m.out_idx)
        if ctx.needs_input_grad[0]:
            grad_feats = torch.zeros_like(feats)
            grad_feats.index_add_(0, m.in_idx, _gemm_per_offset(g, weight, m, transpose=True))
        if ctx.needs_input_grad[1]:
            x = feats.index_select(0, m.in_idx)
            grad_weight = torch.zeros_like(weight)
            for k, lo, hi in m.active:
                torch.mm(x[lo:hi].t(), g[lo:hi], out=grad_weight[k])
        return grad_feats, grad_weight, None


def sparse_conv(feats: torch.Tensor, weight: torch.Tensor, m: MapTensors) -> torch.Tensor:
    """``out[o] = sum over pairs (i, o, k) of feats[i] @ weight[k]``, differentiable in both inputs.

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
        raise ValueError(f"feats (N, {tuple(weight.shape)[1:2]}) does not match weight {tuple(weight.shape)}: got {tuple(feats.shape)}")
    if weight.shape[0] != len(m.offset_ptr) - 1:
        raise ValueError(f"weight has {weight.shape[0]} kernel rows but the map has {len(m.offset_ptr) - 1} offsets")
    if feats.dtype != weight.dtype:
        raise ValueError(f"feats dtype {feats.dtype} differs from weight dtype {weight.dtype}")
    return _GatherGemmScatter.apply(feats, weight, m)


