"""Brute-force references in plain Python (dicts over coordinate tuples), independent of the core.

Nothing here calls tenext: these are the definitions of DESIGN.md section 3 written as loops.
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def unit_offsets(k: int) -> list[tuple[int, int, int]]:
    """Kernel offsets in weight-row order: odd k centred, even k ``0..k-1``; z fastest."""
    if k % 2:
        h = (k - 1) // 2
        r = range(-h, h + 1)
    else:
        r = range(k)
    return list(itertools.product(r, r, r))


def kernel_map(
    in_coords: np.ndarray,
    out_coords: np.ndarray,
    k: int,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> tuple[list[tuple[int, int, int]], list[list[tuple[int, int]]]]:
    """Per offset, the ``(in, out)`` pairs sorted by out row.

    Convolution: ``c_in(i) = c_out(o) + step * d``; transposed: ``c_out(o) = c_in(i) + step * d``.
    """
    step = tensor_stride * dilation
    sign = -1 if transposed else 1
    index = {tuple(r): i for i, r in enumerate(in_coords.tolist())}
    assert len(index) == len(in_coords), "reference needs unique input rows"
    outs = out_coords.tolist()
    offsets = unit_offsets(k)
    pairs = []
    for dx, dy, dz in offsets:
        found = []
        for o, (b, x, y, z) in enumerate(outs):
            i = index.get((b, x + sign * step * dx, y + sign * step * dy, z + sign * step * dz))
            if i is not None:
                found.append((i, o))
        pairs.append(found)
    return offsets, pairs


def assert_map_equal(km: object, offsets: list, pairs: list[list[tuple[int, int]]]) -> None:
    """Assert a `tenext.ops.KernelMap` equals the reference exactly (layout, order, dtypes)."""
    kk = len(offsets)
    assert km.offsets.shape == (kk, 3)
    assert km.offsets.tolist() == [list(o) for o in offsets]
    counts = [len(p) for p in pairs]
    assert km.offset_ptr.shape == (kk + 1,)
    assert km.offset_ptr.tolist() == [0, *itertools.accumulate(counts)]
    assert km.in_idx.dtype == np.int32 and km.out_idx.dtype == np.int32
    assert km.in_idx.tolist() == [i for p in pairs for i, _ in p]
    assert km.out_idx.tolist() == [o for p in pairs for _, o in p]


def downsample(coords: np.ndarray, stride: int, tensor_stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``unique(floor(c / s) * s)`` with ``s = stride * tensor_stride`` (batch kept), and the inverse."""
    s = stride * tensor_stride
    keys = [(b, (x // s) * s, (y // s) * s, (z // s) * s) for b, x, y, z in coords.tolist()]
    uniq = sorted(set(keys))
    row = {key: i for i, key in enumerate(uniq)}
    return np.array(uniq, dtype=np.int64).reshape(-1, 4), np.array([row[k] for k in keys], dtype=np.int64)


def voxelize(
    points: np.ndarray, voxel_size: float | tuple[float, float, float], batch: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``floor(float64(p) / float64(v))`` per axis with a Python dict; sorted unique rows and inverse."""
    v = (float(voxel_size),) * 3 if np.ndim(voxel_size) == 0 else tuple(float(a) for a in voxel_size)
    keys = []
    for n, p in enumerate(points.tolist()):  # tolist() turns float32 into the exact float64 value
        c = tuple(math.floor(float(p[a]) / v[a]) for a in range(3))
        keys.append(c if batch is None else (int(batch[n]), *c))
    uniq = sorted(set(keys))
    row = {key: i for i, key in enumerate(uniq)}
    width = 3 if batch is None else 4
    return np.array(uniq, dtype=np.int64).reshape(-1, width), np.array([row[k] for k in keys], dtype=np.int64)


def voxelize_numpy(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised twin of `voxelize` for large clouds: float64 floor division + ``np.unique(axis=0)``."""
    c = np.floor(points.astype(np.float64) / np.float64(voxel_size)).astype(np.int64)
    uniq, inverse = np.unique(c, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)
