"""Sparse 3-D convolution layers (MinkowskiEngine-compatible coordinates, DESIGN.md section 3)."""

from __future__ import annotations

import math

import torch
from torch import nn

from tenext.sparse.conv import MapTensors, sparse_conv
from tenext.sparse.ops import fused_conv_forward, fused_conv_forward_then, kernel_offsets
from tenext.sparse.tensor import SparseTensor

__all__ = ["Conv3d", "ConvTranspose3d"]


class _SparseConvBase(nn.Module):
    transposed = False

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, dilation: int = 1, bias: bool = False
    ) -> None:
        super().__init__()
        for name, v in (("in_channels", in_channels), ("out_channels", out_channels), ("kernel_size", kernel_size),
                        ("stride", stride), ("dilation", dilation)):
            if int(v) < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.kernel_size, self.stride, self.dilation = int(kernel_size), int(stride), int(dilation)
        self.kernel_volume = self.kernel_size**3
        self.weight = nn.Parameter(torch.empty(self.kernel_volume, self.in_channels, self.out_channels))
        self.bias = nn.Parameter(torch.zeros(self.out_channels)) if bias else None
        self.register_buffer("kernel_offsets", torch.from_numpy(kernel_offsets(self.kernel_size)), persistent=False)
        self.reset_parameters()

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"dilation={self.dilation}, bias={self.bias is not None}")

    def _output_stride(self, x: SparseTensor) -> int:
        raise NotImplementedError

    def _map(self, x: SparseTensor) -> tuple[int, MapTensors]:
        if not isinstance(x, SparseTensor):
            raise TypeError(f"expected a SparseTensor, got {type(x).__name__}")
        if x.feats.shape[1] != self.in_channels:
            raise ValueError(f"{type(self).__name__} expects {self.in_channels} input channels, got {x.feats.shape[1]}")
        out_stride = self._output_stride(x)
        return out_stride, x.manager.kernel_map(x.stride, out_stride, self.kernel_size, self.dilation, self.transposed)

    def forward_norm_act(self, x: SparseTensor, norm: tuple[torch.Tensor, torch.Tensor, float], act: str) -> SparseTensor:
        """Inference only (no bias): ``act(LayerNorm(conv(x)))`` with the norm fused into the conv's pass."""
        if self.bias is not None:
            raise ValueError("the fused conv-norm path has no bias")
        out_stride, m = self._map(x)
        out = fused_conv_forward(m.plan(int(x.feats.shape[0])), x.feats, self.weight, norm=norm, act=act)
        return SparseTensor(out, x.manager.coords_torch(out_stride), out_stride, manager=x.manager)

    def forward_norm_act_then(self, x: SparseTensor, norm: tuple[torch.Tensor, torch.Tensor, float], act: str,
                              then_weight_t: torch.Tensor, then_bias: torch.Tensor | None = None,
                              then_norm: tuple[torch.Tensor, torch.Tensor, float] | None = None,
                              then_act: str = "identity") -> tuple[SparseTensor, torch.Tensor]:
        """`forward_norm_act`, then the next Linear (``then_weight_t``: ``(C_out, C_then)``) + norm on its rows, one pass."""
        if self.bias is not None:
            raise ValueError("the fused conv-norm path has no bias")
        out_stride, m = self._map(x)
        h, y = fused_conv_forward_then(m.plan(int(x.feats.shape[0])), x.feats, self.weight, norm, act, then_weight_t,
                                       then_bias=then_bias, then_norm=then_norm, then_act=then_act)
        return SparseTensor(h, x.manager.coords_torch(out_stride), out_stride, manager=x.manager), y

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Convolve ``x``; the output lives on the coordinate set at the output stride."""
        out_stride, m = self._map(x)
        out = sparse_conv(x.feats, self.weight, m)
        if self.bias is not None:
            out = out + self.bias
        return SparseTensor(out, x.manager.coords_torch(out_stride), out_stride, manager=x.manager)


class Conv3d(_SparseConvBase):
    """Sparse convolution: ``out[o] = sum_k sum_{i: c_in(i) = c_out(o) + s*dil*d_k} x[i] @ W[k]``.

    With ``stride == 1`` it is submanifold (output sites = input sites); with ``stride > 1`` the
    output sites are ``unique(floor(c / (stride*s)) * (stride*s))`` at tensor stride ``stride*s``.

    Args:
        in_channels: input feature channels.
        out_channels: output feature channels.
        kernel_size: cubic kernel size; odd kernels are centred, even ones span ``0 .. k-1``.
        stride: downsampling factor.
        dilation: kernel dilation.
        bias: add a learned bias (TE-NeXt uses none).

    ``weight`` has shape ``(K, C_in, C_out)``; row ``k`` belongs to ``kernel_offsets[k]``.
    """

    def reset_parameters(self) -> None:
        """Kaiming-normal with ``fan_out = k^3 * C_out`` and the ReLU gain (as released)."""
        std = math.sqrt(2.0 / (self.kernel_volume * self.out_channels))
        with torch.no_grad():
            self.weight.normal_(0.0, std)

    def _output_stride(self, x: SparseTensor) -> int:
        if self.stride == 1:
            return x.stride
        return x.manager.downsampled(x.stride, self.stride)


class ConvTranspose3d(_SparseConvBase):
    """Transposed sparse convolution from stride ``s`` to ``s / stride`` (offsets at the output stride).

    ``out[o] = sum_k sum_{i: c_out(o) = c_in(i) + s_out*dil*d_k} x[i] @ W[k]``; the kernel is not
    flipped. Output sites are the coordinate set already seen at ``s_out`` (the encoder's); a
    transposed convolution never generates sites, and raises ``ValueError`` if none exists.

    Args:
        in_channels: input feature channels.
        out_channels: output feature channels.
        kernel_size: cubic kernel size.
        stride: upsampling factor; must divide the input's tensor stride.
        dilation: kernel dilation.
        bias: add a learned bias.
    """

    transposed = True

    def reset_parameters(self) -> None:
        """Uniform in ``±1/sqrt(C_out * k^3)`` (as released)."""
        bound = 1.0 / math.sqrt(self.out_channels * self.kernel_volume)
        with torch.no_grad():
            self.weight.uniform_(-bound, bound)

    def _output_stride(self, x: SparseTensor) -> int:
        if x.stride % self.stride:
            raise ValueError(f"ConvTranspose3d(stride={self.stride}) cannot upsample a tensor at stride {x.stride}")
        out_stride = x.stride // self.stride
        if not x.manager.has(out_stride):
            raise ValueError(
                f"ConvTranspose3d has no coordinate set at stride {out_stride} to write to (known strides: "
                f"{x.manager.strides}); it never generates sites, so run the matching strided Conv3d first"
            )
        return out_stride
