"""The inference fast path of the per-voxel layers (`tenext.nn._fused`) against the torch modules."""

from __future__ import annotations

import numpy as np
import pytest
import tenext
import torch
from tenext import _core
from tenext import nn as tn
from tenext.models.blocks import TeNextBlock
from tenext.models.unet import ConvNormAct
from tenext.nn import _fused
from tenext.sparse import SparseTensor


def _cloud(seed: int, channels: int, n: int = 3000) -> SparseTensor:
    rng = np.random.default_rng(seed)
    x = SparseTensor.from_points([rng.uniform(-3, 3, (n, 3)).astype(np.float32)], 0.2)
    return x.replace(torch.from_numpy(rng.normal(0, 2, (len(x), channels)).astype(np.float32)))


def _randomise(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5 + (1.0 if p.dim() == 1 else 0.0))
    return module.eval()


def _both_paths(fn, x):  # noqa: ANN001, ANN202
    """``fn(x)`` on the fast path (no grad) and on the torch path (grad on, same weights)."""
    with torch.no_grad():
        assert _fused.use_fast_path(x.feats, x.feats)
        fast = fn(x).feats
    with torch.enable_grad():
        ref = fn(x).feats.detach()
    return fast, ref


def _close(a: torch.Tensor, b: torch.Tensor) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype == torch.float32
    torch.testing.assert_close(a, b, rtol=1e-5, atol=2e-5 * float(b.abs().max()))


@pytest.mark.parametrize(("c_in", "c_out", "bias"), [(24, 96, False), (96, 24, True), (7, 1, True), (256, 256, False)])
def test_linear_fast_path_matches_torch(c_in: int, c_out: int, bias: bool) -> None:
    lin = _randomise(tn.Linear(c_in, c_out, bias=bias), c_in)
    fast, ref = _both_paths(lin, _cloud(1, c_in))
    _close(fast, ref)


@pytest.mark.parametrize("act", [None, tn.GELU(), tn.ReLU()])
@pytest.mark.parametrize("channels", [1, 24, 96, 131])
def test_layer_norm_with_activation_matches_torch(act, channels: int) -> None:  # noqa: ANN001
    norm = _randomise(tn.LayerNorm(channels), channels)
    fast, ref = _both_paths(lambda x: norm.forward_act(x, act), _cloud(2, channels))
    _close(fast, ref)


def test_tanh_gelu_takes_the_torch_path() -> None:
    norm = _randomise(tn.LayerNorm(16), 0)
    x = _cloud(3, 16)
    act = tn.GELU(approximate="tanh")
    assert _fused.activation_name(act) is None
    with torch.no_grad():
        got = norm.forward_act(x, act).feats
        expect = torch.nn.functional.gelu(torch.nn.functional.layer_norm(x.feats, (16,), norm.weight, norm.bias, norm.eps),
                                          approximate="tanh")
    assert torch.equal(got, expect)  # the torch computation itself


@pytest.mark.parametrize(("c_in", "c_out"), [(32, 32), (64, 128), (256, 96)])
def test_tenext_block_fused_equals_the_module_path(c_in: int, c_out: int) -> None:
    block = _randomise(TeNextBlock(c_in, c_out, kernel_size=3, drop_path=0.2), c_in + c_out)
    fast, ref = _both_paths(block, _cloud(4, c_in))
    _close(fast, ref)


@pytest.mark.parametrize("head_channels", [1, 3])
def test_tenext_block_with_the_head_in_its_pass_equals_block_then_head(head_channels: int) -> None:
    block = _randomise(TeNextBlock(64, 96, kernel_size=3), 5)
    head = _randomise(tn.Linear(96, head_channels, bias=True), 6)
    x = _cloud(5, 64)
    with torch.no_grad():
        assert block._fusable(x)
        fused = block._forward_fused(x, head=head).feats
        separate = head(block(x)).feats
    with torch.enable_grad():
        ref = head(block(x)).feats.detach()
    assert fused.shape == (len(x), head_channels)
    assert torch.equal(fused, separate)  # the same kernels, only the intermediate is not stored
    _close(fused, ref)


def test_tenext_block_reads_a_skip_as_a_second_input_without_concatenating() -> None:
    from tenext.sparse import cat

    block = _randomise(TeNextBlock(96 + 64, 128, kernel_size=3), 7)
    x = _cloud(6, 96)
    skip = x.replace(torch.from_numpy(np.random.default_rng(7).normal(0, 2, (len(x), 64)).astype(np.float32)))
    with torch.no_grad():
        parts = block._forward_fused(x, more=skip).feats
        joined = block._forward_fused(cat(x, skip)).feats
    with torch.enable_grad():
        ref = block(cat(x, skip)).feats.detach()
    assert torch.equal(parts, joined)  # the same products in the same order
    _close(parts, ref)
    square = _randomise(TeNextBlock(64, 64, kernel_size=3), 8)
    with torch.no_grad(), pytest.raises(ValueError, match="concatenate first"):
        square._forward_fused(_cloud(6, 32), more=x.replace(torch.randn(len(x), 32)))


def test_core_linear_second_input_equals_the_concatenated_input() -> None:
    rng = np.random.default_rng(13)
    a, b = rng.normal(size=(500, 256)).astype(np.float32), rng.normal(size=(500, 128)).astype(np.float32)
    w = rng.normal(size=(384, 64)).astype(np.float32)
    g, beta = rng.normal(size=64).astype(np.float32), rng.normal(size=64).astype(np.float32)
    joined = _core.linear(np.concatenate([a, b], axis=1), w, gamma=g, beta=beta)
    w_a, w_b = np.ascontiguousarray(w[:256]), np.ascontiguousarray(w[256:])
    assert np.array_equal(_core.linear(a, w_a, gamma=g, beta=beta, x2=b, weight2=w_b), joined)
    with pytest.raises(ValueError, match="both x2 and weight2"):
        _core.linear(a, w[:256].copy(), x2=b)
    with pytest.raises(ValueError, match="must be"):
        _core.linear(a, w[:256].copy(), x2=b[:10], weight2=w[256:].copy())


def _expand_step_inputs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """x (n, 24), weight (24, 96), LayerNorm gamma and beta, residual (n, 96): a TE-NeXt block's expand step."""
    x = rng.normal(size=(n, 24)).astype(np.float32)
    w = rng.normal(size=(24, 96)).astype(np.float32)
    g, b = rng.normal(size=96).astype(np.float32), rng.normal(size=96).astype(np.float32)
    return x, w, g, b, rng.normal(size=(n, 96)).astype(np.float32)


def test_core_linear_head_is_a_second_linear_in_the_same_pass() -> None:
    rng = np.random.default_rng(12)
    x, w, g, b, res = _expand_step_inputs(rng, 1000)
    hw, hb = rng.normal(size=(96, 1)).astype(np.float32), rng.normal(size=1).astype(np.float32)
    mid = _core.linear(x, w, gamma=g, beta=b, act="gelu", residual=res)
    got = _core.linear(x, w, gamma=g, beta=b, act="gelu", residual=res, head_weight=hw, head_bias=hb)
    assert got.shape == (1000, 1)
    assert np.array_equal(got, _core.linear(mid, hw, bias=hb))
    np.testing.assert_allclose(got, mid.astype(np.float64) @ hw + hb, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="head_weight has shape"):
        _core.linear(x, w, head_weight=np.ones((24, 1), np.float32))
    with pytest.raises(ValueError, match="head_bias needs head_weight"):
        _core.linear(x, w, head_bias=hb)
    with pytest.raises(ValueError, match="head bias has 2 values"):
        _core.linear(x, w, head_weight=hw, head_bias=np.ones(2, np.float32))


def test_tenext_block_in_training_mode_keeps_drop_path() -> None:
    block = _randomise(TeNextBlock(16, 16, kernel_size=3, drop_path=0.5), 1).train()
    x = _cloud(5, 16)
    with torch.no_grad():
        assert not block._fusable(x) and block.eval()._fusable(x)
        torch.manual_seed(0)
        a = block.train()(x).feats
        torch.manual_seed(0)
        b = block(x).feats
        assert torch.equal(a, b)
        block.eval()
        c = block(x).feats
    assert not torch.equal(a, c), "DropPath must still drop rows in training mode under no_grad"


@pytest.mark.parametrize("act", [tn.ReLU, tn.GELU])
def test_conv_norm_act_fused_equals_the_module_path(act) -> None:  # noqa: ANN001
    cna = _randomise(ConvNormAct(tn.Conv3d(8, 24, 3), tn.LayerNorm(24), act()), 9)
    fast, ref = _both_paths(cna, _cloud(6, 8))
    _close(fast, ref)
    bn = ConvNormAct(tn.Conv3d(8, 24, 3), tn.BatchNorm(24), act()).eval()
    fast, ref = _both_paths(bn, _cloud(6, 8))
    _close(fast, ref)
    with_bias = _randomise(ConvNormAct(tn.Conv3d(8, 24, 3, bias=True), tn.LayerNorm(24), act()), 10)
    fast, ref = _both_paths(with_bias, _cloud(6, 8))  # a bias takes the separate norm pass
    _close(fast, ref)


def test_strided_and_transposed_conv_norm_act_fused_equal_the_module_path() -> None:
    x = _cloud(11, 16, n=6000)
    down = _randomise(ConvNormAct(tn.Conv3d(16, 32, 2, stride=2), tn.LayerNorm(32), tn.ReLU()), 12)
    up = _randomise(ConvNormAct(tn.ConvTranspose3d(32, 16, 2, stride=2), tn.LayerNorm(16), tn.ReLU()), 13)
    fast, ref = _both_paths(lambda t: up(down(t)), x)
    _close(fast, ref)


def test_up_step_with_the_next_reduce_in_its_pass_equals_up_step_then_reduce() -> None:
    """`ConvNormAct.forward_then`: the next block's reduce Linear + LayerNorm in the up-step's own pass, bitwise."""
    coarse = _cloud(15, 32, n=6000)
    down = ConvNormAct(tn.Conv3d(32, 32, 2, stride=2), tn.LayerNorm(32), tn.ReLU())
    up = _randomise(ConvNormAct(tn.ConvTranspose3d(32, 24, 2, stride=2), tn.LayerNorm(24), tn.ReLU()), 16)
    block = _randomise(TeNextBlock(24, 24, kernel_size=3), 17)
    with torch.no_grad():
        low = down(coarse)
        pair = up.forward_then(low, block.reduce, block.reduce_norm)
        assert pair is not None
        h, reduced = pair
        h_alone = up(low)
        assert torch.equal(h.feats, h_alone.feats)
        assert torch.equal(reduced, _fused.linear(h_alone.feats, block.reduce, block.reduce_norm))
        assert torch.equal(block._forward_fused(h, reduced=reduced).feats, block._forward_fused(h_alone).feats)
    with torch.enable_grad():
        assert up.forward_then(low, block.reduce, block.reduce_norm) is None  # autograd: the module path


def test_the_network_with_its_up_steps_fused_equals_it_without(monkeypatch) -> None:  # noqa: ANN001
    from tenext.models import load_default

    model = load_default().eval()
    rng = np.random.default_rng(9)
    x = SparseTensor.from_points([rng.uniform(-8, 8, (8000, 3)).astype(np.float32)], 0.2)
    calls = []
    real = ConvNormAct.forward_then

    def counted(self, *a):  # noqa: ANN001, ANN202
        calls.append(1)
        return real(self, *a)

    monkeypatch.setattr(ConvNormAct, "forward_then", counted)
    with torch.no_grad():
        fused = model(x).feats
    assert len(calls) == 2  # the two decoder stages without a skip
    monkeypatch.setattr(ConvNormAct, "forward_then", lambda self, *a: None)
    with torch.no_grad():
        plain = model(x).feats
    assert torch.equal(fused, plain)


def test_conv_plan_then_rejects_bad_arguments() -> None:
    x = _cloud(18, 4)
    plan = x.manager.kernel_map(1, 1, 3, 1, False).plan(len(x))
    f, w = x.feats.numpy(), np.ones((27, 4, 8), np.float32)
    g, b = np.ones(8, np.float32), np.zeros(8, np.float32)
    with pytest.raises(ValueError, match="need then_weight"):
        plan.forward(f, w, gamma=g, beta=b, then_bias=np.ones(3, np.float32))
    with pytest.raises(ValueError, match="the convolution's own norm"):
        plan.forward(f, w, then_weight=np.ones((8, 3), np.float32))
    with pytest.raises(ValueError, match="then_weight has shape"):
        plan.forward(f, w, gamma=g, beta=b, then_weight=np.ones((7, 3), np.float32))
    with pytest.raises(ValueError):
        plan.forward(f, w, gamma=g, beta=b, then_weight=np.ones((8, 3), np.float32), then_bias=np.ones(2, np.float32))
    h, y = plan.forward(f, w, gamma=g, beta=b, then_weight=np.ones((8, 3), np.float32))
    assert h.shape == (len(x), 8) and y.shape == (len(x), 3)


def test_fused_conv_norm_rejects_half_a_norm() -> None:
    x = _cloud(14, 4)
    conv = tn.Conv3d(4, 8, 3)
    m = x.manager.kernel_map(1, 1, 3, 1, False)
    plan = m.plan(len(x))
    f, w = x.feats.numpy(), conv.weight.detach().numpy()
    with pytest.raises(ValueError, match="both gamma and beta"):
        plan.forward(f, w, gamma=np.ones(8, np.float32))
    with pytest.raises(ValueError, match="both gamma and beta"):
        plan.forward(f, w, act="relu")
    with pytest.raises(ValueError, match="gamma has 7 values"):
        plan.forward(f, w, gamma=np.ones(7, np.float32), beta=np.zeros(8, np.float32))


def test_fast_path_only_without_grad_in_float32_on_the_fused_backend(monkeypatch) -> None:  # noqa: ANN001
    x = _cloud(7, 8)
    with torch.no_grad():
        assert _fused.use_fast_path(x.feats, x.feats)
        assert not _fused.use_fast_path(x.feats.double(), x.feats.double())
        tenext.sparse.conv.set_conv_backend("torch")
        try:
            assert not _fused.use_fast_path(x.feats, x.feats)
        finally:
            tenext.sparse.conv.set_conv_backend(None)
    assert not _fused.use_fast_path(x.feats, x.feats)  # grad enabled
    lin = tn.Linear(8, 4)
    y = lin(x.replace(x.feats.requires_grad_()))
    y.feats.sum().backward()
    assert x.feats.grad is not None and lin.weight.grad is not None


def test_the_shipped_model_gives_the_same_probabilities_on_both_paths() -> None:
    from tenext.models import load_default

    model = load_default().eval()
    rng = np.random.default_rng(8)
    pts = np.concatenate([rng.uniform(-10, 10, (6000, 3)), rng.uniform(-10, 10, (6000, 3)) * [1, 1, 0.05]]).astype(np.float32)
    x = SparseTensor.from_points([pts], 0.2)
    fast, ref = _both_paths(model, x)
    torch.testing.assert_close(torch.sigmoid(fast), torch.sigmoid(ref), rtol=0, atol=1e-5)


def test_core_dense_calls_reject_bad_arguments() -> None:
    x = np.ones((4, 3), np.float32)
    w = np.ones((3, 2), np.float32)
    g = np.ones(2, np.float32)
    with pytest.raises(ValueError, match="weight has shape"):
        _core.linear(x, np.ones((2, 2), np.float32))
    with pytest.raises(ValueError, match="both gamma and beta"):
        _core.linear(x, w, gamma=g)
    with pytest.raises(ValueError, match="activation needs"):
        _core.linear(x, w, act="relu")
    with pytest.raises(ValueError, match="act must be"):
        _core.layer_norm(x, np.ones(3, np.float32), np.ones(3, np.float32), act="swish")
    with pytest.raises(ValueError, match="residual has shape"):
        _core.linear(x, w, residual=np.ones((2, 4), np.float32))
    with pytest.raises(ValueError, match="gamma has 2 values"):
        _core.layer_norm(x, g, g)
    with pytest.raises(ValueError, match="eps"):
        _core.layer_norm(x, np.ones(3, np.float32), np.ones(3, np.float32), eps=0.0)
    with pytest.raises(ValueError, match="float32"):
        _core.linear(x.astype(np.float64), w)
    with pytest.raises(ValueError, match="C-contiguous"):
        _core.linear(np.asfortranarray(np.ones((4, 3), np.float32)), w)
    assert _core.linear(np.ones((0, 3), np.float32), w).shape == (0, 2)


def test_dense_kernels_are_identical_at_one_and_two_threads() -> None:
    x, w, g, b, res = _expand_step_inputs(np.random.default_rng(9), 100_000)
    out = {}
    for t in (1, 2):
        tenext.set_num_threads(t)
        out[t] = (_core.linear(x, w, gamma=g, beta=b, act="gelu", residual=res), _core.layer_norm(res, g, b, act="relu"))
    tenext.set_num_threads(2)
    assert all(np.array_equal(a, c) for a, c in zip(out[1], out[2], strict=True))
