"""The fused Rust sparse convolution against the torch gather-GEMM-scatter reference."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import tenext
import torch
from tenext import _core, ops
from tenext.sparse import conv as sconv
from tenext.sparse import ops as sparse_ops
from tenext.sparse.conv import MapTensors, set_conv_backend, sparse_conv

SCAN = Path(__file__).resolve().parents[1].parent / "shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin"


@pytest.fixture(autouse=True)
def _reset_backend() -> Iterator[None]:
    threads = tenext.get_num_threads()
    yield
    set_conv_backend(None)
    tenext.set_num_threads(threads)


def _coords(n_points: int = 4000, seed: int = 0, voxel: float = 0.4) -> np.ndarray:
    if SCAN.exists():
        pts = np.fromfile(SCAN, dtype=np.float32).reshape(-1, 4)[:, :3]
        pts = np.ascontiguousarray(pts[np.abs(pts).max(axis=1) < 12.0])
    else:
        pts = np.random.default_rng(seed).uniform(-10, 10, (n_points, 3)).astype(np.float32)
    coords, _ = ops.voxelize(pts, voxel, batch=np.zeros(len(pts), np.int32))
    return coords


def _maps() -> list[tuple[str, MapTensors, int]]:
    c = _coords()
    out = []
    for k in (3, 5):
        km = ops.kernel_map(c, c, k)
        out.append((f"subm{k}", MapTensors.from_map(km, n_out=len(c), n_in=len(c)), len(c)))
    coarse, _ = ops.downsample(c, 2)
    km = ops.kernel_map(c, coarse, 2)
    out.append(("down2", MapTensors.from_map(km, n_out=len(coarse), n_in=len(c)), len(c)))
    up = ops.kernel_map(coarse, c, 2, transposed=True)
    out.append(("up2", MapTensors.from_map(up, n_out=len(c), n_in=len(coarse)), len(coarse)))
    # shuffled rows through `kernel_map_plan`: the dense 7^3 map runs in sorted order (features
    # gathered, rows written back), the sparser 3^3 one in caller order
    cs = _shuffled(c)
    for k in (3, 7):
        ptr, plan = sparse_ops.kernel_map_plan(cs, cs, k)
        out.append((f"shuffled{k}", MapTensors.from_plan(ptr, plan, n_out=len(cs)), len(cs)))
    return out


def _shuffled(c: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(c[np.random.default_rng(5).permutation(len(c))])


MAPS = _maps()


def _reference(feats: torch.Tensor, weight: torch.Tensor, m: MapTensors) -> torch.Tensor:
    set_conv_backend("torch")
    try:
        return sparse_conv(feats, weight, m)
    finally:
        set_conv_backend(None)


@pytest.mark.parametrize(("name", "m", "n_in"), MAPS, ids=[x[0] for x in MAPS])
@pytest.mark.parametrize(("c_in", "c_out"), [(1, 32), (8, 8), (16, 24), (32, 32), (64, 64), (13, 7)])
def test_forward_matches_float64_reference(name: str, m: MapTensors, n_in: int, c_in: int, c_out: int) -> None:
    g = torch.Generator().manual_seed(c_in * 100 + c_out)
    k = len(m.offset_ptr) - 1
    x = torch.randn(n_in, c_in, generator=g)
    w = torch.randn(k, c_in, c_out, generator=g)
    set_conv_backend("fused")
    got = sparse_conv(x, w, m)
    ref = _reference(x.double(), w.double(), m)
    assert got.dtype == torch.float32 and got.shape == (m.n_out, c_out)
    torch.testing.assert_close(got.double(), ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


@pytest.mark.parametrize(("name", "m", "n_in"), MAPS, ids=[x[0] for x in MAPS])
@pytest.mark.parametrize(("c_in", "c_out"), [(8, 8), (24, 16), (64, 32)])
def test_backward_matches_torch_autograd(name: str, m: MapTensors, n_in: int, c_in: int, c_out: int) -> None:
    g = torch.Generator().manual_seed(7)
    k = len(m.offset_ptr) - 1
    x = torch.randn(n_in, c_in, generator=g)
    w = torch.randn(k, c_in, c_out, generator=g) / c_in**0.5
    gy = torch.randn(m.n_out, c_out, generator=g)

    def grads(backend: str, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        set_conv_backend(backend)
        xx, ww = x.detach().to(dtype).clone().requires_grad_(), w.detach().to(dtype).clone().requires_grad_()
        sparse_conv(xx, ww, m).backward(gy.to(dtype))
        return xx.grad, ww.grad

    fx, fw = grads("fused", torch.float32)
    tx, tw = grads("torch", torch.float32)
    dx, dw = grads("torch", torch.float64)
    for got, ref32, ref64 in ((fx, tx, dx), (fw, tw, dw)):
        scale = float(ref64.abs().max())
        torch.testing.assert_close(got.double(), ref64, rtol=1e-5, atol=1e-5 * scale)
        torch.testing.assert_close(got, ref32, rtol=1e-4, atol=1e-5 * scale)


@pytest.mark.parametrize(("name", "m", "n_in"), MAPS, ids=[x[0] for x in MAPS])
def test_bitwise_identical_at_one_and_two_threads(name: str, m: MapTensors, n_in: int) -> None:
    g = torch.Generator().manual_seed(3)
    k = len(m.offset_ptr) - 1
    x = torch.randn(n_in, 24, generator=g)
    w = torch.randn(k, 24, 32, generator=g)
    gy = torch.randn(m.n_out, 32, generator=g)
    set_conv_backend("fused")
    runs = []
    for t in (1, 2, 1, 2):
        tenext.set_num_threads(t)
        xx, ww = x.clone().requires_grad_(), w.clone().requires_grad_()
        y = sparse_conv(xx, ww, m)
        y.backward(gy)
        runs.append((y.detach(), xx.grad, ww.grad))
    for r in runs[1:]:
        for a, b in zip(runs[0], r, strict=True):
            assert torch.equal(a, b)


def test_dense_maps_of_unsorted_rows_run_in_sorted_order() -> None:
    """Which plans take the sorted order, and that it is the same convolution, bit for bit."""
    c = _coords()
    cs = _shuffled(c)
    g = torch.Generator().manual_seed(9)
    for k, rows, want in ((7, cs, True), (3, cs, False), (7, c, False)):
        ptr, plan = sparse_ops.kernel_map_plan(rows, rows, k)
        assert plan.sorted_order == want, (k, want)
        km = ops.kernel_map(rows, rows, k)
        np.testing.assert_array_equal(ptr, km.offset_ptr)
        in_idx, out_idx = plan.pairs()
        np.testing.assert_array_equal(in_idx, km.in_idx)
        np.testing.assert_array_equal(out_idx, km.out_idx)
        caller = _core.ConvPlan(km.in_idx, km.out_idx, km.offset_ptr, len(rows), len(rows))
        x = torch.randn(len(rows), 16, generator=g).numpy()
        w = (torch.randn(k**3, 16, 16, generator=g) / 16).numpy()
        np.testing.assert_array_equal(plan.forward(x, w), caller.forward(x, w))
        np.testing.assert_array_equal(plan.backward_features(x, w), caller.backward_features(x, w))


def test_backend_selection(monkeypatch: pytest.MonkeyPatch) -> None:
    _, m, n_in = MAPS[0]
    x, w = torch.randn(n_in, 8), torch.randn(27, 8, 8)
    calls: list[str] = []
    monkeypatch.setattr(sconv._FusedConv, "apply", lambda *a: calls.append("fused") or torch.zeros(1))
    monkeypatch.setattr(sconv._GatherGemmScatter, "apply", lambda *a: calls.append("torch") or torch.zeros(1))
    set_conv_backend(None)
    monkeypatch.setenv("TENEXT_CONV_BACKEND", "torch")
    sparse_conv(x, w, m)
    monkeypatch.setenv("TENEXT_CONV_BACKEND", "fused")
    sparse_conv(x, w, m)
    sparse_conv(x.double(), w.double(), m)  # float64 always takes the torch reference
    set_conv_backend("torch")  # the setter wins over the environment
    sparse_conv(x, w, m)
    monkeypatch.delenv("TENEXT_CONV_BACKEND")
    set_conv_backend(None)
    sparse_conv(x, w, m)
    auto = "fused" if tenext.build_info()["fused_conv"] else "torch"
    assert calls == ["torch", "fused", "torch", "torch", auto]
    with pytest.raises(ValueError):
        set_conv_backend("cuda")
    monkeypatch.setenv("TENEXT_CONV_BACKEND", "bogus")
    with pytest.raises(ValueError):
        sparse_conv(x, w, m)


def test_float64_gradcheck_still_uses_torch_path() -> None:
    c = _coords()[:200]
    km = ops.kernel_map(c, c, 3)
    m = MapTensors.from_map(km, n_out=len(c), n_in=len(c))
    x = torch.randn(len(c), 3, dtype=torch.float64, requires_grad=True)
    w = torch.randn(27, 3, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: sparse_conv(a, b, m), (x, w))


def test_conv_plan_binding_rejects_bad_input() -> None:
    ok = (np.array([0, 1], np.int32), np.array([0, 0], np.int32), np.array([0, 1, 2], np.int64))
    with pytest.raises(IndexError):
        _core.ConvPlan(np.array([0, 5], np.int32), ok[1], ok[2], 2, 1)
    with pytest.raises(ValueError):
        _core.ConvPlan(ok[0], ok[1], np.array([0, 2], np.int64), 2, 1)  # duplicate output at one offset
    with pytest.raises(ValueError):
        _core.ConvPlan(ok[0].astype(np.int64), ok[1], ok[2], 2, 1)
    plan = _core.ConvPlan(*ok, 2, 1)
    assert (plan.n_in, plan.n_out, plan.n_offsets, plan.n_pairs) == (2, 1, 2, 2)
    w = np.ones((2, 3, 4), np.float32)
    assert plan.forward(np.ones((2, 3), np.float32), w).shape == (1, 4)
    with pytest.raises(ValueError):
        plan.forward(np.ones((2, 3), np.float64), w)
    with pytest.raises(ValueError):
        plan.forward(np.ones((2, 2), np.float32), w)
    with pytest.raises(ValueError):
        plan.forward(np.ones((3, 3), np.float32), w)
    with pytest.raises(ValueError):
        plan.forward(np.ones((2, 3), np.float32), np.ones((3, 3, 4), np.float32))
    with pytest.raises(ValueError):
        plan.forward(np.ones((2, 6), np.float32)[:, ::2], w)  # not contiguous
    with pytest.raises(ValueError):
        plan.forward(np.asfortranarray(np.ones((2, 3), np.float32)), w)  # F order would be misread
    with pytest.raises(ValueError):
        plan.forward(np.ones((2, 3), np.float32), np.asfortranarray(w))
    assert plan.backward_weight(np.ones((2, 3), np.float32), np.ones((1, 4), np.float32)).shape == (2, 3, 4)
    assert plan.backward_features(np.ones((1, 4), np.float32), w).shape == (2, 3)


def test_nn_conv3d_uses_fused_path_and_matches_torch() -> None:
    pts = [np.random.default_rng(1).uniform(0, 6, (3000, 3)).astype(np.float32)]
    x = tenext.SparseTensor.from_points(pts, 0.2)
    layer = tenext.nn.Conv3d(1, 16, 3)
    set_conv_backend("fused")
    a = layer(x).feats
    set_conv_backend("torch")
    b = layer(x).feats
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_fused_ops_read_non_contiguous_tensors_as_their_values() -> None:
    """Expanded, transposed and sliced views reach the kernels as the values they show, not their storage."""
    name, m, n_in = MAPS[0]
    assert name == "subm3"  # 27 offsets, as many rows out as in
    plan = m.plan(n_in)
    torch.manual_seed(3)
    feats = torch.randn(2 * n_in, 8)[::2]  # every other row of a larger tensor
    weight = torch.randn(27, 8, 8).transpose(1, 2)
    grad = torch.ones(()).expand(n_in, 8)  # what y.sum().backward() hands the backward
    assert not (feats.is_contiguous() or weight.is_contiguous() or grad.is_contiguous())
    dense = (feats.contiguous(), weight.contiguous(), grad.contiguous())
    torch.testing.assert_close(sparse_ops.fused_conv_forward(plan, feats, weight),
                               sparse_ops.fused_conv_forward(plan, dense[0], dense[1]), rtol=0, atol=0)
    torch.testing.assert_close(sparse_ops.fused_conv_backward_features(plan, grad, weight),
                               sparse_ops.fused_conv_backward_features(plan, dense[2], dense[1]), rtol=0, atol=0)
    torch.testing.assert_close(sparse_ops.fused_conv_backward_weight(plan, feats, grad),
                               sparse_ops.fused_conv_backward_weight(plan, dense[0], dense[2]), rtol=0, atol=0)
