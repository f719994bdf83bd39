"""`SparseTensor`, `cat`, the coordinate manager and the per-voxel layers."""

from __future__ import annotations

import _brute
import numpy as np
import pytest
import tenext
import torch
from tenext import nn as snn
from tenext.sparse import SparseTensor, cat


def _scans(rng: np.random.Generator, n: int, width: int = 3) -> list[np.ndarray]:
    return [(rng.standard_normal((200 + 50 * i, width)) * 2).astype(np.float32) for i in range(n)]


@pytest.mark.parametrize("n_scans", [1, 2, 3])
def test_from_points_batches_scans(rng, n_scans):
    scans = _scans(rng, n_scans)
    x = SparseTensor.from_points(scans, 0.3)
    xyz = np.concatenate(scans)
    batch = np.repeat(np.arange(n_scans), [len(s) for s in scans])
    ref_coords, ref_inverse = _brute.voxelize(xyz, 0.3, batch)
    assert x.coords.dtype == torch.int32 and x.coords.shape == (len(ref_coords), 4)
    np.testing.assert_array_equal(x.coords.numpy(), ref_coords)
    np.testing.assert_array_equal(x.point_inverse, ref_inverse)
    assert x.feats.dtype == torch.float32 and x.feats.shape == (len(ref_coords), 1)
    assert torch.equal(x.feats, torch.ones_like(x.feats))
    assert x.stride == 1 and len(x) == len(ref_coords)
    assert sorted(set(x.coords[:, 0].tolist())) == list(range(n_scans))


def test_from_points_kitti_rows_and_single_array(rng):
    scan = (rng.standard_normal((300, 4)) * 2).astype(np.float32)  # x, y, z, intensity
    a = SparseTensor.from_points([scan], 0.2)
    b = SparseTensor.from_points(scan, 0.2)
    c = SparseTensor.from_points([torch.from_numpy(scan[:, :3].copy())], 0.2)
    for t in (b, c):
        assert torch.equal(a.coords, t.coords)
        np.testing.assert_array_equal(a.point_inverse, t.point_inverse)
    assert (a.coords[:, 0] == 0).all()
    d = SparseTensor.from_points([scan], 0.2, dtype=torch.float64)
    assert d.feats.dtype == torch.float64


@pytest.mark.parametrize("n_scans", [1, 3])
def test_to_points_slices_voxel_features(rng, n_scans):
    scans = _scans(rng, n_scans)
    x = SparseTensor.from_points(scans, 0.25)
    # Give each voxel a feature that encodes its coordinates; every point must get its own voxel's.
    x = x.replace(x.coords.to(torch.float64))
    per_point = x.to_points()
    xyz = np.concatenate(scans)
    batch = np.repeat(np.arange(n_scans), [len(s) for s in scans])
    expected = np.concatenate([batch[:, None], np.floor(xyz.astype(np.float64) / 0.25)], axis=1)
    np.testing.assert_array_equal(per_point.numpy(), expected)
    parts = x.to_points(split=True)
    assert [len(p) for p in parts] == [len(s) for s in scans]
    for b, part in enumerate(parts):
        assert (part[:, 0] == b).all()
    assert torch.equal(torch.cat(parts), per_point)


def test_to_points_after_convolutions(rng):
    # The point map belongs to the stride-1 coordinate set, so it survives convs and a down/up round trip.
    x = SparseTensor.from_points(_scans(rng, 2), 0.3)
    y = snn.Conv3d(1, 3, 3)(x)
    per_point = y.to_points()
    torch.testing.assert_close(per_point, y.feats[torch.from_numpy(x.point_inverse)])
    up = snn.ConvTranspose3d(2, 2, 2, stride=2)(snn.Conv3d(3, 2, 2, stride=2)(y))
    assert up.to_points().shape == (len(x.point_inverse), 2)
    assert [len(p) for p in up.to_points(split=True)] == [200, 250]


def test_to_points_gradients_flow(rng):
    x = SparseTensor.from_points(_scans(rng, 2), 0.3)
    f = torch.randn(len(x), 2, requires_grad=True)
    y = x.replace(f).to_points()
    y.sum().backward()
    counts = np.bincount(x.point_inverse, minlength=len(x))
    np.testing.assert_array_equal(f.grad[:, 0].numpy(), counts.astype(np.float32))


def test_to_points_needs_stride_one(rng):
    x = SparseTensor.from_points(_scans(rng, 1), 0.3)
    y = snn.Conv3d(1, 1, 2, stride=2)(x)
    with pytest.raises(ValueError, match="stride"):
        y.to_points()
    z = SparseTensor(torch.ones(len(x), 1), x.coords, 1)
    with pytest.raises(ValueError, match="from_points"):
        z.to_points()


def test_cat_on_equal_coordinates(rng):
    x = SparseTensor.from_points(_scans(rng, 2), 0.3)
    a = x.replace(torch.randn(len(x), 2))
    b = x.replace(torch.randn(len(x), 3))
    c = cat(a, b)
    assert torch.equal(c.feats, torch.cat([a.feats, b.feats], dim=1))
    assert torch.equal(c.coords, x.coords) and c.stride == x.stride
    assert torch.equal(cat([a, b]).feats, c.feats)
    # Equal coordinates in another manager also qualify.
    other = SparseTensor(torch.randn(len(x), 1), x.coords.clone(), 1)
    assert cat(a, other).feats.shape == (len(x), 3)
    # Point maps survive cat.
    assert c.to_points().shape[0] == len(x.point_inverse)


def test_cat_rejects_different_coordinates(rng):
    x = SparseTensor.from_points(_scans(rng, 1), 0.3)
    y = SparseTensor.from_points(_scans(np.random.default_rng(99), 1), 0.3)
    with pytest.raises(ValueError, match="same coordinates"):
        cat(x, y)
    down = snn.Conv3d(1, 1, 2, stride=2)(x)
    with pytest.raises(ValueError, match="same coordinates"):
        cat(x, down)
    with pytest.raises(ValueError):
        cat()


def test_manager_caches_maps_and_shares_coordinates(rng):
    x = SparseTensor.from_points(_scans(rng, 2), 0.3)
    conv = snn.Conv3d(1, 2, 3)
    y = conv(x)
    assert y.manager is x.manager
    m1 = x.manager.kernel_map(1, 1, 3, 1, False)
    conv(y.replace(torch.ones(len(y), 1)))
    assert x.manager.kernel_map(1, 1, 3, 1, False) is m1
    down = snn.Conv3d(1, 1, 2, stride=2)(x)
    ref_coarse, _ = _brute.downsample(x.coords.numpy(), 2)
    np.testing.assert_array_equal(down.coords.numpy(), ref_coarse)
    assert x.manager.strides == [1, 2]
    up = snn.ConvTranspose3d(1, 1, 2, stride=2)(down)
    assert torch.equal(up.coords, x.coords)


# ---- DropPath ------------------------------------------------------------------------------------

def _drop_input(rng: np.random.Generator, n_scans: int = 3) -> SparseTensor:
    x = SparseTensor.from_points(_scans(rng, n_scans), 0.3)
    return x.replace(torch.rand(len(x), 4, generator=torch.Generator().manual_seed(1)) + 0.5)  # no zeros


def test_drop_path_per_voxel(rng):
    x = _drop_input(rng)
    p = 0.4
    layer = snn.DropPath(p).train()
    torch.manual_seed(0)
    y = layer(x)
    assert torch.equal(y.coords, x.coords)
    dropped = (y.feats == 0).all(dim=1)
    kept = torch.isclose(y.feats, x.feats / (1 - p), rtol=1e-6, atol=0).all(dim=1)
    assert bool((dropped | kept).all()), "each row is either dropped entirely or scaled by 1/(1-p)"
    frac = dropped.double().mean().item()
    assert abs(frac - p) < 0.1, frac
    # The mask is per voxel, not per scan: every scan has both kept and dropped voxels.
    for b in range(3):
        rows = x.coords[:, 0] == b
        assert dropped[rows].any() and kept[rows].any()


def test_drop_path_per_sample(rng):
    x = _drop_input(rng)
    p = 0.5
    layer = snn.DropPath(p, per_sample=True).train()
    torch.manual_seed(0)
    seen = set()
    for _ in range(12):
        y = layer(x)
        for b in range(3):
            rows = x.coords[:, 0] == b
            f = y.feats[rows]
            if (f == 0).all():
                seen.add("dropped")
            else:
                torch.testing.assert_close(f, x.feats[rows] / (1 - p), rtol=1e-6, atol=0)
                seen.add("kept")
    assert seen == {"dropped", "kept"}


def test_drop_path_eval_and_zero_rate_are_identity(rng):
    x = _drop_input(rng)
    assert torch.equal(snn.DropPath(0.3).eval()(x).feats, x.feats)
    assert torch.equal(snn.DropPath(0.0).train()(x).feats, x.feats)


def test_drop_path_expectation(rng):
    x = _drop_input(rng)
    layer = snn.DropPath(0.3).train()
    torch.manual_seed(1)
    mean = torch.stack([layer(x).feats for _ in range(200)]).mean(0)
    assert (mean / x.feats - 1).abs().mean() < 0.05


# ---- per-voxel layers ----------------------------------------------------------------------------

@pytest.mark.parametrize(
    "make",
    [
        lambda: (snn.Linear(4, 3), torch.nn.functional.linear),
        lambda: (snn.LayerNorm(4), None),
        lambda: (snn.BatchNorm(4), None),
        lambda: (snn.ReLU(), torch.relu),
        lambda: (snn.GELU(), torch.nn.functional.gelu),
    ],
    ids=["linear", "layernorm", "batchnorm", "relu", "gelu"],
)
def test_per_voxel_layers_act_on_feats(rng, make):
    torch.manual_seed(0)
    layer, _ = make()
    x = SparseTensor.from_points(_scans(rng, 2), 0.3)
    x = x.replace(torch.randn(len(x), 4))
    with torch.no_grad():
        if isinstance(layer, torch.nn.LayerNorm | torch.nn.BatchNorm1d):
            layer.weight.uniform_(0.5, 1.5)
            layer.bias.uniform_(-0.5, 0.5)
        y = layer(x)
    assert y.manager is x.manager and y.stride == x.stride and torch.equal(y.coords, x.coords)
    f = x.feats
    if isinstance(layer, torch.nn.Linear):
        ref = f @ layer.weight.T + layer.bias
    elif isinstance(layer, torch.nn.LayerNorm):
        mu, var = f.mean(1, keepdim=True), f.var(1, unbiased=False, keepdim=True)
        ref = (f - mu) / torch.sqrt(var + 1e-5) * layer.weight + layer.bias
    elif isinstance(layer, torch.nn.BatchNorm1d):
        mu, var = f.mean(0), f.var(0, unbiased=False)
        ref = (f - mu) / torch.sqrt(var + layer.eps) * layer.weight + layer.bias
    elif isinstance(layer, torch.nn.ReLU):
        ref = f.clamp(min=0)
    else:
        ref = 0.5 * f * (1 + torch.erf(f / 2**0.5))
    torch.testing.assert_close(y.feats, ref, atol=1e-5, rtol=1e-5)
    # Point maps survive per-voxel layers.
    assert y.to_points().shape == (len(x.point_inverse), y.feats.shape[1])


def test_layers_reject_plain_tensors():
    with pytest.raises(TypeError):
        snn.ReLU()(torch.ones(3, 2))
    with pytest.raises(TypeError):
        snn.Conv3d(1, 1, 3)(torch.ones(3, 1))


def test_build_info():
    info = tenext.build_info()
    assert info["profile"] in ("release", "debug")
    assert isinstance(info["dispatched_isa"], str) and info["dispatched_isa"]
    assert info["num_threads"] == tenext.get_num_threads()


@pytest.mark.parametrize("kernel", [2, 3])
def test_transposed_map_reused_from_the_down_map_equals_a_fresh_search(kernel: int) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-4, 4, (3000, 3)).astype(np.float32)
    x = tenext.SparseTensor.from_points([pts], 0.2)
    mgr = x.manager
    coarse = mgr.downsampled(1, 2)
    mgr.kernel_map(1, coarse, kernel, 1, False)  # the encoder's down map
    derived = mgr.kernel_map(coarse, 1, kernel, 1, True)
    fresh = tenext.ops.kernel_map(mgr.coords(coarse), mgr.coords(1), kernel, tensor_stride=1, transposed=True)
    np.testing.assert_array_equal(derived.pairs_in, fresh.in_idx)
    np.testing.assert_array_equal(derived.pairs_out, fresh.out_idx)
    assert derived.offset_ptr == [int(v) for v in fresh.offset_ptr]


@pytest.mark.parametrize(("small", "big", "stride", "dilation"), [(5, 7, 1, 1), (3, 7, 2, 1), (1, 5, 1, 2), (3, 5, 4, 1)])
def test_smaller_kernel_cut_from_an_expected_larger_one_equals_a_fresh_search(small, big, stride, dilation) -> None:
    rng = np.random.default_rng(small * 100 + big)
    pts = rng.uniform(-3, 3, (4000, 3)).astype(np.float32)
    x = tenext.SparseTensor.from_points([pts, pts[::2] + 0.07], 0.15)
    mgr = x.manager
    s = 1
    while s < stride:
        s = mgr.downsampled(s, 2)
    mgr.expect_kernels(stride, (small, big), dilation)
    cut = mgr.kernel_map(stride, stride, small, dilation, False)
    assert (stride, stride, big, dilation, False) in mgr._maps, "the larger map is built first"
    fresh = tenext.ops.kernel_map(mgr.coords(stride), mgr.coords(stride), small, tensor_stride=stride, dilation=dilation)
    np.testing.assert_array_equal(cut.pairs_in, fresh.in_idx)
    np.testing.assert_array_equal(cut.pairs_out, fresh.out_idx)
    assert cut.offset_ptr == [int(v) for v in fresh.offset_ptr]
    ptr = cut.offset_ptr
    assert cut.active == [(k, ptr[k], ptr[k + 1]) for k in range(len(ptr) - 1) if ptr[k + 1] > ptr[k]]
    # its fused plan is cut from the larger map's plan; it computes what a plan of the fresh map does
    n = mgr.coords(stride).shape[0]
    f = rng.normal(size=(n, 3)).astype(np.float32)
    w = rng.normal(size=(small**3, 3, 5)).astype(np.float32)
    g = rng.normal(size=(n, 5)).astype(np.float32)
    fresh_plan = tenext.sparse.ops.conv_plan(fresh.in_idx, fresh.out_idx, fresh.offset_ptr, n, n)
    plan = cut.plan(n)
    assert cut._sub_of is not None and plan.n_pairs == fresh_plan.n_pairs
    np.testing.assert_array_equal(plan.forward(f, w), fresh_plan.forward(f, w))
    np.testing.assert_array_equal(plan.backward_features(g, w), fresh_plan.backward_features(g, w))
    np.testing.assert_array_equal(plan.backward_weight(f, g), fresh_plan.backward_weight(f, g))


def test_even_or_unexpected_kernels_are_searched_directly() -> None:
    rng = np.random.default_rng(0)
    x = tenext.SparseTensor.from_points([rng.uniform(-2, 2, (1000, 3)).astype(np.float32)], 0.2)
    mgr = x.manager
    mgr.expect_kernels(1, (2, 7))
    mgr.kernel_map(1, 1, 2, 1, False)
    mgr.kernel_map(1, 1, 3, 1, False)  # 3 was not announced, but a 7^3 map is: cut from it
    assert (1, 1, 7, 1, False) in mgr._maps
    other = tenext.SparseTensor.from_points([rng.uniform(-2, 2, (1000, 3)).astype(np.float32)], 0.2).manager
    other.kernel_map(1, 1, 3, 1, False)
    assert list(other._maps) == [(1, 1, 3, 1, False)]


@pytest.mark.parametrize(("kernel", "tensor_stride"), [(2, 1), (2, 2), (4, 1)])
def test_strided_map_read_off_the_downsample_equals_a_fresh_search(kernel: int, tensor_stride: int) -> None:
    rng = np.random.default_rng(kernel + tensor_stride)
    pts = rng.uniform(-4, 4, (5000, 3)).astype(np.float32)
    x = tenext.SparseTensor.from_points([pts, pts[::3] * 0.7], 0.15)
    mgr = x.manager
    fine = 1 if tensor_stride == 1 else mgr.downsampled(1, tensor_stride)
    coarse = mgr.downsampled(fine, kernel)
    derived = mgr.kernel_map(fine, coarse, kernel, 1, False)
    fresh = tenext.ops.kernel_map(mgr.coords(fine), mgr.coords(coarse), kernel, tensor_stride=fine)
    np.testing.assert_array_equal(derived.pairs_in, fresh.in_idx)
    np.testing.assert_array_equal(derived.pairs_out, fresh.out_idx)
    assert derived.offset_ptr == [int(v) for v in fresh.offset_ptr]
    # the transposed map derived from it still equals its own fresh search
    up = mgr.kernel_map(coarse, fine, kernel, 1, True)
    fresh_up = tenext.ops.kernel_map(mgr.coords(coarse), mgr.coords(fine), kernel, tensor_stride=fine, transposed=True)
    np.testing.assert_array_equal(up.pairs_in, fresh_up.in_idx)
    np.testing.assert_array_equal(up.pairs_out, fresh_up.out_idx)


def test_strided_map_from_downsample_rejects_sets_that_do_not_match() -> None:
    fine = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [0, 4, 0, 0]], np.int32)
    coarse, inverse = tenext.ops.downsample(fine, 2)
    m = tenext.sparse.ops.strided_map_from_downsample(fine, coarse, inverse, 2)
    assert len(m) == 3
    with pytest.raises(ValueError, match="even"):
        tenext.sparse.ops.strided_map_from_downsample(fine, coarse, inverse, 3)
    with pytest.raises(ValueError, match="outside coarse"):
        tenext.sparse.ops.strided_map_from_downsample(fine, coarse, np.array([0, 0, 9]), 2)
    with pytest.raises(ValueError, match="kernel offset"):
        tenext.sparse.ops.strided_map_from_downsample(fine, coarse, np.array([0, 0, 0]), 2)
    with pytest.raises(ValueError, match="rows"):
        tenext.sparse.ops.strided_map_from_downsample(fine, coarse, inverse[:2], 2)
