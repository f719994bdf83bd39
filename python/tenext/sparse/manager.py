"""Coordinate manager: every coordinate set and kernel map of one forward pass, built once.

Tensors derived from the same input share one manager. Coordinate sets are keyed by tensor stride
(the encoder creates them; the decoder's transposed convolutions reuse them), kernel maps by
``(in stride, out stride, kernel size, dilation, transposed)``.

A submanifold map of an odd kernel is a subset of the map of any larger odd kernel on the same
set: its offsets are among the larger kernel's, each with the same pairs. So when a network says
up front which kernel sizes it will use at a stride (`expect_kernels`), the largest map is
searched once and the smaller ones are cut out of it (TE-NeXt's 5^3 stem map from the 7^3 map of
its last decoder stage).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch

from tenext.sparse import ops
from tenext.sparse._timing import timed_map_build
from tenext.sparse.conv import MapTensors, fused_by_default

__all__ = ["CoordinateManager"]

MapKey = tuple[int, int, int, int, bool]


class CoordinateManager:
    """Caches coordinate sets per stride and kernel maps per (strides, kernel, dilation, transposed)."""

    def __init__(self, coords: np.ndarray, stride: int = 1) -> None:
        self._coords: dict[int, np.ndarray] = {stride: ops.coords_to_numpy(coords)}
        self._coords_torch: dict[int, torch.Tensor] = {}
        self._maps: dict[MapKey, MapTensors] = {}
        self._expected: dict[tuple[int, int], set[int]] = {}
        self._inverse: dict[tuple[int, int], np.ndarray] = {}
        """(fine stride, coarse stride) -> the fine-to-coarse rows of `downsampled`."""
        self.point_inverse: np.ndarray | None = None
        """int64 (N,): the stride-1 voxel row of every input point, when made from points."""
        self.scan_sizes: list[int] | None = None
        """Points per scan, in batch order, when made from points."""

    @property
    def strides(self) -> list[int]:
        """Tensor strides with a known coordinate set, ascending."""
        return sorted(self._coords)

    def has(self, stride: int) -> bool:
        """Whether a coordinate set at ``stride`` exists."""
        return stride in self._coords

    def coords(self, stride: int) -> np.ndarray:
        """int32 ``(M, 4)`` coordinates at ``stride``; ``KeyError`` if none was created."""
        return self._coords[stride]

    def coords_torch(self, stride: int) -> torch.Tensor:
        """The coordinates at ``stride`` as an int32 torch tensor (shares memory with numpy)."""
        t = self._coords_torch.get(stride)
        if t is None:
            t = self._coords_torch[stride] = torch.from_numpy(self._coords[stride])
        return t

    def downsampled(self, stride: int, factor: int) -> int:
        """Create (once) the coordinates at ``stride * factor`` from those at ``stride``; return the new stride."""
        target = stride * factor
        if target not in self._coords:
            with timed_map_build():
                coarse, inverse = ops.downsample(self._coords[stride], factor, tensor_stride=stride)
            self._coords[target] = coarse
            self._inverse[(stride, target)] = inverse
        return target

    def expect_kernels(self, stride: int, kernel_sizes: Iterable[int], dilation: int = 1) -> None:
        """Announce submanifold kernels that will run at ``stride``, so smaller odd ones are cut from the largest.

        A hint only: maps are still built on first use, and a size never requested costs nothing
        beyond the largest map, which the caller said it needs.
        """
        self._expected.setdefault((stride, dilation), set()).update(int(k) for k in kernel_sizes)

    def _larger_submanifold(self, stride: int, kernel_size: int, dilation: int) -> int | None:
        """The largest odd kernel above ``kernel_size`` whose map at ``stride`` is cached or expected."""
        if kernel_size % 2 == 0:
            return None
        cached = {k for (a, b, k, d, t) in self._maps if a == b == stride and d == dilation and not t}
        sizes = [k for k in cached | self._expected.get((stride, dilation), set()) if k % 2 == 1 and k > kernel_size]
        return max(sizes) if sizes else None

    def kernel_map(self, in_stride: int, out_stride: int, kernel_size: int, dilation: int, transposed: bool) -> MapTensors:
        """The cached map from the set at ``in_stride`` to the set at ``out_stride``.

        A transposed map is the down map of the same kernel with in and out swapped (DESIGN.md
        section 3), so when the encoder already built that down map it is reused, re-sorted by
        output row within each offset, instead of searched again. A submanifold map of an odd
        kernel is cut from a larger one (see the module docs) when that one is cached or expected.
        """
        key: MapKey = (in_stride, out_stride, kernel_size, dilation, transposed)
        m = self._maps.get(key)
        if m is None and in_stride == out_stride and not transposed:
            big = self._larger_submanifold(in_stride, kernel_size, dilation)
            if big is not None:
                source = self.kernel_map(in_stride, out_stride, big, dilation, False)
                with timed_map_build():
                    m = self._maps[key] = _sub_kernel(source, big, kernel_size)
        if m is None:
            a, b = self._coords[in_stride], self._coords[out_stride]
            down = self._maps.get((out_stride, in_stride, kernel_size, dilation, False)) if transposed else None
            with timed_map_build():
                inverse = self._inverse.get((in_stride, out_stride))
                if down is not None:
                    m = _swapped(down, n_out=b.shape[0], n_in=a.shape[0])
                elif (inverse is not None and dilation == 1 and kernel_size % 2 == 0
                      and kernel_size * in_stride == out_stride):
                    # non-overlapping windows: the downsample already says which site each row joins
                    km = ops.strided_map_from_downsample(a, b, inverse, kernel_size, tensor_stride=in_stride)
                    m = MapTensors.from_map(km, n_out=b.shape[0], n_in=a.shape[0])
                else:
                    unit = out_stride if transposed else in_stride
                    args = (a, a if in_stride == out_stride else b, kernel_size)
                    opts = {"tensor_stride": unit, "dilation": dilation, "transposed": transposed}
                    if fused_by_default():
                        # the plan takes the map's pairs over (no copy, no second check)
                        m = MapTensors.from_plan(*ops.kernel_map_plan(*args, **opts), n_out=b.shape[0])
                    else:
                        m = MapTensors.from_map(ops.kernel_map(*args, **opts), n_out=b.shape[0], n_in=a.shape[0])
            self._maps[key] = m
        return m

    def clear_maps(self) -> None:
        """Drop cached kernel maps (coordinates stay)."""
        self._maps.clear()


def _sub_kernel(big: MapTensors, big_size: int, size: int) -> MapTensors:
    """The submanifold map of the odd kernel ``size`` cut from that of the larger odd ``big_size``.

    Offset ``d`` of the small kernel is row ``((dx + r) * K + dy + r) * K + dz + r`` of the big one
    (``r = (K - 1) / 2``), with the same pairs in the same order.
    """
    small = ops.kernel_offsets(size).astype(np.int64)
    r = (big_size - 1) // 2
    rows = ((small[:, 0] + r) * big_size + small[:, 1] + r) * big_size + small[:, 2] + r
    ptr = np.asarray(big.offset_ptr, dtype=np.int64)
    lo, hi = ptr[rows], ptr[rows + 1]
    # z is fastest in both orders, so each (dx, dy) column of the small kernel is one run of `size`
    # consecutive big-kernel rows, i.e. one contiguous slice of pairs.
    runs = [(int(lo[j]), int(hi[j + size - 1])) for j in range(0, len(rows), size)]
    new_ptr = np.concatenate([[0], np.cumsum(hi - lo)]).tolist()
    active = [(k, new_ptr[k], new_ptr[k + 1]) for k in range(len(rows)) if new_ptr[k + 1] > new_ptr[k]]
    pick = (lambda a: np.concatenate([a[x:y] for x, y in runs])) if runs else (lambda a: a[:0].copy())
    return MapTensors(None, None, new_ptr, big.n_out, active, big.n_in, _sub_of=(big, [int(r) for r in rows]),
                      _pairs_fn=lambda: (pick(big.pairs_in), pick(big.pairs_out)))


def _swapped(down: MapTensors, n_out: int, n_in: int) -> MapTensors:
    """The transposed map from a down map: pairs swapped, then sorted by output row within each offset."""
    pin, pout = down.pairs_out.copy(), down.pairs_in.copy()
    for _, lo, hi in down.active:
        seg = pout[lo:hi]
        if seg.size > 1 and np.any(seg[1:] < seg[:-1]):
            order = np.argsort(seg, kind="stable")
            pout[lo:hi], pin[lo:hi] = seg[order], pin[lo:hi][order]
    return MapTensors(pin, pout, list(down.offset_ptr), n_out, list(down.active), n_in)
