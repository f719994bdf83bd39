"""Voxelization and downsampling against brute-force references, plus the real KITTI / RELLIS scans."""

from __future__ import annotations

import _brute
import numpy as np
import pytest
from tenext import ops


def _cloud(rng: np.random.Generator, n: int, dtype: type, spread: float = 3.0) -> np.ndarray:
    # Centred on 0 so negative coordinates (floor, not truncation) are exercised.
    return (rng.standard_normal((n, 3)) * spread).astype(dtype)


@pytest.mark.parametrize("voxel_size", [0.2, 0.5, (0.1, 0.25, 0.4)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_voxelize_matches_brute_force(rng, dtype, voxel_size):
    p = _cloud(rng, 3000, dtype)
    coords, inverse = ops.voxelize(p, voxel_size)
    ref_coords, ref_inverse = _brute.voxelize(p, voxel_size)
    assert coords.dtype == np.int32 and coords.shape == (len(ref_coords), 3)
    assert inverse.dtype == np.int64 and inverse.shape == (len(p),)
    np.testing.assert_array_equal(coords, ref_coords)
    np.testing.assert_array_equal(inverse, ref_inverse)
    assert len(coords) < len(p), "some points must share voxels"
    assert (coords < 0).any()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_voxelize_with_batch_ids(rng, dtype):
    p = _cloud(rng, 2000, dtype, spread=1.5)
    batch = rng.integers(0, 3, size=len(p)).astype(np.int32)
    coords, inverse = ops.voxelize(p, 0.3, batch=batch)
    ref_coords, ref_inverse = _brute.voxelize(p, 0.3, batch)
    assert coords.shape == (len(ref_coords), 4)
    np.testing.assert_array_equal(coords, ref_coords)
    np.testing.assert_array_equal(inverse, ref_inverse)
    # The same voxel in two scans stays two rows.
    assert len(coords) > len(ops.voxelize(p, 0.3)[0])
    # int64 batch ids are accepted too.
    c64, i64 = ops.voxelize(p, 0.3, batch=batch.astype(np.int64))
    np.testing.assert_array_equal(c64, coords)
    np.testing.assert_array_equal(i64, inverse)


def test_voxelize_output_is_lexicographic_and_unique(rng):
    p = _cloud(rng, 5000, np.float32, spread=4.0)
    batch = rng.integers(0, 4, size=len(p))
    coords, _ = ops.voxelize(p, 0.25, batch=batch)
    rows = [tuple(r) for r in coords.tolist()]
    assert rows == sorted(rows)
    assert len(set(rows)) == len(rows)


def test_inverse_maps_points_to_their_voxel(rng):
    p = _cloud(rng, 4000, np.float64)
    v = np.array([0.3, 0.2, 0.15])
    coords, inverse = ops.voxelize(p, tuple(v))
    expected = np.floor(p / v).astype(np.int64)
    np.testing.assert_array_equal(coords[inverse], expected)
    # Every voxel is hit by at least one point.
    assert np.array_equal(np.unique(inverse), np.arange(len(coords)))


def test_counts_match_inverse(rng):
    p = _cloud(rng, 3000, np.float32)
    coords, inverse, counts, dropped = ops.voxelize_with_counts(p, 0.2)
    assert dropped == 0
    np.testing.assert_array_equal(counts, np.bincount(inverse, minlength=len(coords)))


def test_drop_non_finite(rng):
    p = _cloud(rng, 100, np.float32)
    p[[3, 50]] = [np.nan, 0.0, 0.0]
    p[7, 2] = np.inf
    coords, inverse, counts, dropped = ops.voxelize_with_counts(p, 0.2, drop_non_finite=True)
    assert dropped == 3
    assert inverse[[3, 7, 50]].tolist() == [-1, -1, -1]
    keep = np.isfinite(p).all(axis=1)
    ref_coords, ref_inverse = _brute.voxelize(p[keep], 0.2)
    np.testing.assert_array_equal(coords, ref_coords)
    np.testing.assert_array_equal(inverse[keep], ref_inverse)
    assert counts.sum() == keep.sum()


def test_float64_division_rule():
    # 0.6 / 0.2 is 2.9999999999999996 in float64: voxel 2. p * (1 / v) = 0.6 * 5.0 = 3.0 would give 3.
    assert 0.6 * (1 / 0.2) == 3.0 and np.floor(0.6 / 0.2) == 2.0
    coords, _ = ops.voxelize(np.array([[0.6, -0.6, 0.6]], dtype=np.float64), 0.2)
    assert coords.tolist() == [[2, -3, 2]]


def test_float32_points_divide_in_float64():
    # KITTI stores centimetre values in float32; for some of them float32 division lands in another voxel.
    rng = np.random.default_rng(5)
    p = (rng.integers(-4000, 4000, size=(20_000, 3)) / 100).astype(np.float32)
    v = 0.2
    rule = np.floor(p.astype(np.float64) / v).astype(np.int64)
    f32 = np.floor(p / np.float32(v)).astype(np.int64)
    tricky = (rule != f32).any(axis=1)
    assert tricky.sum() >= 3, "the sample must contain points that separate the rules"
    coords, inverse = ops.voxelize(p, v)
    np.testing.assert_array_equal(coords[inverse], rule)
    q = np.ascontiguousarray(p[tricky])
    coords, inverse = ops.voxelize(q, v)
    np.testing.assert_array_equal(coords[inverse], rule[tricky])
    assert not np.array_equal(coords[inverse], f32[tricky])


def test_voxelize_is_stable_under_point_order(rng):
    p = _cloud(rng, 3000, np.float32)
    perm = rng.permutation(len(p))
    c1, i1 = ops.voxelize(p, 0.2)
    c2, i2 = ops.voxelize(np.ascontiguousarray(p[perm]), 0.2)
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(i1[perm], i2)


@pytest.mark.parametrize("ts", [1, 2, 4])
@pytest.mark.parametrize("stride", [1, 2, 3])
def test_downsample_matches_brute_force(make_coords, stride, ts):
    c = make_coords(100 * stride + ts, 150, batches=3, extent=7, tensor_stride=ts)
    assert (c[:, 1:] < 0).any()
    coarse, inverse = ops.downsample(c, stride, tensor_stride=ts)
    ref_coarse, ref_inverse = _brute.downsample(c, stride, ts)
    assert coarse.dtype == np.int32 and inverse.dtype == np.int64
    np.testing.assert_array_equal(coarse, ref_coarse)
    np.testing.assert_array_equal(inverse, ref_inverse)
    assert (coarse[:, 1:] % (stride * ts) == 0).all()


def test_downsample_floors_negative_coordinates():
    c = np.array([[0, -1, -2, -3], [0, 1, 2, 3], [1, -4, 0, 4], [0, -2, -1, -4]], dtype=np.int32)
    coarse, inverse = ops.downsample(c, 2)
    # Floor division: -1 -> -2, -3 -> -4 (truncation would give 0 and -2).
    assert coarse[inverse].tolist() == [[0, -2, -2, -4], [0, 0, 2, 2], [1, -4, 0, 4], [0, -2, -2, -4]]


# ---- real scans ----------------------------------------------------------------------------------

def _bins(root):
    files = sorted(root.rglob("*.bin"))
    assert files, f"no .bin files under {root}"
    return files


def test_real_scans_voxelize_like_brute_force(shared_data, capsys):
    counts = {}
    for path in _bins(shared_data):
        raw = np.fromfile(path, dtype=np.float32)
        assert raw.size % 4 == 0, path
        xyz = np.ascontiguousarray(raw.reshape(-1, 4)[:, :3])
        coords, inverse = ops.voxelize(xyz, 0.2)
        ref_coords, ref_inverse = _brute.voxelize_numpy(xyz, 0.2)
        np.testing.assert_array_equal(coords, ref_coords, err_msg=str(path))
        np.testing.assert_array_equal(inverse, ref_inverse, err_msg=str(path))
        # scan order: most scans take the core's runs-of-points path, whose counts add run lengths
        _, _, voxel_counts, _ = ops.voxelize_with_counts(xyz, 0.2)
        np.testing.assert_array_equal(voxel_counts, np.bincount(ref_inverse, minlength=len(ref_coords)), err_msg=str(path))
        counts[str(path.relative_to(shared_data))] = (len(xyz), len(coords))
    with capsys.disabled():
        print()
        for name, (n, m) in counts.items():
            print(f"  {name}: {n} points -> {m} voxels at 0.2 m")
    seq00 = [v for k, v in counts.items() if "seq00_000000_mini-kitti" in k]
    if seq00:
        n, m = seq00[0]
        assert n == 124_668
        with capsys.disabled():
            print(f"  seq00/000000: {m} voxels (brute force agrees; BASELINES.md quotes 31,834)")
        # For the record: float32 division (what the rule forbids) gives another count on this scan.
        path = next(p for p in _bins(shared_data) if "seq00_000000_mini-kitti" in str(p))
        xyz = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3]
        m32 = len(np.unique(np.floor(xyz / np.float32(0.2)).astype(np.int64), axis=0))
        with capsys.disabled():
            print(f"  seq00/000000 with float32 division instead: {m32} voxels")


def test_real_scan_batched(shared_data):
    # Two real scans in one batch: the voxels of each scan are those of the scan alone.
    scans = [np.fromfile(p, dtype=np.float32).reshape(-1, 4)[:, :3] for p in _bins(shared_data)[:2]]
    xyz = np.ascontiguousarray(np.concatenate(scans))
    batch = np.repeat(np.arange(len(scans), dtype=np.int32), [len(s) for s in scans])
    coords, inverse = ops.voxelize(xyz, 0.2, batch=batch)
    for b, s in enumerate(scans):
        alone, _ = ops.voxelize(np.ascontiguousarray(s), 0.2)
        np.testing.assert_array_equal(coords[coords[:, 0] == b][:, 1:], alone)
    np.testing.assert_array_equal(coords[inverse][:, 0], batch)
