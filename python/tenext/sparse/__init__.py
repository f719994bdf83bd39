"""Sparse tensors and their operations (the engine under `tenext.nn`)."""

from __future__ import annotations

from tenext.sparse.conv import MapTensors, sparse_conv
from tenext.sparse.manager import CoordinateManager
from tenext.sparse.tensor import SparseTensor, cat

__all__ = ["CoordinateManager", "MapTensors", "SparseTensor", "cat", "sparse_conv"]
