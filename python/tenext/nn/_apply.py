"""The one helper that lets per-voxel torch modules act on a `SparseTensor`'s features."""

from __future__ import annotations

from collections.abc import Callable

import torch

from tenext.sparse.tensor import SparseTensor


def apply_feats(fn: Callable[[torch.Tensor], torch.Tensor], x: SparseTensor) -> SparseTensor:
    """Return ``x`` with ``fn`` applied to its feature matrix (coordinates unchanged)."""
    if not isinstance(x, SparseTensor):
        raise TypeError(f"expected a SparseTensor, got {type(x).__name__}")
    return x.replace(fn(x.feats))
