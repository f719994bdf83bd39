"""Sparse neural-network layers acting on `tenext.SparseTensor` (MinkowskiEngine-like)."""

from __future__ import annotations

from tenext.nn.conv import Conv3d, ConvTranspose3d
from tenext.nn.layers import GELU, BatchNorm, DropPath, LayerNorm, Linear, ReLU

__all__ = ["GELU", "BatchNorm", "Conv3d", "ConvTranspose3d", "DropPath", "LayerNorm", "Linear", "ReLU"]
