"""One sparse U-Net skeleton for TE-NeXt and the MinkUNet ablation baselines.

Stem, four encoder stages (a k=2 stride-2 conv, then blocks), four decoder stages (a k=2 stride-2
transposed conv, a concatenated skip where configured, then blocks) and a per-voxel linear head.
The skips are built in one place (`SparseUNet.forward`); variants differ only in depths, widths,
block type, norm, activation, block kernel and which strides keep a skip.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import nn

import tenext.nn as tn
from tenext.models.blocks import BasicBlock, Bottleneck, ConvNeXtBlock, SEBasicBlock, TeNextBlock, get_act_layer, get_norm_layer
from tenext.nn import _fused
from tenext.sparse.tensor import SparseTensor, cat

__all__ = ["ConvNormAct", "SparseUNet", "UNetConfig", "drop_path_rates"]

BLOCKS: dict[str, type[nn.Module]] = {
    "tenext": TeNextBlock,
    "basic": BasicBlock,
    "bottleneck": Bottleneck,
    "se": SEBasicBlock,
    "convnext": ConvNeXtBlock,
}


@dataclass(frozen=True)
class UNetConfig:
    """Everything that distinguishes one U-Net variant from another."""

    block: str = "tenext"
    depths: tuple[int, ...] = (1,) * 8
    planes: tuple[int, ...] = (32, 64, 128, 256, 256, 128, 96, 96)
    stem_channels: int = 32
    stem_kernel: int = 5
    block_kernel: int = 7
    skip_strides: tuple[int, ...] = (8, 4)
    norm: str = "ln"
    act: str = "relu"
    in_channels: int = 1
    out_channels: int = 1
    drop_path_rate: float = 0.3
    per_sample_drop: bool = False


def drop_path_rates(rate: float, depths: Sequence[int]) -> list[list[float]]:
    """Per-block DropPath rates rising linearly from 0 to ``rate`` over all blocks, grouped by stage."""
    total = sum(depths)
    flat = torch.linspace(0.0, rate, total).tolist() if total > 1 else [0.0] * total
    out, i = [], 0
    for d in depths:
        out.append(flat[i:i + d])
        i += d
    return out


class ConvNormAct(nn.Sequential):
    """``conv -> norm -> act`` (an ``nn.Sequential``, so checkpoints keep their keys).

    A LayerNorm followed by ReLU / GELU runs as one fused pass under inference (`tn.LayerNorm.forward_act`).
    """

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        """Convolve, then normalise and activate."""
        conv, norm, act = self
        fused = self._fused_params(x)
        if fused is not None:
            return conv.forward_norm_act(x, *fused)  # the norm in the conv's own pass
        h = conv(x)
        if isinstance(norm, tn.LayerNorm):
            return norm.forward_act(h, act)
        return act(norm(h))

    def forward_then(self, x: SparseTensor, lin: nn.Module, lin_norm: nn.Module) -> tuple[SparseTensor, torch.Tensor] | None:
        """``(self(x), lin_norm(lin(self(x))).feats)`` in one core pass, or ``None`` where the fused kernels do not apply.

        The next layer's first step (a TE-NeXt block's reduce Linear + LayerNorm) then reads the
        conv's output while it is in cache instead of from memory.
        """
        fused = self._fused_params(x)
        if fused is None or not isinstance(lin, tn.Linear) or not isinstance(lin_norm, tn.LayerNorm):
            return None
        then_norm = _fused.norm_params(lin_norm)
        if then_norm is None:
            return None
        return self[0].forward_norm_act_then(x, *fused, _fused.transposed_weight(lin), lin.bias, then_norm)

    def _fused_params(self, x: SparseTensor) -> tuple[tuple[torch.Tensor, torch.Tensor, float], str] | None:
        conv, norm, act = self
        if isinstance(norm, tn.LayerNorm) and conv.bias is None and _fused.use_fast_path(x.feats, conv.weight):
            params, name = _fused.norm_params(norm), _fused.activation_name(act)
            if params is not None and name is not None:
                return params, name
        return None


class SparseUNet(nn.Module):
    """A sparse U-Net over 4 strided levels; one logit per voxel.

    Args:
        cfg: the variant's `UNetConfig`.
    """

    def __init__(self, cfg: UNetConfig) -> None:
        super().__init__()
        if len(cfg.depths) != 8 or len(cfg.planes) != 8:
            raise ValueError("depths and planes need 8 entries (4 encoder + 4 decoder stages)")
        self.cfg = cfg
        norm, act = get_norm_layer(cfg.norm), get_act_layer(cfg.act)
        block_cls = BLOCKS[cfg.block]
        expansion = getattr(block_cls, "expansion", 1)
        rates = drop_path_rates(cfg.drop_path_rate, cfg.depths) if cfg.block == "tenext" else [[0.0] * d for d in cfg.depths]

        def make_block(c_in: int, planes: int, rate: float) -> nn.Module:
            if cfg.block == "tenext":
                return TeNextBlock(c_in, planes, cfg.block_kernel, rate, cfg.per_sample_drop)
            return block_cls(c_in, planes, cfg.block_kernel, norm=cfg.norm, act=cfg.act)

        def make_stage(c_in: int, planes: int, depth: int, stage_rates: list[float]) -> tuple[nn.Sequential, int]:
            blocks = []
            for j in range(depth):
                blocks.append(make_block(c_in, planes, stage_rates[j]))
                c_in = planes * expansion
            return nn.Sequential(*blocks), c_in

        def conv_norm_act(conv: Callable[[], nn.Module], c_out: int) -> nn.Sequential:
            return ConvNormAct(conv(), norm(c_out), act())

        self.stem = conv_norm_act(lambda: tn.Conv3d(cfg.in_channels, cfg.stem_channels, cfg.stem_kernel), cfg.stem_channels)
        c = cfg.stem_channels
        skip_channels = {1: c}
        self.down = nn.ModuleList()
        self.encoder = nn.ModuleList()
        for i in range(4):
            self.down.append(conv_norm_act(lambda c=c: tn.Conv3d(c, c, 2, stride=2), c))
            stage, c = make_stage(c, cfg.planes[i], cfg.depths[i], rates[i])
            self.encoder.append(stage)
            skip_channels[2 ** (i + 1)] = c
        self.up = nn.ModuleList()
        self.decoder = nn.ModuleList()
        for i in range(4):
            target_stride = 2 ** (3 - i)
            c_up = cfg.planes[4 + i]
            self.up.append(conv_norm_act(lambda c=c, c_up=c_up: tn.ConvTranspose3d(c, c_up, 2, stride=2), c_up))
            c_in = c_up + (skip_channels[target_stride] if target_stride in cfg.skip_strides else 0)
            stage, c = make_stage(c_in, cfg.planes[4 + i], cfg.depths[4 + i], rates[4 + i])
            self.decoder.append(stage)
        self.head = tn.Linear(c, cfg.out_channels, bias=True)
        self.threshold = 0.5
        """Decision threshold on the sigmoid probability (set from validation when trained)."""

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Per-voxel logits on the input's stride-1 coordinates."""
        if self.cfg.depths[-1] > 0:
            # the stem's and the last decoder stage's kernels both run on the input's sites
            x.manager.expect_kernels(x.stride, (self.cfg.stem_kernel, self.cfg.block_kernel))
        h = self.stem(x)
        skips = {1: h}
        for down, stage in zip(self.down, self.encoder, strict=True):
            h = stage(down(h))
            skips[h.stride] = h
        for i, (up, stage) in enumerate(zip(self.up, self.decoder, strict=True)):
            target = h.stride // up[0].stride  # the up-step's output stride
            skip = skips[target] if target in self.cfg.skip_strides else None
            first = stage[0] if len(stage) else None
            pair = None
            if skip is None and isinstance(first, TeNextBlock) and first.shortcut is None and first._fusable(h):
                # the block reads only the up-step's output: its reduce runs in the up-step's pass
                pair = up.forward_then(h, first.reduce, first.reduce_norm)
            h, reduced = pair if pair is not None else (up(h), None)
            h = self._decoder_stage(stage, h, skip, self.head if i == len(self.decoder) - 1 else None, reduced)
        return h

    def _decoder_stage(self, stage: nn.Sequential, h: SparseTensor, skip: SparseTensor | None,
                       head: nn.Module | None, reduced: torch.Tensor | None = None) -> SparseTensor:
        """One decoder stage on ``cat(h, skip)`` (or ``h``), then ``head`` if given.

        Under inference three of its steps share passes: a TE-NeXt block with a projection shortcut
        reads ``h`` and the skip as two inputs of its Linears (the concatenation is never built); a
        first block without a skip or shortcut gets its reduce Linear's output (``reduced``) from
        the up-step's pass; and a last TE-NeXt block applies a Linear head in its own last pass
        (its full-resolution output never leaves the cache: only the logits are written).
        """
        blocks = list(stage)
        for j, block in enumerate(blocks):
            fused = isinstance(block, TeNextBlock) and block._fusable(h)
            if skip is not None and not (fused and block.shortcut is not None):
                h, skip = cat(h, skip), None
            fused_head = head if fused and j == len(blocks) - 1 and isinstance(head, tn.Linear) else None
            given = reduced if j == 0 else None
            h = block._forward_fused(h, head=fused_head, more=skip, reduced=given) if fused else block(h)
            skip = None
            if fused_head is not None:
                return h
        if skip is not None:
            h = cat(h, skip)
        return h if head is None else head(h)
