"""Property tests (hypothesis) for the engine's invariants.

- voxelize is idempotent (voxelizing the voxels' centres gives the same voxels) and independent of
  point order up to the documented ordering (the inverse map permutes with the points);
- a down map and the transposed map back are each other's transposes;
- every convolution and its adjoint satisfy <A x, y> = <x, A^T y> (A^T = the feature gradient), on
  the float64 torch path to 1e-10 and on the fused float32 path to float32 accuracy.
"""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tenext import ops
from tenext.sparse.conv import MapTensors, _FusedConv, _GatherGemmScatter

SETTINGS = settings(max_examples=25, deadline=None)


def _points(seed: int, n: int, extent: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.ascontiguousarray(rng.uniform(-extent, extent, (n, 3)))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 3000), voxel=st.sampled_from([0.05, 0.1, 0.2, 0.37]))
def test_voxelize_is_idempotent_and_order_independent(seed: int, n: int, voxel: float) -> None:
    pts = _points(seed, n, 5.0)
    coords, inverse = ops.voxelize(pts, voxel)
    centres = np.ascontiguousarray((coords[:, -3:].astype(np.float64) + 0.5) * voxel)
    again, inv2 = ops.voxelize(centres, voxel)
    np.testing.assert_array_equal(again, coords)
    np.testing.assert_array_equal(inv2, np.arange(len(coords)))
    perm = np.random.default_rng(seed + 1).permutation(n)
    shuffled, inv3 = ops.voxelize(np.ascontiguousarray(pts[perm]), voxel)
    np.testing.assert_array_equal(shuffled, coords)
    np.testing.assert_array_equal(inv3, inverse[perm])


def _coords(seed: int, n: int, extent: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    side = 2 * extent
    flat = rng.choice(side**3, size=min(n, side**3), replace=False)
    xyz = np.stack(np.unravel_index(flat, (side,) * 3), axis=1) - extent
    return np.ascontiguousarray(np.column_stack([np.zeros(len(xyz)), xyz]).astype(np.int32))


def _pairs(m: object, k: int) -> set[tuple[int, int]]:
    ptr = np.asarray(m.offset_ptr)  # type: ignore[attr-defined]
    return set(zip(m.in_idx[ptr[k]:ptr[k + 1]].tolist(), m.out_idx[ptr[k]:ptr[k + 1]].tolist(), strict=True))  # type: ignore[attr-defined]


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), kernel=st.sampled_from([2, 3]), unit=st.sampled_from([1, 2]))
def test_down_and_transposed_maps_are_transposes(seed: int, n: int, kernel: int, unit: int) -> None:
    fine = _coords(seed, n, 6)
    fine[:, 1:] *= unit
    coarse, _ = ops.downsample(fine, 2, tensor_stride=unit)
    down = ops.kernel_map(fine, coarse, kernel, tensor_stride=unit)
    up = ops.kernel_map(coarse, fine, kernel, tensor_stride=unit, transposed=True)
    assert np.array_equal(np.asarray(down.offset_ptr), np.asarray(up.offset_ptr))
    for k in range(kernel**3):
        assert {(j, i) for i, j in _pairs(down, k)} == _pairs(up, k)


def _adjoint_gap(fn: type, m: MapTensors, n_in: int, c_in: int, c_out: int, dtype: torch.dtype, seed: int) -> tuple[float, float]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n_in, c_in, dtype=dtype, generator=g, requires_grad=True)
    w = torch.randn(len(m.offset_ptr) - 1, c_in, c_out, dtype=dtype, generator=g)
    y = torch.randn(m.n_out, c_out, dtype=dtype, generator=g)
    ax = fn.apply(x, w, m)
    (aty,) = torch.autograd.grad(ax, x, grad_outputs=y)
    lhs, rhs = float((ax.detach() * y).sum()), float((x.detach() * aty).sum())
    return abs(lhs - rhs), max(1.0, abs(lhs))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 300), case=st.sampled_from(["subm3", "subm5", "down2", "up2"]),
       c_in=st.integers(1, 9), c_out=st.integers(1, 9))
def test_conv_and_its_adjoint(seed: int, n: int, case: str, c_in: int, c_out: int) -> None:
    fine = _coords(seed, n, 5)
    coarse, _ = ops.downsample(fine, 2)
    if case.startswith("subm"):
        a = b = fine
        km = ops.kernel_map(fine, fine, int(case[-1]))
    elif case == "down2":
        a, b = fine, coarse
        km = ops.kernel_map(fine, coarse, 2)
    else:
        a, b = coarse, fine
        km = ops.kernel_map(coarse, fine, 2, transposed=True)
    m = MapTensors.from_map(km, n_out=len(b), n_in=len(a))
    gap, scale = _adjoint_gap(_GatherGemmScatter, m, len(a), c_in, c_out, torch.float64, seed)
    assert gap <= 1e-10 * scale
    gap, scale = _adjoint_gap(_FusedConv, m, len(a), c_in, c_out, torch.float32, seed)
    assert gap <= 1e-4 * scale * max(1.0, np.sqrt(m.n_pairs * c_in))
