"""Residual blocks of the sparse U-Nets: TE-NeXt's ConvNeXt-style bottleneck and the MinkUNet ones."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

import tenext.nn as tn
from tenext.nn import _fused
from tenext.sparse.tensor import SparseTensor

__all__ = ["BasicBlock", "Bottleneck", "ConvNeXtBlock", "SEBasicBlock", "TeNextBlock", "get_act_layer", "get_norm_layer"]

NormFactory = Callable[[int], nn.Module]


def get_norm_layer(name: str) -> NormFactory:
    """``"ln"`` (per-voxel channel LayerNorm) or ``"bn"`` (BatchNorm over voxels)."""
    table: dict[str, NormFactory] = {"ln": tn.LayerNorm, "bn": tn.BatchNorm}
    try:
        return table[name]
    except KeyError:
        raise ValueError(f"unknown norm {name!r}; choose from {sorted(table)}") from None


def get_act_layer(name: str) -> Callable[[], nn.Module]:
    """``"relu"`` or ``"gelu"``."""
    table: dict[str, Callable[[], nn.Module]] = {"relu": tn.ReLU, "gelu": tn.GELU}
    try:
        return table[name]
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose from {sorted(table)}") from None


class TeNextBlock(nn.Module):
    """TE-NeXt's residual block, as released (DESIGN.md section 4).

    ``h = LN(Linear_{N->d}(x)); h = Conv_k(h); h = LN(Linear_{d->M}(h)); h = GELU(DropPath(h))``,
    ``out = h + (x if N == M else LN(Linear_{N->M}(x)))``. The shortcut is added last; the paper's
    text puts the add before LN / DropPath / GELU, but the released code (which we follow) does not.
    The k^3 conv is dense over channels (not depthwise), at the bottleneck width ``d = M / 4``.

    Args:
        in_channels: N.
        out_channels: M.
        kernel_size: the inner convolution's kernel (7 as released).
        drop_path: DropPath rate of this block.
        per_sample_drop: use per-scan stochastic depth instead of the released per-voxel mask.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 7, drop_path: float = 0.0,
                 per_sample_drop: bool = False) -> None:
        super().__init__()
        d = out_channels // 4
        self.reduce = tn.Linear(in_channels, d, bias=False)
        self.reduce_norm = tn.LayerNorm(d)
        self.conv = tn.Conv3d(d, d, kernel_size)
        self.expand = tn.Linear(d, out_channels, bias=False)
        self.expand_norm = tn.LayerNorm(out_channels)
        self.drop_path = tn.DropPath(drop_path, per_sample=per_sample_drop)
        self.act = tn.GELU()
        self.shortcut: nn.Module | None = None
        if in_channels != out_channels:
            self.shortcut = nn.Sequential(tn.Linear(in_channels, out_channels, bias=False), tn.LayerNorm(out_channels))

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Bottleneck branch, then the shortcut added last."""
        if self._fusable(x):
            return self._forward_fused(x)
        h = self.reduce_norm(self.reduce(x))
        h = self.conv(h)
        h = self.expand_norm(self.expand(h))
        h = self.act(self.drop_path(h))
        skip = x if self.shortcut is None else self.shortcut(x)
        return h.replace(h.feats + skip.feats)

    def _fusable(self, x: SparseTensor) -> bool:
        drop_active = self.training and self.drop_path.p > 0
        return not drop_active and _fused.use_fast_path(x.feats, self.reduce.weight)

    def _forward_fused(self, x: SparseTensor, head: tn.Linear | None = None, more: SparseTensor | None = None,
                       reduced: torch.Tensor | None = None) -> SparseTensor:
        """The same block under inference in four core calls: Linear+LN, conv, (Linear+LN), Linear+LN+GELU+add.

        With ``head`` (the network's next layer, a Linear), the last call also applies it and the
        head's output is returned instead of the block's. With ``more`` (a U-Net skip on the same
        sites), the block's input is ``cat(x, more)`` without building it: only the two Linears read
        the input, so this needs the projection shortcut. ``reduced`` is the first call's result
        when the previous layer already computed it in its own pass (`ConvNormAct.forward_then`).
        """
        f = x.feats
        extra = None if more is None else more.feats
        if extra is not None and self.shortcut is None:
            raise ValueError("a block without a projection shortcut adds its input itself: concatenate first")
        if reduced is not None and extra is not None:
            raise ValueError("a precomputed reduce output cannot take a skip input as well")
        r = reduced if reduced is not None else _fused.linear(f, self.reduce, self.reduce_norm, more=extra)
        h = self.conv(x.replace(r)).feats
        skip = f if self.shortcut is None else _fused.linear(f, self.shortcut[0], self.shortcut[1], more=extra)
        return x.replace(_fused.linear(h, self.expand, self.expand_norm, act="gelu", residual=skip, head=head))


class BasicBlock(nn.Module):
    """MinkowskiEngine's BasicBlock: two k^3 convs with norm, ReLU, projection shortcut, ReLU after the add."""

    expansion = 1

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, norm: str = "bn",
                 act: str = "relu") -> None:
        super().__init__()
        norm_layer, act_layer = get_norm_layer(norm), get_act_layer(act)
        self.conv1 = tn.Conv3d(in_channels, out_channels, kernel_size)
        self.norm1 = norm_layer(out_channels)
        self.conv2 = tn.Conv3d(out_channels, out_channels, kernel_size)
        self.norm2 = norm_layer(out_channels)
        self.act = act_layer()
        self.shortcut: nn.Module | None = None
        if in_channels != out_channels:
            self.shortcut = nn.Sequential(tn.Conv3d(in_channels, out_channels, 1), norm_layer(out_channels))

    def forward(self, x: SparseTensor) -> SparseTensor:
        """conv-norm-act-conv-norm, add the shortcut, act."""
        h = self.norm2(self.conv2(self.act(self.norm1(self.conv1(x)))))
        skip = x if self.shortcut is None else self.shortcut(x)
        return self.act(h.replace(h.feats + skip.feats))


class SEBasicBlock(BasicBlock):
    """BasicBlock with squeeze-and-excitation (reduction 16) on the residual, pooled per scan."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, norm: str = "bn",
                 act: str = "relu", reduction: int = 16) -> None:
        super().__init__(in_channels, out_channels, kernel_size, norm, act)
        hidden = max(1, out_channels // reduction)
        self.se = nn.Sequential(nn.Linear(out_channels, hidden), nn.ReLU(), nn.Linear(hidden, out_channels), nn.Sigmoid())

    def forward(self, x: SparseTensor) -> SparseTensor:
        """BasicBlock whose residual is rescaled per scan by the SE gate."""
        import torch

        h = self.norm2(self.conv2(self.act(self.norm1(self.conv1(x)))))
        batch = h.coords[:, 0].long()
        n = int(batch.max()) + 1 if batch.numel() else 0
        sums = h.feats.new_zeros((n, h.feats.shape[1])).index_add_(0, batch, h.feats)
        counts = torch.bincount(batch, minlength=n).clamp_min(1).to(h.feats.dtype)[:, None]
        gate = self.se(sums / counts)[batch]
        skip = x if self.shortcut is None else self.shortcut(x)
        return self.act(h.replace(h.feats * gate + skip.feats))


class Bottleneck(nn.Module):
    """MinkowskiEngine's Bottleneck: 1^3 reduce, k^3, 1^3 expand (x4), projection shortcut."""

    expansion = 4

    def __init__(self, in_channels: int, planes: int, kernel_size: int = 3, norm: str = "bn", act: str = "relu") -> None:
        super().__init__()
        norm_layer, act_layer = get_norm_layer(norm), get_act_layer(act)
        out_channels = planes * self.expansion
        self.conv1, self.norm1 = tn.Conv3d(in_channels, planes, 1), norm_layer(planes)
        self.conv2, self.norm2 = tn.Conv3d(planes, planes, kernel_size), norm_layer(planes)
        self.conv3, self.norm3 = tn.Conv3d(planes, out_channels, 1), norm_layer(out_channels)
        self.act = act_layer()
        self.shortcut: nn.Module | None = None
        if in_channels != out_channels:
            self.shortcut = nn.Sequential(tn.Conv3d(in_channels, out_channels, 1), norm_layer(out_channels))

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Reduce, convolve, expand, add the shortcut, act."""
        h = self.act(self.norm1(self.conv1(x)))
        h = self.act(self.norm2(self.conv2(h)))
        h = self.norm3(self.conv3(h))
        skip = x if self.shortcut is None else self.shortcut(x)
        return self.act(h.replace(h.feats + skip.feats))


class ConvNeXtBlock(nn.Module):
    """ConvNeXt-style block of the ablation: dense k^3 conv, LN, 4x MLP with GELU, projection shortcut."""

    expansion = 1

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 7, norm: str = "ln",
                 act: str = "gelu") -> None:
        super().__init__()
        norm_layer, act_layer = get_norm_layer(norm), get_act_layer(act)
        self.conv = tn.Conv3d(in_channels, out_channels, kernel_size)
        self.norm = norm_layer(out_channels)
        self.mlp_in = tn.Linear(out_channels, 4 * out_channels)
        self.act = act_layer()
        self.mlp_out = tn.Linear(4 * out_channels, out_channels)
        self.shortcut: nn.Module | None = None
        if in_channels != out_channels:
            self.shortcut = nn.Sequential(tn.Linear(in_channels, out_channels, bias=False), norm_layer(out_channels))

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Conv, norm, MLP, add the shortcut."""
        h = self.mlp_out(self.act(self.mlp_in(self.norm(self.conv(x)))))
        skip = x if self.shortcut is None else self.shortcut(x)
        return h.replace(h.feats + skip.feats)
