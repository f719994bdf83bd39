"""Low-level sparse operations on numpy arrays: voxelization, kernel maps, downsampling.

This is the public face of `tenext.sparse.ops`; see there for the documentation.
"""

from __future__ import annotations

from tenext.sparse.ops import (
    COORD_MAX,
    COORD_MIN,
    KernelMap,
    downsample,
    kernel_map,
    kernel_offsets,
    voxelize,
    voxelize_with_counts,
)

__all__ = [
    "COORD_MAX",
    "COORD_MIN",
    "KernelMap",
    "downsample",
    "kernel_map",
    "kernel_offsets",
    "voxelize",
    "voxelize_with_counts",
]
