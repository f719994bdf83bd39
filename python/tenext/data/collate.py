"""Batching labelled scans into one `SparseTensor` and the point labels the loss needs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from tenext.data.datasets import Scan
from tenext.sparse.tensor import SparseTensor

__all__ = ["Batch", "collate"]


@dataclass
class Batch:
    """One batch: the voxelized input and every point's binary label (-1 = ignored)."""

    input: SparseTensor
    labels: torch.Tensor | None
    scans: list[Scan]


def collate(scans: Sequence[Scan], voxel_size: float = 0.2) -> Batch:
    """Voxelize scans into one batched tensor (batch id = position in ``scans``)."""
    x = SparseTensor.from_points([s.points[:, :3] for s in scans], voxel_size)
    labels = None
    if all(s.labels is not None for s in scans):
        labels = torch.from_numpy(np.concatenate([s.labels for s in scans]).astype(np.int64))  # type: ignore[misc]
    return Batch(x, labels, list(scans))
