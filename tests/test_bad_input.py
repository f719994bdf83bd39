"""The binding layer: exception types and messages for bad input, valid edge cases, and never a panic."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest
import tenext
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tenext import ops
from tenext.nn import Conv3d, ConvTranspose3d
from tenext.sparse import SparseTensor, sparse_conv


def expect(exc: type[BaseException], fn: Callable[[], object], *patterns: str) -> BaseException:
    """Run ``fn``; require exactly-typed failure ``exc`` (not a Rust panic) whose message matches ``patterns``."""
    try:
        fn()
    except BaseException as e:  # noqa: BLE001 - a PanicException derives from BaseException
        assert type(e).__name__ != "PanicException", f"Rust panic crossed the boundary: {e}"
        assert isinstance(e, exc), f"expected {exc.__name__}, got {type(e).__name__}: {e}"
        for p in patterns:
            assert re.search(p, str(e), re.IGNORECASE), f"message {str(e)!r} does not match {p!r}"
        return e
    raise AssertionError(f"expected {exc.__name__}, nothing was raised")


PTS = np.random.default_rng(0).random((20, 3)).astype(np.float32) * 4
COORDS = np.array([[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 0, 0], [1, 0, 0, 0]], dtype=np.int32)


# ---- dtype / shape / contiguity --------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.float16, np.uint8, bool])
def test_points_wrong_dtype(dtype):
    expect(ValueError, lambda: ops.voxelize(PTS.astype(dtype), 0.2), "float32 or float64", str(np.dtype(dtype)))


@pytest.mark.parametrize("shape", [(20, 2), (20, 4), (20,), (2, 10, 3)])
def test_points_wrong_shape(shape):
    expect(ValueError, lambda: ops.voxelize(np.zeros(shape, np.float32), 0.2), r"\(N, 3\)")


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64, np.int16, np.uint32])
@pytest.mark.parametrize("fn", ["kernel_map_in", "kernel_map_out", "downsample"])
def test_coords_wrong_dtype(dtype, fn):
    bad = COORDS.astype(dtype)
    call = {
        "kernel_map_in": lambda: ops.kernel_map(bad, COORDS, 3),
        "kernel_map_out": lambda: ops.kernel_map(COORDS, bad, 3),
        "downsample": lambda: ops.downsample(bad, 2),
    }[fn]
    expect(ValueError, call, "int32", r"\(N, 4\)")


@pytest.mark.parametrize("shape", [(4, 3), (4, 5), (4,)])
def test_coords_wrong_shape(shape):
    bad = np.zeros(shape, np.int32)
    expect(ValueError, lambda: ops.kernel_map(bad, bad, 3), r"\(N, 4\)")
    expect(ValueError, lambda: ops.downsample(bad, 2), r"\(N, 4\)")


def test_coords_torch_tensor_wrong_dtype():
    expect(ValueError, lambda: ops.kernel_map(torch.from_numpy(COORDS).long(), COORDS, 3), "int32")


def _non_contiguous_points() -> list[np.ndarray]:
    wide = np.ascontiguousarray(np.repeat(PTS, 2, axis=1))
    return [
        wide[:, ::2],  # strided columns
        np.asfortranarray(PTS),  # column-major (F-contiguous)
        np.ascontiguousarray(PTS.T).T,  # a.T-based: a transposed (3, N) array
        np.ascontiguousarray(np.repeat(PTS, 2, axis=0))[::2],  # strided rows
    ]


@pytest.mark.parametrize("i", range(4))
def test_points_non_contiguous(i):
    arr = _non_contiguous_points()[i]
    assert arr.shape == PTS.shape and not arr.flags.c_contiguous
    expect(ValueError, lambda: ops.voxelize(arr, 0.2), "contiguous")


def test_coords_non_contiguous():
    wide = np.ascontiguousarray(np.repeat(COORDS, 2, axis=1))[:, ::2]
    col_major = np.asfortranarray(COORDS)
    for arr in (wide, col_major, np.ascontiguousarray(COORDS.T).T):
        assert not arr.flags.c_contiguous
        expect(ValueError, lambda a=arr: ops.kernel_map(a, COORDS, 3), "contiguous")
        expect(ValueError, lambda a=arr: ops.kernel_map(COORDS, a, 3), "contiguous")
        expect(ValueError, lambda a=arr: ops.downsample(a, 2), "contiguous")


def test_non_contiguous_torch_coords_are_made_contiguous():
    t = torch.from_numpy(np.ascontiguousarray(COORDS.T)).t()
    assert not t.is_contiguous()
    a, b = ops.kernel_map(t, t, 3), ops.kernel_map(COORDS, COORDS, 3)
    np.testing.assert_array_equal(a.in_idx, b.in_idx)
    np.testing.assert_array_equal(a.out_idx, b.out_idx)


def test_batch_wrong():
    expect(ValueError, lambda: ops.voxelize(PTS, 0.2, batch=np.zeros(19, np.int32)), "19")
    expect(ValueError, lambda: ops.voxelize(PTS, 0.2, batch=np.zeros(20, np.float32)), "integer")
    expect(ValueError, lambda: ops.voxelize(PTS, 0.2, batch=np.zeros((20, 1), np.int32)), "1-D")
    expect(OverflowError, lambda: ops.voxelize(PTS, 0.2, batch=np.full(20, -1)), "1023")
    expect(OverflowError, lambda: ops.voxelize(PTS, 0.2, batch=np.full(20, 1024)), "1023")


# ---- empty input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty_cloud(dtype):
    coords, inverse = ops.voxelize(np.zeros((0, 3), dtype), 0.2)
    assert coords.shape == (0, 3) and coords.dtype == np.int32
    assert inverse.shape == (0,) and inverse.dtype == np.int64
    coords, inverse = ops.voxelize(np.zeros((0, 3), dtype), 0.2, batch=np.zeros(0, np.int32))
    assert coords.shape == (0, 4) and inverse.shape == (0,)


def test_empty_coords_kernel_map_and_downsample():
    empty = np.zeros((0, 4), np.int32)
    km = ops.kernel_map(empty, empty, 3)
    assert len(km) == 0 and km.offset_ptr.tolist() == [0] * 28 and km.offsets.shape == (27, 3)
    km = ops.kernel_map(COORDS, empty, 3)
    assert len(km) == 0
    coarse, inverse = ops.downsample(empty, 2)
    assert coarse.shape == (0, 4) and inverse.shape == (0,)


def test_empty_sparse_tensor_conv():
    x = SparseTensor.from_points([np.zeros((0, 3), np.float32)], 0.2)
    assert len(x) == 0
    y = Conv3d(1, 4, 3)(x)
    assert y.feats.shape == (0, 4)
    z = Conv3d(4, 2, 2, stride=2)(y)
    assert z.feats.shape == (0, 2) and z.stride == 2


# ---- non-finite and out-of-range values --------------------------------------------------------------

@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_non_finite_points(value, dtype):
    p = PTS.astype(dtype)
    p[7, 1] = value
    expect(ValueError, lambda: ops.voxelize(p, 0.2), "non-finite|nan|inf", "7")


@pytest.mark.parametrize("sign", [1, -1])
def test_voxel_coordinate_overflow(sign):
    bound = ops.COORD_MAX if sign > 0 else ops.COORD_MIN
    assert ops.COORD_MAX == 131071 and ops.COORD_MIN == -131072
    inside = np.array([[bound + 0.5, 0.0, 0.0]])
    assert ops.voxelize(inside, 1.0)[0].tolist() == [[bound, 0, 0]]
    outside = np.array([[bound + sign + 0.5, 0.0, 0.0]])
    expect(OverflowError, lambda: ops.voxelize(outside, 1.0), str(ops.COORD_MAX) if sign > 0 else str(ops.COORD_MIN))
    expect(OverflowError, lambda: ops.voxelize(np.array([[0.0, 0.0, sign * 1e30]]), 0.2), "131071|131072")


def test_kernel_reach_overflow():
    m = ops.COORD_MAX
    at_max = np.array([[0, 0, m, 0]], np.int32)
    assert len(ops.kernel_map(at_max, at_max, 1)) == 1  # no reach: fine
    expect(OverflowError, lambda: ops.kernel_map(at_max, at_max, 3), "131071")
    near = np.array([[0, m - 1, 0, 0]], np.int32)
    assert len(ops.kernel_map(near, near, 3)) == 1
    expect(OverflowError, lambda: ops.kernel_map(near, near, 5), "131071")  # reach 2
    expect(OverflowError, lambda: ops.kernel_map(near, near, 3, tensor_stride=2), "131071")
    expect(OverflowError, lambda: ops.kernel_map(near, near, 3, dilation=2), "131071")
    low = np.array([[0, 0, 0, ops.COORD_MIN]], np.int32)
    expect(OverflowError, lambda: ops.kernel_map(low, low, 3), "131072")


def test_coords_beyond_key_range():
    far = np.array([[0, ops.COORD_MAX + 5, 0, 0]], np.int32)
    expect(OverflowError, lambda: ops.kernel_map(far, far, 1), "131071")
    expect(OverflowError, lambda: ops.downsample(far, 2), "131071")
    expect(OverflowError, lambda: ops.kernel_map(COORDS, far, 1), "131071")
    bad_batch = np.array([[-1, 0, 0, 0]], np.int32)
    expect(OverflowError, lambda: ops.kernel_map(bad_batch, bad_batch, 1))


@pytest.mark.parametrize("v", [0.0, -0.2, float("nan"), float("inf"), (0.2, 0.0, 0.2), (0.2, 0.2, float("nan"))])
def test_bad_voxel_size(v):
    expect(ValueError, lambda: ops.voxelize(PTS, v), "voxel size")


def test_voxel_size_wrong_length():
    expect(ValueError, lambda: ops.voxelize(PTS, (0.2, 0.2)), "3")


# ---- kernel-map parameters -----------------------------------------------------------------------

@pytest.mark.parametrize("k", [0, 32])
def test_bad_kernel_size(k):
    expect(ValueError, lambda: ops.kernel_map(COORDS, COORDS, k), "kernel_size", "31")
    expect(ValueError, lambda: ops.kernel_offsets(k), "kernel_size")


def test_largest_kernel_size_is_valid():
    assert ops.kernel_offsets(31).shape == (31**3, 3)


@pytest.mark.parametrize("kw", [{"tensor_stride": 0}, {"dilation": 0}, {"tensor_stride": -2}])
def test_bad_stride_or_dilation(kw):
    expect(ValueError, lambda: ops.kernel_map(COORDS, COORDS, 3, **kw), ">= 1")


def test_bad_downsample_stride():
    expect(ValueError, lambda: ops.downsample(COORDS, 0), ">= 1")
    expect(ValueError, lambda: ops.downsample(COORDS, 2, tensor_stride=0), ">= 1")


def test_duplicate_input_coords():
    dup = np.ascontiguousarray(np.concatenate([COORDS, COORDS[2:3]]))
    expect(ValueError, lambda: ops.kernel_map(dup, dup, 3), "duplicate")
    expect(ValueError, lambda: ops.kernel_map(dup, COORDS, 3), "duplicate")


# ---- layers --------------------------------------------------------------------------------------

def test_conv_transpose_without_target_coordinates():
    x = SparseTensor(torch.ones(len(COORDS), 2), COORDS * np.array([1, 2, 2, 2], np.int32), 2)
    expect(ValueError, lambda: ConvTranspose3d(2, 2, 2, stride=2)(x), "stride 1")
    y = SparseTensor(torch.ones(len(COORDS), 2), COORDS, 1)
    expect(ValueError, lambda: ConvTranspose3d(2, 2, 2, stride=2)(y), "stride")


def test_mismatched_feature_channels():
    x = SparseTensor(torch.ones(len(COORDS), 3), COORDS, 1)
    expect(ValueError, lambda: Conv3d(2, 4, 3)(x), "2", "3")
    m = x.manager.kernel_map(1, 1, 3, 1, False)
    expect(ValueError, lambda: sparse_conv(x.feats, torch.ones(27, 2, 4), m))
    expect(ValueError, lambda: sparse_conv(x.feats, torch.ones(8, 3, 4), m), "27")
    expect(ValueError, lambda: sparse_conv(x.feats, torch.ones(27, 3, 4, dtype=torch.float64), m), "dtype")


def test_bad_sparse_tensor():
    expect(ValueError, lambda: SparseTensor(torch.ones(3, 1), COORDS, 1), "rows")
    expect(ValueError, lambda: SparseTensor(torch.ones(4), COORDS, 1), "2-D")
    expect(ValueError, lambda: SparseTensor(torch.ones(4, 1), COORDS, 2), "multiple")
    expect(ValueError, lambda: SparseTensor(torch.ones(4, 1), COORDS, 0), "stride")
    expect(ValueError, lambda: SparseTensor(torch.ones(4, 1), COORDS.astype(np.int64), 1), "int32")


def test_bad_layer_arguments():
    expect(ValueError, lambda: Conv3d(0, 4, 3), "in_channels")
    expect(ValueError, lambda: Conv3d(1, 4, 0), "kernel_size")
    expect(ValueError, lambda: tenext.nn.DropPath(1.0), "drop")
    expect(ValueError, lambda: tenext.set_num_threads(0), "threads")


def test_tenext_error_hierarchy():
    assert issubclass(tenext.TenextError, Exception)
    assert tenext.TenextError is tenext.exceptions.TenextError is tenext._core.TenextError
    assert not issubclass(tenext.TenextError, ValueError)


# ---- never a panic ---------------------------------------------------------------------------------

_DTYPES = [np.float32, np.float64, np.int32, np.int64, np.uint8]


@st.composite
def _arrays(draw: st.DrawFn) -> np.ndarray:
    dtype = draw(st.sampled_from(_DTYPES))
    shape = draw(st.sampled_from([(0, 3), (0, 4), (5, 3), (5, 4), (3, 2), (6,), (2, 2, 4)]))
    if np.issubdtype(dtype, np.floating):
        vals = draw(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=1))
        base = np.full(shape, vals[0], dtype=dtype) + np.arange(np.prod(shape), dtype=dtype).reshape(shape)
    else:
        lo, hi = (0, 255) if dtype == np.uint8 else (-(2**31), 2**31 - 1)
        v = draw(st.integers(lo, hi))
        base = np.full(shape, v, dtype=np.int64)
        base = np.clip(base + np.arange(np.prod(shape)).reshape(shape), lo, hi).astype(dtype)
    if draw(st.booleans()) and base.ndim == 2:
        base = np.asfortranarray(base)
    return base


@settings(deadline=None, max_examples=150)
@given(a=_arrays(), b=_arrays(), k=st.integers(-2, 40), ts=st.integers(-1, 5), v=st.floats(allow_nan=True))
def test_fuzz_never_panics(a, b, k, ts, v):
    allowed = (ValueError, OverflowError, TypeError)
    for fn in (
        lambda: ops.voxelize(a, v),
        lambda: ops.kernel_map(a, b, k, tensor_stride=ts),
        lambda: ops.kernel_map(a, a, k, dilation=ts, transposed=True),
        lambda: ops.downsample(a, k, tensor_stride=ts),
        lambda: ops.kernel_offsets(k),
    ):
        try:
            fn()
        except BaseException as e:  # noqa: BLE001
            assert type(e).__name__ != "PanicException", f"Rust panic: {e}"
            assert isinstance(e, allowed), f"{type(e).__name__}: {e}"


def test_non_contiguous_torch_points_are_made_contiguous():
    t = torch.from_numpy(np.ascontiguousarray(PTS.T)).t()
    assert not t.is_contiguous()
    np.testing.assert_array_equal(ops.voxelize(t, 0.2)[0], ops.voxelize(PTS, 0.2)[0])


def test_binding_rejects_column_major_arrays():
    expect(ValueError, lambda: tenext._core.voxelize(np.asfortranarray(PTS), (0.2, 0.2, 0.2)), "contiguous")
    expect(ValueError, lambda: tenext._core.downsample(np.asfortranarray(COORDS), 2), "contiguous")
