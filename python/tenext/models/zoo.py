"""Registered variants: TE-NeXt as released and the paper's ablation baselines (DESIGN.md section 4)."""

from __future__ import annotations

import dataclasses

from tenext.models._registry import register_model
from tenext.models.unet import SparseUNet, UNetConfig

__all__: list[str] = []

_MINK = UNetConfig(block="basic", norm="bn", act="relu", block_kernel=3, skip_strides=(8, 4, 2, 1), drop_path_rate=0.0)


def _create(base: UNetConfig, **overrides: object) -> SparseUNet:
    return SparseUNet(dataclasses.replace(base, **overrides))  # type: ignore[arg-type]


@register_model
def tenext(**overrides: object) -> SparseUNet:
    """TE-NeXt as released: ConvNeXt-style bottleneck blocks with 7^3 convs, skips at strides 8 and 4, 5,425,105 parameters."""
    return _create(UNetConfig(), **overrides)


@register_model
def minkunet14(**overrides: object) -> SparseUNet:
    """MinkowskiEngine's MinkUNet14: one BasicBlock per stage, 4 skips, BatchNorm."""
    return _create(_MINK, **overrides)


@register_model
def minkunet18(**overrides: object) -> SparseUNet:
    """MinkUNet18: two BasicBlocks per stage."""
    return _create(_MINK, depths=(2,) * 8, **overrides)


@register_model
def minkunet34c(**overrides: object) -> SparseUNet:
    """MinkUNet34C: depths 2, 3, 4, 6, 2, 2, 2, 2."""
    return _create(_MINK, depths=(2, 3, 4, 6, 2, 2, 2, 2), **overrides)


@register_model
def minkunet14_3skip(**overrides: object) -> SparseUNet:
    """MinkUNet14 keeping skips at strides 8, 4 and 2 only."""
    return _create(_MINK, skip_strides=(8, 4, 2), **overrides)


@register_model
def minkunet14_2skip(**overrides: object) -> SparseUNet:
    """MinkUNet14 keeping skips at strides 8 and 4 only (TE-NeXt's skip pattern)."""
    return _create(_MINK, skip_strides=(8, 4), **overrides)


@register_model
def minkunet14_2skip_bottleneck(**overrides: object) -> SparseUNet:
    """2-skip MinkUNet14 with Bottleneck blocks."""
    return _create(_MINK, skip_strides=(8, 4), block="bottleneck", **overrides)


@register_model
def minkunet14_2skip_se(**overrides: object) -> SparseUNet:
    """2-skip MinkUNet14 with squeeze-and-excitation BasicBlocks (reduction 16)."""
    return _create(_MINK, skip_strides=(8, 4), block="se", **overrides)


@register_model
def minkunet14_2skip_convnext(**overrides: object) -> SparseUNet:
    """2-skip MinkUNet14 with ConvNeXt-style blocks (dense 7^3 conv, LN, 4x MLP with GELU)."""
    return _create(_MINK, skip_strides=(8, 4), block="convnext", block_kernel=7, **overrides)
