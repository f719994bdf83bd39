"""Model family: exact parameter counts, a whole-network dense reference, and a smoke test of every variant.

A parameter count cannot tell a misplaced LayerNorm or residual add from the right one, so the dense
reference below re-implements TE-NeXt (and MinkUNet14) in plain PyTorch on a dense 32^3 grid —
submanifold conv = dense conv3d masked to the active sites, strided conv = conv3d with stride 2,
transposed = conv_transpose3d, per-site LayerNorm / Linear — reading the sparse model's weights.
"""

from __future__ import annotations

import numpy as np
import pytest
import tenext
import torch
import torch.nn.functional as F
from tenext.models import create_model, list_models

EXPECTED_COUNTS = {
    "minkunet14": 11.57e6,
    "minkunet18": 21.69e6,
    "minkunet34c": 37.85e6,
    "minkunet14_3skip": 11.48e6,
    "minkunet14_2skip": 11.38e6,
    "minkunet14_2skip_bottleneck": 14.62e6,
    "minkunet14_2skip_se": 11.40e6,
    "minkunet14_2skip_convnext": 66.39e6,
}


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_tenext_parameter_count_is_exact() -> None:
    assert n_params(create_model("tenext")) == 5_425_105
    for k, expect in ((3, 1_724_113), (5, 2_871_889), (9, 9_945_937)):
        assert n_params(create_model("tenext", block_kernel=k)) == expect


@pytest.mark.parametrize("name", sorted(EXPECTED_COUNTS))
def test_baseline_parameter_counts_within_half_a_percent(name: str) -> None:
    got = n_params(create_model(name))
    assert abs(got / EXPECTED_COUNTS[name] - 1) < 0.005, (name, got)


def test_registry_lists_every_variant_and_rejects_unknown_names() -> None:
    names = list_models()
    assert "tenext" in names and set(EXPECTED_COUNTS) <= set(names)
    with pytest.raises(ValueError, match="unknown model"):
        create_model("no-such-model")


def test_drop_path_rates_rise_linearly_to_0_3() -> None:
    m = create_model("tenext")
    rates = [b.drop_path.p for stage in [*m.encoder, *m.decoder] for b in stage]
    assert rates == pytest.approx([0.0, 0.0429, 0.0857, 0.1286, 0.1714, 0.2143, 0.2571, 0.3], abs=1e-4)


# ----------------------------------------------------------------------------- dense reference
GRID = 32


def random_sites(n: int, seed: int) -> np.ndarray:
    """``n`` unique sites of a LiDAR-like surface inside a 32^3 grid (batch 0)."""
    rng = np.random.default_rng(seed)
    xy = rng.integers(0, GRID, size=(4 * n, 2))
    z = (8 + 4 * np.sin(xy[:, 0] / 5.0) + rng.integers(0, 3, size=xy.shape[0])).astype(np.int64)
    c = np.unique(np.column_stack([np.zeros(len(xy), np.int64), xy, np.clip(z, 0, GRID - 1)]), axis=0)
    c = c[rng.permutation(len(c))[:n]]
    return c.astype(np.int32)


class Dense:
    """Dense features (1, C, D, D, D) with the active mask of their stride."""

    def __init__(self, x: torch.Tensor, mask: torch.Tensor) -> None:
        self.x, self.mask = x * mask, mask


def dense_weight(conv: tenext.nn.Conv3d | tenext.nn.ConvTranspose3d, transposed: bool) -> torch.Tensor:
    k = conv.kernel_size
    w = conv.weight.detach().reshape(k, k, k, conv.in_channels, conv.out_channels)  # row (ix*K + iy)*K + iz
    return w.permute(3, 4, 0, 1, 2) if transposed else w.permute(4, 3, 0, 1, 2)


def d_conv(h: Dense, conv: tenext.nn.Conv3d, mask_out: torch.Tensor) -> Dense:
    k = conv.kernel_size
    pad = (k - 1) // 2 if k % 2 else 0
    return Dense(F.conv3d(h.x, dense_weight(conv, False), stride=conv.stride, padding=pad), mask_out)


def d_convtr(h: Dense, conv: tenext.nn.ConvTranspose3d, mask_out: torch.Tensor) -> Dense:
    k = conv.kernel_size
    pad = (k - 1) // 2 if k % 2 else 0
    return Dense(F.conv_transpose3d(h.x, dense_weight(conv, True), stride=conv.stride, padding=pad), mask_out)


def per_site(h: Dense, fn) -> Dense:
    """Apply a per-site map over channels (LayerNorm, Linear, activations) and re-mask."""
    y = fn(h.x.permute(0, 2, 3, 4, 1)).permute(0, 4, 1, 2, 3)
    return Dense(y, h.mask)


def d_norm(h: Dense, norm: torch.nn.Module) -> Dense:
    if isinstance(norm, torch.nn.LayerNorm):
        return per_site(h, lambda t: F.layer_norm(t, norm.normalized_shape, norm.weight, norm.bias, norm.eps))
    assert isinstance(norm, torch.nn.BatchNorm1d) and not norm.training
    return per_site(h, lambda t: (t - norm.running_mean) / torch.sqrt(norm.running_var + norm.eps) * norm.weight + norm.bias)


def d_linear(h: Dense, lin: torch.nn.Linear) -> Dense:
    return per_site(h, lambda t: F.linear(t, lin.weight, lin.bias))


def d_act(h: Dense, act: torch.nn.Module) -> Dense:
    fn = F.gelu if isinstance(act, torch.nn.GELU) else F.relu
    return per_site(h, fn)


def d_add(a: Dense, b: Dense) -> Dense:
    return Dense(a.x + b.x, a.mask)


def d_tenext_block(h: Dense, blk) -> Dense:
    y = d_norm(d_linear(h, blk.reduce), blk.reduce_norm)
    y = d_conv(y, blk.conv, h.mask)
    y = d_norm(d_linear(y, blk.expand), blk.expand_norm)
    y = d_act(y, blk.act)  # DropPath is the identity in eval mode
    skip = h if blk.shortcut is None else d_norm(d_linear(h, blk.shortcut[0]), blk.shortcut[1])
    return d_add(y, skip)


def d_basic_block(h: Dense, blk) -> Dense:
    y = d_act(d_norm(d_conv(h, blk.conv1, h.mask), blk.norm1), blk.act)
    y = d_norm(d_conv(y, blk.conv2, h.mask), blk.norm2)
    skip = h if blk.shortcut is None else d_norm(d_conv(h, blk.shortcut[0], h.mask), blk.shortcut[1])
    return d_act(d_add(y, skip), blk.act)


def dense_unet(model, coords: np.ndarray) -> torch.Tensor:
    """The whole U-Net on a dense grid; returns logits at ``coords`` (stride-1 sites, in order)."""
    block_fn = d_tenext_block if model.cfg.block == "tenext" else d_basic_block
    mask = torch.zeros(1, 1, GRID, GRID, GRID, dtype=torch.float64)
    mask[0, 0, coords[:, 1], coords[:, 2], coords[:, 3]] = 1.0
    masks = {1: mask}
    for s in (2, 4, 8, 16):  # a coarse site is active iff any fine site in its 2^3 block is
        masks[s] = F.max_pool3d(masks[s // 2], 2)
    h = Dense(mask.clone(), mask)  # input feature 1.0 per voxel
    conv, norm, act = model.stem
    h = d_act(d_norm(d_conv(h, conv, masks[1]), norm), act)
    skips = {1: h}
    for i, (down, stage) in enumerate(zip(model.down, model.encoder, strict=True)):
        s = 2 ** (i + 1)
        conv, norm, act = down
        h = d_act(d_norm(d_conv(h, conv, masks[s]), norm), act)
        for blk in stage:
            h = block_fn(h, blk)
        skips[s] = h
    for i, (up, stage) in enumerate(zip(model.up, model.decoder, strict=True)):
        s = 2 ** (3 - i)
        conv, norm, act = up
        h = d_act(d_norm(d_convtr(h, conv, masks[s]), norm), act)
        if s in model.cfg.skip_strides:
            h = Dense(torch.cat([h.x, skips[s].x], dim=1), h.mask)
        for blk in stage:
            h = block_fn(h, blk)
    h = d_linear(h, model.head)
    return h.x[0, :, coords[:, 1], coords[:, 2], coords[:, 3]].T


@pytest.mark.parametrize("name", ["tenext", "minkunet14"])
def test_whole_network_matches_dense_reference_in_float64(name: str) -> None:
    torch.manual_seed(0)
    model = create_model(name).double().eval()
    if name != "tenext":  # give BatchNorm non-trivial running statistics
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    for p in model.parameters():  # LN / BN affine params away from (1, 0) so misplacements show
        if p.dim() == 1:
            p.data.uniform_(0.5, 1.5) if p.shape[0] > 1 else None
    coords = random_sites(1500, seed=1)
    x = tenext.SparseTensor(torch.ones(len(coords), 1, dtype=torch.float64), coords)
    with torch.no_grad():
        sparse = model(x).feats
        dense = dense_unet(model, coords)
    assert sparse.shape == (len(coords), 1)
    scale = float(dense.abs().max())
    assert scale > 1e-3
    torch.testing.assert_close(sparse, dense, rtol=0, atol=1e-9 * max(1.0, scale))


def test_dense_reference_detects_a_misplaced_residual_add() -> None:
    """The reference must be able to fail: adding the shortcut before GELU changes the logits."""
    torch.manual_seed(0)
    model = create_model("tenext").double().eval()
    coords = random_sites(600, seed=2)
    x = tenext.SparseTensor(torch.ones(len(coords), 1, dtype=torch.float64), coords)
    blk = model.decoder[3][0]
    original = type(blk).forward

    def add_before_gelu(self, inp):
        h = self.reduce_norm(self.reduce(inp))
        h = self.expand_norm(self.expand(self.conv(h)))
        skip = inp if self.shortcut is None else self.shortcut(inp)
        return self.act(h.replace(h.feats + skip.feats))

    with torch.no_grad():
        dense = dense_unet(model, coords)
        type(blk).forward = add_before_gelu
        try:
            wrong = model(x).feats
        finally:
            type(blk).forward = original
    assert float((wrong - dense).abs().max()) > 1e-6


# ----------------------------------------------------------------------------- smoke test
@pytest.fixture(scope="module")
def small_scans() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    scans = []
    for _ in range(2):
        xy = rng.uniform(-5, 5, size=(500, 2))
        z = 0.3 * np.sin(xy[:, :1]) + rng.normal(0, 0.05, (500, 1))
        scans.append(np.hstack([xy, z]).astype(np.float32))
    return scans


@pytest.mark.parametrize("name", list_models())
def test_every_model_runs_forward_and_backward(name: str, small_scans: list[np.ndarray]) -> None:
    torch.manual_seed(0)
    model = create_model(name).train()
    x = tenext.SparseTensor.from_points(small_scans, voxel_size=0.2)
    y = model(x)
    assert y.feats.shape == (len(x), 1)
    assert torch.isfinite(y.feats).all()
    y.feats.square().mean().backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(float(g.abs().sum()) > 0 for g in grads)
    assert y.to_points().shape == (sum(len(s) for s in small_scans), 1)


# ----------------------------------------------------------------------------- MinkowskiEngine weights
@pytest.mark.parametrize("k", [2, 3])
def test_from_minkowski_permutes_kernel_rows_to_match_the_dense_reference(k: int) -> None:
    """An ME kernel (x-fastest rows) with a distinct value per offset, loaded and checked densely."""
    c_in, c_out = 2, 3
    torch.manual_seed(0)
    dense_w = torch.randn(c_out, c_in, k, k, k, dtype=torch.float64)  # Wd[:, :, ix, iy, iz]
    me_kernel = torch.empty(k**3, c_in, c_out, dtype=torch.float64)
    for ix in range(k):
        for iy in range(k):
            for iz in range(k):
                me_kernel[ix + k * iy + k * k * iz] = dense_w[:, :, ix, iy, iz].T
    conv = tenext.nn.Conv3d(c_in, c_out, k).double()
    missing = conv.load_state_dict(tenext.models.from_minkowski({"kernel": me_kernel}), strict=False)
    assert not missing.unexpected_keys
    coords = random_sites(300, seed=3)
    feats = torch.randn(len(coords), c_in, dtype=torch.float64)
    y = conv(tenext.SparseTensor(feats, coords)).feats
    grid = torch.zeros(1, c_in, GRID, GRID, GRID, dtype=torch.float64)
    grid[0, :, coords[:, 1], coords[:, 2], coords[:, 3]] = feats.T
    if k % 2:
        ref = F.conv3d(grid, dense_w, padding=(k - 1) // 2)
    else:  # even kernels span offsets 0..k-1: output o reads o + d, so pad the input on the high side only
        ref = F.conv3d(F.pad(grid, (0, k - 1) * 3), dense_w)
    expect = ref[0, :, coords[:, 1], coords[:, 2], coords[:, 3]].T
    torch.testing.assert_close(y, expect, rtol=0, atol=1e-12)
    # without the permutation the result differs (the test can fail)
    conv.weight.data.copy_(me_kernel)
    with torch.no_grad():
        assert float((conv(tenext.SparseTensor(feats, coords)).feats - expect).abs().max()) > 1e-6
