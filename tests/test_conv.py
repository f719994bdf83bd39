"""Sparse convolutions against dense torch references (DESIGN.md section 3), gradcheck, thread identity."""

from __future__ import annotations

import copy

import _brute
import numpy as np
import pytest
import tenext
import torch
import torch.nn.functional as F  # noqa: N812
from tenext import ops
from tenext.nn import Conv3d, ConvTranspose3d
from tenext.sparse import SparseTensor, sparse_conv

ATOL = 1e-9
DTYPES = [torch.float64, torch.float32]


def _origin(coords: np.ndarray, unit: int) -> np.ndarray:
    """Per-axis minimum, floored to a multiple of ``unit`` (the dense grid's origin)."""
    return (coords[:, 1:].min(axis=0) // unit) * unit


def _grid(coords: np.ndarray, origin: np.ndarray, unit: int) -> tuple[np.ndarray, ...]:
    rel = coords[:, 1:].astype(np.int64) - origin
    assert (rel % unit == 0).all() and (rel >= 0).all()
    g = rel // unit
    return coords[:, 0].astype(np.int64), g[:, 0], g[:, 1], g[:, 2]


def _to_dense(
    coords: np.ndarray, feats: torch.Tensor, origin: np.ndarray, unit: int, size: int, batches: int
) -> torch.Tensor:
    b, gx, gy, gz = _grid(coords, origin, unit)
    assert max(gx.max(), gy.max(), gz.max()) < size
    x = torch.zeros(batches, feats.shape[1], size, size, size, dtype=feats.dtype)
    x[b, :, gx, gy, gz] = feats
    return x


def _read(dense: torch.Tensor, coords: np.ndarray, origin: np.ndarray, unit: int) -> torch.Tensor:
    b, gx, gy, gz = _grid(coords, origin, unit)
    assert max(gx.max(), gy.max(), gz.max()) < dense.shape[2], "dense output does not cover every site"
    return dense[b, :, gx, gy, gz]


def _dense_conv_weight(w: torch.Tensor, k: int) -> torch.Tensor:
    """``Wd[:, :, ix, iy, iz] = W[(ix*k + iy)*k + iz].T`` (C_out, C_in, k, k, k)."""
    return w.reshape(k, k, k, w.shape[1], w.shape[2]).permute(4, 3, 0, 1, 2).contiguous()


def _dense_transposed_weight(w: torch.Tensor, k: int) -> torch.Tensor:
    """``Wd[:, :, ix, iy, iz] = W[(ix*k + iy)*k + iz]`` (C_in, C_out, k, k, k)."""
    return w.reshape(k, k, k, w.shape[1], w.shape[2]).permute(3, 4, 0, 1, 2).contiguous()


def _padding(k: int, dil: int) -> int:
    return dil * (k - 1) // 2 if k % 2 else 0


def _randomize(layer: torch.nn.Module, seed: int) -> torch.nn.Module:
    g = torch.Generator().manual_seed(seed)
    layer = layer.double()
    with torch.no_grad():
        layer.weight.copy_(torch.randn(layer.weight.shape, generator=g, dtype=torch.float64))
        if layer.bias is not None:
            layer.bias.copy_(torch.randn(layer.bias.shape, generator=g, dtype=torch.float64))
    return layer


def _feats(n: int, c: int, seed: int) -> torch.Tensor:
    return torch.randn(n, c, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def _run(layer: torch.nn.Module, x: SparseTensor, dtype: torch.dtype) -> SparseTensor:
    """Run a float64 layer in ``dtype`` (float32 takes whichever backend ``auto`` picks)."""
    if dtype == torch.float64:
        return layer(x)
    y = copy.deepcopy(layer).to(dtype)(x.replace(x.feats.to(dtype)))
    assert y.feats.dtype == dtype
    return y.replace(y.feats.double())


def _assert_close(y: torch.Tensor, ref: torch.Tensor, dtype: torch.dtype) -> None:
    if dtype == torch.float64:
        torch.testing.assert_close(y, ref, atol=ATOL, rtol=0)
    else:
        torch.testing.assert_close(y.detach(), ref.detach(), atol=2e-5 * float(ref.detach().abs().max()), rtol=1e-5)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("bias", [False, True])
@pytest.mark.parametrize("dil", [1, 2])
@pytest.mark.parametrize("ts", [1, 2])
@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_submanifold_conv_matches_dense(make_coords, k, ts, dil, bias, dtype):
    coords = make_coords(10 * k + ts + 100 * dil, 60, batches=2, extent=4, tensor_stride=ts)
    x = SparseTensor(_feats(len(coords), 3, k), coords, ts)
    conv = _randomize(Conv3d(3, 4, k, stride=1, dilation=dil, bias=bias), k + ts)
    y = _run(conv, x, dtype)
    assert y.stride == ts and torch.equal(y.coords, x.coords)
    origin = _origin(coords, ts)
    size = int((coords[:, 1:].max() - origin.min()) // ts) + 1 + dil * (k - 1) + 2
    xd = _to_dense(coords, x.feats, origin, ts, size, 2)
    yd = F.conv3d(xd, _dense_conv_weight(conv.weight, k), conv.bias, padding=_padding(k, dil), dilation=dil)
    ref = _read(yd, coords, origin, ts)
    _assert_close(y.feats, ref, dtype)
    assert ref.abs().max() > 0.1


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dil", [1, 2])
@pytest.mark.parametrize("ts", [1, 2])
@pytest.mark.parametrize("k", [2, 3])
def test_strided_conv_matches_dense(make_coords, k, ts, dil, dtype):
    t = 2
    coords = make_coords(7 * k + ts + 50 * dil, 80, batches=2, extent=5, tensor_stride=ts)
    x = SparseTensor(_feats(len(coords), 2, k + 1), coords, ts)
    conv = _randomize(Conv3d(2, 3, k, stride=t, dilation=dil), 3 * k + ts)
    y = _run(conv, x, dtype)
    assert y.stride == t * ts
    ref_coarse, _ = _brute.downsample(coords, t, ts)
    np.testing.assert_array_equal(y.coords.numpy(), ref_coarse)
    origin = _origin(coords, t * ts)
    size = int((coords[:, 1:].max() - origin.min()) // ts) + 1 + dil * (k - 1) + 2 * t
    xd = _to_dense(coords, x.feats, origin, ts, size, 2)
    yd = F.conv3d(xd, _dense_conv_weight(conv.weight, k), stride=t, padding=_padding(k, dil), dilation=dil)
    ref = _read(yd, y.coords.numpy(), origin, t * ts)
    _assert_close(y.feats, ref, dtype)
    assert ref.abs().max() > 0.1


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("dil", [1, 2])
@pytest.mark.parametrize("ts", [1, 2])
@pytest.mark.parametrize("k", [2, 3])
def test_transposed_conv_matches_dense(make_coords, k, ts, dil, dtype):
    t = 2
    fine = make_coords(11 * k + ts + 70 * dil, 80, batches=2, extent=5, tensor_stride=ts)
    x_fine = SparseTensor(torch.ones(len(fine), 1, dtype=torch.float64), fine, ts)
    down = Conv3d(1, 1, 2, stride=t).double()(x_fine)  # creates the coarse set in the shared manager
    coarse = down.coords.numpy()
    x = SparseTensor(_feats(len(coarse), 3, k), down.coords, t * ts, manager=x_fine.manager)
    up = _randomize(ConvTranspose3d(3, 2, k, stride=t, dilation=dil), 5 * k + ts)
    y = _run(up, x, dtype)
    assert y.stride == ts and torch.equal(y.coords, x_fine.coords)
    origin = _origin(coarse, t * ts)
    size = int((coarse[:, 1:].max() - origin.min()) // (t * ts)) + 2 + dil * k
    xd = _to_dense(coarse, x.feats, origin, t * ts, size, 2)
    wd = _dense_transposed_weight(up.weight, k)
    yd = F.conv_transpose3d(xd, wd, stride=t, padding=_padding(k, dil), dilation=dil)
    ref = _read(yd, fine, origin, ts)
    _assert_close(y.feats, ref, dtype)
    assert ref.abs().max() > 0.1


def test_encoder_decoder_round_trip_matches_dense(make_coords):
    # Conv3d k=2 s=2 twice, then ConvTranspose3d back twice: strides 1 -> 2 -> 4 -> 2 -> 1.
    coords = make_coords(77, 120, batches=2, extent=6)
    x = SparseTensor(_feats(len(coords), 2, 0), coords, 1)
    d1 = _randomize(Conv3d(2, 2, 2, stride=2), 1)
    d2 = _randomize(Conv3d(2, 2, 2, stride=2), 2)
    u1 = _randomize(ConvTranspose3d(2, 2, 2, stride=2), 3)
    u2 = _randomize(ConvTranspose3d(2, 2, 2, stride=2), 4)
    y = u2(u1(d2(d1(x))))
    assert torch.equal(y.coords, x.coords) and y.stride == 1
    origin = _origin(coords, 4)
    size = int(coords[:, 1:].max() - origin.min()) + 5
    size += (-size) % 4
    h = _to_dense(coords, x.feats, origin, 1, size, 2)
    h = F.conv3d(h, _dense_conv_weight(d1.weight, 2), stride=2)
    h = F.conv3d(h, _dense_conv_weight(d2.weight, 2), stride=2)
    # Dense transposed convs produce every site; the sparse one only the encoder's: mask to those.
    mid = _to_dense(d1(x).coords.numpy(), torch.ones(len(d1(x)), 1, dtype=torch.float64), origin, 2, h.shape[2] * 2, 2)
    h = F.conv_transpose3d(h, _dense_transposed_weight(u1.weight, 2), stride=2) * mid
    h = F.conv_transpose3d(h, _dense_transposed_weight(u2.weight, 2), stride=2)
    torch.testing.assert_close(y.feats, _read(h, coords, origin, 1), atol=ATOL, rtol=0)


# ---- gradcheck -----------------------------------------------------------------------------------

def _maps(make_coords):
    coords = make_coords(5, 18, batches=2, extent=2)
    x = SparseTensor(torch.zeros(len(coords), 1), coords, 1)
    mgr = x.manager
    mgr.downsampled(1, 2)
    return {
        "submanifold": (mgr.kernel_map(1, 1, 3, 1, False), len(coords), 27),
        "strided": (mgr.kernel_map(1, 2, 2, 1, False), len(coords), 8),
        "transposed": (mgr.kernel_map(2, 1, 2, 1, True), len(mgr.coords(2)), 8),
        "transposed_k3": (mgr.kernel_map(2, 1, 3, 1, True), len(mgr.coords(2)), 27),
    }


@pytest.mark.parametrize("kind", ["submanifold", "strided", "transposed", "transposed_k3"])
def test_sparse_conv_gradcheck(make_coords, kind):
    m, n_in, kk = _maps(make_coords)[kind]
    assert m.n_pairs > n_in // 2
    g = torch.Generator().manual_seed(3)
    feats = torch.randn(n_in, 2, dtype=torch.float64, generator=g, requires_grad=True)
    weight = torch.randn(kk, 2, 2, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f, w: sparse_conv(f, w, m), (feats, weight), eps=1e-6, atol=1e-7)


def test_conv_backward_matches_dense_autograd(make_coords):
    coords = make_coords(8, 50, batches=2, extent=4)
    feats = _feats(len(coords), 2, 1).requires_grad_(True)
    conv = _randomize(Conv3d(2, 3, 3), 2)
    y = conv(SparseTensor(feats, coords, 1))
    gy = _feats(len(coords), 3, 9)
    (y.feats * gy).sum().backward()
    origin = _origin(coords, 1)
    size = int(coords[:, 1:].max() - origin.min()) + 3
    fd = feats.detach().clone().requires_grad_(True)
    wd = _dense_conv_weight(conv.weight.detach(), 3).requires_grad_(True)
    yd = _read(F.conv3d(_to_dense(coords, fd, origin, 1, size, 2), wd, padding=1), coords, origin, 1)
    (yd * gy).sum().backward()
    torch.testing.assert_close(feats.grad, fd.grad, atol=ATOL, rtol=0)
    torch.testing.assert_close(_dense_conv_weight(conv.weight.grad, 3), wd.grad, atol=ATOL, rtol=0)


@pytest.mark.parametrize("kind", ["submanifold", "strided", "transposed"])
def test_float32_backward_matches_float64(make_coords, kind):
    # The float64 path is gradchecked above; float32 (whatever backend "auto" picks) must agree with it.
    coords = make_coords(21, 120, batches=2, extent=5)
    base = SparseTensor(torch.ones(len(coords), 1, dtype=torch.float64), coords, 1)
    if kind == "submanifold":
        layer, x = _randomize(Conv3d(3, 4, 3), 1), base
    elif kind == "strided":
        layer, x = _randomize(Conv3d(3, 4, 2, stride=2), 2), base
    else:
        down = Conv3d(1, 1, 2, stride=2).double()(base)
        layer, x = _randomize(ConvTranspose3d(3, 4, 2, stride=2), 3), down
    feats = _feats(len(x), 3, 4)
    grads = {}
    for dtype in DTYPES:
        lay = copy.deepcopy(layer).to(dtype)
        f = feats.to(dtype).detach().requires_grad_(True)
        y = lay(x.replace(f))
        gy = _feats(len(y), 4, 5).to(dtype)
        (y.feats * gy).sum().backward()
        grads[dtype] = (y.feats.detach().double(), f.grad.double(), lay.weight.grad.double())
    for a, b in zip(grads[torch.float32], grads[torch.float64], strict=True):
        assert b.abs().max() > 0.1
        torch.testing.assert_close(a, b, atol=2e-5 * float(b.abs().max()), rtol=1e-5)


# ---- thread identity -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def big_cloud() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    n = 130_000
    p = np.empty((n, 3), dtype=np.float32)
    p[:, :2] = rng.uniform(-40, 40, size=(n, 2))
    p[:, 2] = rng.uniform(-2, 2, size=n)
    return p, rng.integers(0, 2, size=n).astype(np.int32)


def _rust_outputs(p: np.ndarray, batch: np.ndarray) -> list[np.ndarray]:
    coords, inverse = ops.voxelize(p, 0.2, batch=batch)
    km = ops.kernel_map(coords, coords, 3)
    coarse, cinv = ops.downsample(coords, 2)
    down = ops.kernel_map(coords, coarse, 2)
    return [coords, inverse, km.in_idx, km.out_idx, km.offset_ptr,
            coarse, cinv, down.in_idx, down.out_idx, down.offset_ptr]


def test_rust_outputs_identical_across_thread_counts(big_cloud):
    p, batch = big_cloud
    tenext.set_num_threads(1)
    one = _rust_outputs(p, batch)
    tenext.set_num_threads(2)
    two = _rust_outputs(p, batch)
    assert len(one[0]) >= 100_000
    for a, b in zip(one, two, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_conv_forward_close_across_thread_counts(big_cloud):
    p, batch = big_cloud
    x = SparseTensor.from_points([p[batch == 0], p[batch == 1]], 0.2)
    assert len(x) >= 100_000
    feats = torch.randn(len(x), 4, generator=torch.Generator().manual_seed(0))
    x = x.replace(feats)
    conv = Conv3d(4, 4, 3)
    out = []
    with torch.no_grad():
        for n in (1, 2):  # torch's pool (gather-GEMM-scatter) and the core's (fused path) together
            torch.set_num_threads(n)
            tenext.set_num_threads(n)
            x.manager.clear_maps()
            out.append(conv(x).feats)
    y1, y2 = out
    assert y1.abs().max() > 0.1
    assert (y1 - y2).abs().max() <= 1e-6 * y1.abs().max()
