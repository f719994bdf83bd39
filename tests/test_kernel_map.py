"""Kernel maps (submanifold, strided, transposed) against a pure-Python dict reference."""

from __future__ import annotations

import itertools

import _brute
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tenext import ops
from tenext.sparse import ops as sparse_ops

KERNELS = [1, 2, 3, 5, 7]
STRIDES = [1, 2, 4]
DILATIONS = [1, 2]


def _n_per_batch(k: int) -> int:
    # Fewer sites for the big kernels keeps the O(N * K) reference fast; density stays ~5-8 %.
    return {1: 120, 2: 120, 3: 100, 5: 70, 7: 50}[k]


def _case_seed(*parts: int) -> int:
    return int("".join(str(p) for p in parts)) + 7


@pytest.mark.parametrize("batches", [1, 2, 3])
@pytest.mark.parametrize("dil", DILATIONS)
@pytest.mark.parametrize("ts", STRIDES)
@pytest.mark.parametrize("k", KERNELS)
def test_submanifold_matches_brute_force(make_coords, k, ts, dil, batches):
    c = make_coords(_case_seed(k, ts, dil, batches), _n_per_batch(k), batches=batches, extent=5, tensor_stride=ts)
    assert (c[:, 1:] < 0).any(), "the case must include negative coordinates"
    km = ops.kernel_map(c, c, k, tensor_stride=ts, dilation=dil)
    offsets, pairs = _brute.kernel_map(c, c, k, ts, dil)
    _brute.assert_map_equal(km, offsets, pairs)
    if k > 1:
        assert len(km) > len(c), "the case must have neighbour pairs, not just the centre"
    # A distinct (equal) output array goes through the other binding path and must agree.
    km2 = ops.kernel_map(c, c.copy(), k, tensor_stride=ts, dilation=dil)
    _brute.assert_map_equal(km2, offsets, pairs)


@pytest.mark.parametrize("batches", [1, 2, 3])
@pytest.mark.parametrize("dil", DILATIONS)
@pytest.mark.parametrize("ts", STRIDES)
@pytest.mark.parametrize("k", KERNELS)
def test_strided_matches_brute_force(make_coords, k, ts, dil, batches):
    fine = make_coords(_case_seed(k, ts, dil, batches, 1), _n_per_batch(k), batches=batches, extent=5, tensor_stride=ts)
    coarse, inverse = ops.downsample(fine, 2, tensor_stride=ts)
    ref_coarse, ref_inverse = _brute.downsample(fine, 2, ts)
    np.testing.assert_array_equal(coarse, ref_coarse)
    np.testing.assert_array_equal(inverse, ref_inverse)
    # Output rows in an arbitrary order: pairs must follow the caller's output order.
    coarse = np.ascontiguousarray(coarse[np.random.default_rng(k * 31 + ts).permutation(len(coarse))])
    km = ops.kernel_map(fine, coarse, k, tensor_stride=ts, dilation=dil)
    offsets, pairs = _brute.kernel_map(fine, coarse, k, ts, dil)
    _brute.assert_map_equal(km, offsets, pairs)
    assert len(km) > 0


@pytest.mark.parametrize("batches", [1, 2, 3])
@pytest.mark.parametrize("dil", DILATIONS)
@pytest.mark.parametrize("ts", STRIDES)
@pytest.mark.parametrize("k", KERNELS)
def test_transposed_matches_brute_force(make_coords, k, ts, dil, batches):
    fine = make_coords(_case_seed(k, ts, dil, batches, 2), _n_per_batch(k), batches=batches, extent=5, tensor_stride=ts)
    coarse, _ = ops.downsample(fine, 2, tensor_stride=ts)
    coarse = np.ascontiguousarray(coarse[np.random.default_rng(k * 17 + ts).permutation(len(coarse))])
    km = ops.kernel_map(coarse, fine, k, tensor_stride=ts, dilation=dil, transposed=True)
    offsets, pairs = _brute.kernel_map(coarse, fine, k, ts, dil, transposed=True)
    _brute.assert_map_equal(km, offsets, pairs)
    assert len(km) > 0


@pytest.mark.parametrize("kind", ["submanifold", "strided", "transposed"])
@pytest.mark.parametrize("k", [2, 3, 7])
def test_map_built_with_its_plan_holds_the_brute_force_pairs(make_coords, k, kind):
    """`kernel_map_plan` hands the map's pairs to the plan: they come back equal to the reference."""
    fine = make_coords(_case_seed(k, 3), _n_per_batch(k), batches=2, extent=5, tensor_stride=2)
    coarse, _ = ops.downsample(fine, 2, tensor_stride=2)
    coarse = np.ascontiguousarray(coarse[np.random.default_rng(k).permutation(len(coarse))])
    a, b, transposed = {"submanifold": (fine, fine, False), "strided": (fine, coarse, False),
                        "transposed": (coarse, fine, True)}[kind]
    ptr, plan = sparse_ops.kernel_map_plan(a, b, k, tensor_stride=2, transposed=transposed)
    offsets, pairs = _brute.kernel_map(a, b, k, 2, 1, transposed=transposed)
    in_idx, out_idx = plan.pairs()
    assert in_idx.dtype == out_idx.dtype == np.int32 and ptr.dtype == np.int64
    assert ptr.tolist() == [0, *itertools.accumulate(len(p) for p in pairs)]
    assert in_idx.tolist() == [i for p in pairs for i, _ in p] and out_idx.tolist() == [o for p in pairs for _, o in p]
    assert (plan.n_in, plan.n_out, plan.n_offsets, plan.n_pairs) == (len(a), len(b), len(offsets), len(in_idx))
    assert len(in_idx) > 0
    dup = np.ascontiguousarray(np.concatenate([a, a[:1]]))
    with pytest.raises(ValueError, match="duplicate"):
        sparse_ops.kernel_map_plan(dup, b, k, tensor_stride=2, transposed=transposed)


@pytest.mark.parametrize("k", KERNELS)
def test_kernel_offsets_order(k):
    np.testing.assert_array_equal(ops.kernel_offsets(k), np.array(_brute.unit_offsets(k), dtype=np.int32))
    # Row k = (ix*K + iy)*K + iz: z fastest, x slowest.
    offs = ops.kernel_offsets(k)
    lo = offs.min()
    for ix, iy, iz in itertools.product(range(k), repeat=3):
        assert offs[(ix * k + iy) * k + iz].tolist() == [ix + lo, iy + lo, iz + lo]


@pytest.mark.parametrize("dil", DILATIONS)
@pytest.mark.parametrize("ts", [1, 2])
@pytest.mark.parametrize("k", [3, 5, 7])
def test_odd_submanifold_map_is_symmetric(make_coords, k, ts, dil):
    c = make_coords(_case_seed(k, ts, dil, 9), _n_per_batch(k), batches=2, extent=4, tensor_stride=ts)
    km = ops.kernel_map(c, c, k, tensor_stride=ts, dilation=dil)
    kk = k**3
    offs = km.offsets
    for j in range(kk):
        mirror = kk - 1 - j
        assert (offs[mirror] == -offs[j]).all()
        a = set(zip(*(x.tolist() for x in km.pairs(j)), strict=True))
        b = {(o, i) for i, o in zip(*(x.tolist() for x in km.pairs(mirror)), strict=True)}
        assert a == b, f"offset {offs[j].tolist()} is not the mirror of {offs[mirror].tolist()}"
    assert len(km) > len(c)


@pytest.mark.parametrize("dil", DILATIONS)
@pytest.mark.parametrize("ts", [1, 2])
@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_transposed_is_down_map_swapped(make_coords, k, ts, dil):
    fine = make_coords(_case_seed(k, ts, dil, 5), 90, batches=2, extent=5, tensor_stride=ts)
    coarse, _ = ops.downsample(fine, 2, tensor_stride=ts)
    down = ops.kernel_map(fine, coarse, k, tensor_stride=ts, dilation=dil)
    up = ops.kernel_map(coarse, fine, k, tensor_stride=ts, dilation=dil, transposed=True)
    np.testing.assert_array_equal(down.offsets, up.offsets)
    assert len(down) == len(up) > 0
    for j in range(k**3):
        d_in, d_out = down.pairs(j)
        u_in, u_out = up.pairs(j)
        down_pairs = set(zip(d_in.tolist(), d_out.tolist(), strict=True))
        assert down_pairs == set(zip(u_out.tolist(), u_in.tolist(), strict=True))


def test_map_is_independent_of_input_row_order(make_coords):
    c = make_coords(3, 100, batches=2, extent=5)
    perm = np.random.default_rng(1).permutation(len(c))
    shuffled = np.ascontiguousarray(c[perm])
    a = ops.kernel_map(c, c, 3)
    b = ops.kernel_map(shuffled, c, 3)
    # Same (input coordinate, output row) pairs per offset, whichever order the inputs come in.
    for j in range(27):
        pa = [(tuple(c[i]), o) for i, o in zip(*(x.tolist() for x in a.pairs(j)), strict=True)]
        pb = [(tuple(shuffled[i]), o) for i, o in zip(*(x.tolist() for x in b.pairs(j)), strict=True)]
        assert pa == pb


# ---- property tests ----------------------------------------------------------------------------

_coord = st.tuples(st.integers(0, 2), st.integers(-4, 4), st.integers(-4, 4), st.integers(-4, 4))


def _array(rows: list[tuple[int, int, int, int]], scale: int) -> np.ndarray:
    a = np.array(rows, dtype=np.int32).reshape(-1, 4)
    a[:, 1:] *= scale
    return np.ascontiguousarray(a)


@settings(deadline=None, max_examples=60)
@given(
    rows=st.lists(_coord, unique=True, max_size=40),
    k=st.sampled_from([1, 2, 3, 4, 5]),
    ts=st.sampled_from([1, 2, 4]),
    dil=st.sampled_from([1, 2, 3]),
)
def test_property_submanifold(rows, k, ts, dil):
    c = _array(rows, ts)
    km = ops.kernel_map(c, c, k, tensor_stride=ts, dilation=dil)
    _brute.assert_map_equal(km, *_brute.kernel_map(c, c, k, ts, dil))


@settings(deadline=None, max_examples=60)
@given(
    rows=st.lists(_coord, unique=True, max_size=40),
    out_rows=st.lists(_coord, unique=True, max_size=20),
    k=st.sampled_from([1, 2, 3, 4]),
    ts=st.sampled_from([1, 2]),
    dil=st.sampled_from([1, 2]),
    transposed=st.booleans(),
)
def test_property_arbitrary_output_set(rows, out_rows, k, ts, dil, transposed):
    # Any pair of coordinate sets (the output set need not derive from the input one).
    a = _array(rows, ts)
    b = _array(out_rows, ts)
    km = ops.kernel_map(a, b, k, tensor_stride=ts, dilation=dil, transposed=transposed)
    _brute.assert_map_equal(km, *_brute.kernel_map(a, b, k, ts, dil, transposed))


@settings(deadline=None, max_examples=50)
@given(
    rows=st.lists(_coord, unique=True, min_size=1, max_size=40),
    k=st.sampled_from([2, 3]),
    ts=st.sampled_from([1, 2]),
    stride=st.sampled_from([2, 3]),
)
def test_property_strided_and_transposed(rows, k, ts, stride):
    fine = _array(rows, ts)
    coarse, inverse = ops.downsample(fine, stride, tensor_stride=ts)
    ref_coarse, ref_inverse = _brute.downsample(fine, stride, ts)
    np.testing.assert_array_equal(coarse, ref_coarse)
    np.testing.assert_array_equal(inverse, ref_inverse)
    down = ops.kernel_map(fine, coarse, k, tensor_stride=ts)
    _brute.assert_map_equal(down, *_brute.kernel_map(fine, coarse, k, ts))
    up = ops.kernel_map(coarse, fine, k, tensor_stride=ts, transposed=True)
    _brute.assert_map_equal(up, *_brute.kernel_map(coarse, fine, k, ts, transposed=True))
