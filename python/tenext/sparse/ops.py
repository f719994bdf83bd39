"""Typed, documented wrappers of the Rust core's voxel and kernel-map operations.

Arrays cross into Rust as numpy (zero-copy when they are C-contiguous with the right dtype) and come
back as new numpy arrays. This module is also the one place where torch tensors meet numpy:
`coords_to_numpy` and `indices_to_torch` are the only conversions the sparse layers use.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from tenext import _core

__all__ = [
    "COORD_MAX",
    "COORD_MIN",
    "KernelMap",
    "downsample",
    "kernel_map",
    "kernel_map_plan",
    "kernel_offsets",
    "strided_map_from_downsample",
    "voxelize",
    "voxelize_with_counts",
]

COORD_MIN: int = _core.COORD_MIN
"""Smallest voxel coordinate the 64-bit keys can hold (-131072)."""
COORD_MAX: int = _core.COORD_MAX
"""Largest voxel coordinate the 64-bit keys can hold (131071)."""


def _voxel_size3(voxel_size: float | Sequence[float]) -> tuple[float, float, float]:
    if np.ndim(voxel_size) == 0:
        v = float(voxel_size)  # type: ignore[arg-type]
        return (v, v, v)
    vs = [float(v) for v in voxel_size]  # type: ignore[union-attr]
    if len(vs) != 3:
        raise ValueError(f"voxel_size must be a scalar or 3 values, got {len(vs)}")
    return (vs[0], vs[1], vs[2])


def _points_array(points: npt.ArrayLike) -> np.ndarray:
    """Check ``points`` is a C-contiguous float32/float64 ``(N, 3)`` array (torch tensors are converted).

    The C-contiguity check must happen here: the binding's slice view also accepts F-contiguous
    arrays and would read their column-major buffer as rows.
    """
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().contiguous().numpy()
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {arr.shape}")
    if arr.dtype not in (np.float32, np.float64):
        raise ValueError(f"points must be float32 or float64, got {arr.dtype}")
    if not arr.flags.c_contiguous:
        raise ValueError("points must be C-contiguous (use numpy.ascontiguousarray)")
    return arr


def voxelize_with_counts(
    points: npt.ArrayLike,
    voxel_size: float | Sequence[float],
    *,
    batch: npt.ArrayLike | None = None,
    drop_non_finite: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Voxelize and also return per-voxel point counts and the number of dropped points.

    Parameters
    ----------
    points, voxel_size, batch
        As in `voxelize`.
    drop_non_finite
        Drop NaN / Inf points (their inverse is -1) instead of raising ``ValueError``.

    Returns
    -------
    coords, inverse, counts, dropped
        ``counts`` is uint32 (M,), ``dropped`` the number of non-finite points removed.
    """
    arr = _points_array(points)
    b = None
    if batch is not None:
        b = np.asarray(batch)
        if b.ndim != 1 or not np.issubdtype(b.dtype, np.integer):
            raise ValueError(f"batch must be a 1-D integer array, got shape {b.shape} dtype {b.dtype}")
        if b.size and (b.min() < 0 or b.max() > _core.BATCH_MAX):
            raise OverflowError(f"batch ids must be in [0, {_core.BATCH_MAX}]")
        b = np.ascontiguousarray(b, dtype=np.int32)
    # the core returns [x, y, z] rows without batch ids, [b, x, y, z] with them
    coords, inverse, counts, dropped = _core.voxelize(
        arr, _voxel_size3(voxel_size), batch=b, drop_non_finite=drop_non_finite
    )
    return coords, inverse, counts, dropped


def voxelize(
    points: npt.ArrayLike, voxel_size: float | Sequence[float], *, batch: npt.ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Quantize points to unique voxels: ``c = floor(float64(p) / float64(voxel_size))``.

    Voxels come out in ascending lexicographic order of the signed ``(b, x, y, z)``, independent of
    the thread count; memory is proportional to the number of points.

    Parameters
    ----------
    points
        ``(N, 3)`` float32 or float64 array (C-contiguous arrays are read without copying).
    voxel_size
        Edge length in metres, a scalar or one value per axis; each must be finite and > 0.
    batch
        Optional ``(N,)`` integer batch id per point, in ``[0, 1023]``.

    Returns
    -------
    coords
        int32 ``(M, 3)``, or ``(M, 4)`` rows ``[b, x, y, z]`` when ``batch`` is given.
    inverse
        int64 ``(N,)``: the row of each point's voxel.

    Raises
    ------
    ValueError
        Wrong shape or dtype, a voxel size <= 0, NaN or Inf points.
    OverflowError
        A voxel coordinate outside ``[COORD_MIN, COORD_MAX]``.

    Examples
    --------
    >>> import numpy as np
    >>> coords, inverse = voxelize(np.array([[0.1, 0.1, 0.1], [0.15, 0.0, 0.0]]), 0.2)
    >>> coords.tolist(), inverse.tolist()
    ([[0, 0, 0]], [0, 0])
    """
    coords, inverse, _, _ = voxelize_with_counts(points, voxel_size, batch=batch)
    return coords, inverse


@dataclass(frozen=True)
class KernelMap:
    """(input row, output row) pairs of a sparse convolution, grouped by kernel offset.

    Pairs of offset ``k`` (weight row ``k``, unit offset ``offsets[k]``) are
    ``in_idx[offset_ptr[k]:offset_ptr[k+1]]`` / ``out_idx[...]``, sorted by output row.
    """

    offsets: np.ndarray
    """int32 (K, 3) unit kernel offsets in weight-row order (z fastest)."""
    in_idx: np.ndarray
    """int32 (P,) input rows."""
    out_idx: np.ndarray
    """int32 (P,) output rows."""
    offset_ptr: np.ndarray
    """int64 (K + 1,) start of each offset's pairs."""

    def __len__(self) -> int:
        return int(self.in_idx.shape[0])

    def pairs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the (in_idx, out_idx) pairs of kernel offset ``k``."""
        lo, hi = int(self.offset_ptr[k]), int(self.offset_ptr[k + 1])
        return self.in_idx[lo:hi], self.out_idx[lo:hi]


def coords_to_numpy(coords: torch.Tensor | np.ndarray, name: str = "coords") -> np.ndarray:
    """Return ``coords`` as a C-contiguous int32 ``(N, 4)`` numpy array (no copy when possible)."""
    if isinstance(coords, torch.Tensor):
        if coords.dtype != torch.int32:
            raise ValueError(f"{name} must be an int32 tensor, got {coords.dtype}")
        coords = coords.detach().cpu().contiguous().numpy()
    arr = np.asarray(coords)
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.dtype != np.int32:
        raise ValueError(f"{name} must be an int32 (N, 4) array [batch, x, y, z], got shape {arr.shape} dtype {arr.dtype}")
    if not arr.flags.c_contiguous:
        raise ValueError(f"{name} must be C-contiguous (use numpy.ascontiguousarray)")
    return arr


def indices_to_torch(idx: np.ndarray) -> torch.Tensor:
    """Convert an index array from the core to the int64 tensor torch's index ops take."""
    return torch.from_numpy(np.ascontiguousarray(idx, dtype=np.int64))


def kernel_map(
    in_coords: np.ndarray | torch.Tensor,
    out_coords: np.ndarray | torch.Tensor,
    kernel_size: int,
    *,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> KernelMap:
    """Build the kernel map of a sparse convolution.

    Output ``o`` takes input ``i`` at offset ``k`` iff ``c_in(i) = c_out(o) + tensor_stride *
    dilation * d_k`` (convolution; ``tensor_stride`` is the input's), or iff ``c_out(o) = c_in(i) +
    tensor_stride * dilation * d_k`` when ``transposed`` (``tensor_stride`` is then the output's).
    Odd kernels are centred (``d`` in ``-(k-1)/2 .. (k-1)/2``), even ones run ``0 .. k-1``.

    Parameters
    ----------
    in_coords, out_coords
        int32 ``(N, 4)`` rows ``[batch, x, y, z]``; the input rows must be unique.
    kernel_size
        Cubic kernel size, 1 to 31.
    tensor_stride, dilation
        Offset unit and dilation (>= 1).
    transposed
        Build a transposed convolution's map (the down map with in and out swapped).

    Returns
    -------
    KernelMap

    Raises
    ------
    ValueError
        Bad dtype, shape or parameters, or duplicate input rows.
    OverflowError
        Coordinates whose kernel reach leaves the key range.

    Examples
    --------
    >>> import numpy as np
    >>> c = np.array([[0, 0, 0, 0], [0, 0, 0, 1]], dtype=np.int32)
    >>> m = kernel_map(c, c, 3)
    >>> len(m), m.pairs(13)[0].tolist()
    (4, [0, 1])
    """
    a = coords_to_numpy(in_coords, "in_coords")
    b = a if out_coords is in_coords else coords_to_numpy(out_coords, "out_coords")
    offsets, in_idx, out_idx, ptr = _core.kernel_map(
        a, b, int(kernel_size), tensor_stride=int(tensor_stride), dilation=int(dilation), transposed=bool(transposed)
    )
    return KernelMap(offsets=offsets, in_idx=in_idx, out_idx=out_idx, offset_ptr=ptr)


def kernel_map_plan(
    in_coords: np.ndarray | torch.Tensor,
    out_coords: np.ndarray | torch.Tensor,
    kernel_size: int,
    *,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> tuple[np.ndarray, _core.ConvPlan]:
    """`kernel_map` and the fused kernels' `conv_plan` of it in one core call: ``(offset_ptr, plan)``.

    The map's pair arrays become the plan's without a copy, and a dense map of unsorted rows (at
    least 12 pairs per output row, a 7^3 map of a scan) stays in the sets' sorted order
    (``plan.sorted_order``): the plan gathers the features into that order and writes each output
    row back to its caller row, which saves placing the pairs in caller order and gives the
    kernels neighbouring rows. ``plan.pairs()`` gives the caller-order map as int32 copies.
    Arguments and errors as in `kernel_map`.
    """
    a = coords_to_numpy(in_coords, "in_coords")
    b = a if out_coords is in_coords else coords_to_numpy(out_coords, "out_coords")
    return _core.kernel_map_plan(
        a, b, int(kernel_size), tensor_stride=int(tensor_stride), dilation=int(dilation), transposed=bool(transposed)
    )


def strided_map_from_downsample(fine: np.ndarray, coarse: np.ndarray, inverse: np.ndarray, kernel_size: int, *,
                                tensor_stride: int = 1) -> KernelMap:
    """The map of a strided conv whose even kernel equals its stride, read off `downsample`'s result.

    Equals ``kernel_map(fine, coarse, kernel_size, tensor_stride=tensor_stride)`` when ``coarse,
    inverse = downsample(fine, kernel_size, tensor_stride=tensor_stride)``: the windows do not
    overlap, so each fine row pairs with its own coarse row (O(N), no search). ``ValueError``
    otherwise.
    """
    offsets, in_idx, out_idx, ptr = _core.strided_map_from_downsample(
        coords_to_numpy(fine, "fine"), coords_to_numpy(coarse, "coarse"), np.ascontiguousarray(inverse, dtype=np.int64),
        int(kernel_size), tensor_stride=int(tensor_stride),
    )
    return KernelMap(offsets, in_idx, out_idx, ptr)


def downsample(
    coords: np.ndarray | torch.Tensor, stride: int, *, tensor_stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates at ``stride * tensor_stride``: ``unique(floor(c / s) * s)`` and the fine-to-coarse map.

    Parameters
    ----------
    coords
        int32 ``(N, 4)`` rows ``[batch, x, y, z]`` at ``tensor_stride``.
    stride
        Downsampling factor (>= 1).
    tensor_stride
        Stride of ``coords``.

    Returns
    -------
    coarse
        int32 ``(M, 4)``, ascending.
    inverse
        int64 ``(N,)``: the coarse row of every input row.

    Examples
    --------
    >>> import numpy as np
    >>> c, inv = downsample(np.array([[0, -1, 0, 3], [0, 1, 1, 2]], dtype=np.int32), 2)
    >>> c.tolist(), inv.tolist()
    ([[0, -2, 0, 2], [0, 0, 0, 2]], [0, 1])
    """
    return _core.downsample(coords_to_numpy(coords), int(stride), tensor_stride=int(tensor_stride))


def kernel_offsets(kernel_size: int) -> np.ndarray:
    """Unit offsets ``(K, 3)`` of a cubic kernel in weight-row order (``k = (ix*K + iy)*K + iz``).

    Examples
    --------
    >>> kernel_offsets(3)[:2].tolist()
    [[-1, -1, -1], [-1, -1, 0]]
    """
    return _core.kernel_offsets(int(kernel_size))


def conv_plan(in_idx: np.ndarray, out_idx: np.ndarray, offset_ptr: np.ndarray, n_in: int, n_out: int) -> _core.ConvPlan:
    """Prepare a kernel map (int32 pair arrays, int64 ``offset_ptr``) for the fused convolution kernels."""
    return _core.ConvPlan(
        np.ascontiguousarray(in_idx, dtype=np.int32),
        np.ascontiguousarray(out_idx, dtype=np.int32),
        np.ascontiguousarray(offset_ptr, dtype=np.int64),
        int(n_in),
        int(n_out),
    )


def _f32_numpy(t: torch.Tensor) -> np.ndarray:
    """``t`` as a C-contiguous numpy array: a view when it is contiguous, else numpy's copy.

    Not ``t.contiguous()``: torch copies with its OpenMP workers, asleep after a pause, and on a
    2-vCPU host waking them cost 4.7-7.8 ms for a 2 MB gradient after 20 ms of idle, against 0.3 ms
    for numpy's single-threaded copy. Autograd hands the fused
    kernels such gradients often (``y.sum().backward()`` gives an expanded one).
    """
    return np.ascontiguousarray(t.detach().numpy())


def contiguous_f32(t: torch.Tensor) -> torch.Tensor:
    """``t`` (float32) as a C-contiguous tensor, copied as `_f32_numpy` copies (by numpy) only when it is not."""
    return t if t.is_contiguous() else torch.from_numpy(_f32_numpy(t))


def fused_conv_forward(plan: _core.ConvPlan, feats: torch.Tensor, weight: torch.Tensor, *,
                       norm: tuple[torch.Tensor, torch.Tensor, float] | None = None, act: str = "identity") -> torch.Tensor:
    """``out[o] = sum over pairs (i, o, k) of feats[i] @ weight[k]`` in the Rust core (float32).

    With ``norm = (gamma, beta, eps)``, then ``act(LayerNorm(out))`` per row in the same pass (no gradient).
    """
    if norm is None:
        return torch.from_numpy(plan.forward(_f32_numpy(feats), _f32_numpy(weight)))
    gamma, beta, eps = norm
    return torch.from_numpy(plan.forward(_f32_numpy(feats), _f32_numpy(weight), gamma=_f32_numpy(gamma),
                                         beta=_f32_numpy(beta), eps=float(eps), act=act))


def fused_conv_forward_then(plan: _core.ConvPlan, feats: torch.Tensor, weight: torch.Tensor,
                            norm: tuple[torch.Tensor, torch.Tensor, float], act: str, then_weight_t: torch.Tensor, *,
                            then_bias: torch.Tensor | None = None,
                            then_norm: tuple[torch.Tensor, torch.Tensor, float] | None = None,
                            then_act: str = "identity") -> tuple[torch.Tensor, torch.Tensor]:
    """`fused_conv_forward` with ``norm``, then a Linear (+ norm) on each output row in the same pass: ``(h, then(h))``.

    ``then_weight_t`` is ``(C_out, C_then)``; ``then_norm`` and ``then_act`` as in `fused_linear`.
    Bitwise ``h`` and `fused_linear` of it, without reading ``h`` back from memory (no gradient).
    """
    gamma, beta, eps = norm
    extra: dict = {"then_bias": None if then_bias is None else _f32_numpy(then_bias), "then_act": then_act}
    if then_norm is not None:
        extra.update(then_gamma=_f32_numpy(then_norm[0]), then_beta=_f32_numpy(then_norm[1]), then_eps=float(then_norm[2]))
    h, y = plan.forward(_f32_numpy(feats), _f32_numpy(weight), gamma=_f32_numpy(gamma), beta=_f32_numpy(beta), eps=float(eps),
                        act=act, then_weight=_f32_numpy(then_weight_t), **extra)
    return torch.from_numpy(h), torch.from_numpy(y)


def fused_conv_backward_features(plan: _core.ConvPlan, grad_out: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """The feature gradient of `fused_conv_forward`: ``(N_in, C_in)``."""
    return torch.from_numpy(plan.backward_features(_f32_numpy(grad_out), _f32_numpy(weight)))


def fused_conv_backward_weight(plan: _core.ConvPlan, feats: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """The weight gradient of `fused_conv_forward`: ``(K, C_in, C_out)``."""
    return torch.from_numpy(plan.backward_weight(_f32_numpy(feats), _f32_numpy(grad_out)))


def fused_linear(feats: torch.Tensor, weight_t: torch.Tensor, bias: torch.Tensor | None = None, *,
                 norm: tuple[torch.Tensor, torch.Tensor, float] | None = None, act: str = "identity",
                 residual: torch.Tensor | None = None,
                 head: tuple[torch.Tensor, torch.Tensor | None] | None = None,
                 second: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``feats @ weight_t (+ bias)``, then ``act(LayerNorm)`` with ``norm = (gamma, beta, eps)``, then ``+ residual``.

    One pass in the Rust core (float32, no gradient); ``weight_t`` is ``(C_in, C_out)``. With
    ``head = (head_weight_t, head_bias)`` (``(C_out, C_head)``, bias optional) the result is then
    multiplied by the head in the same pass, and only the ``(N, C_head)`` product is returned.
    With ``second = (feats2, weight2_t)``, ``feats2 @ weight2_t`` is added before the bias: bitwise
    the product of the two inputs' columns concatenated, without building that concatenation.
    """
    gamma, beta, eps = norm if norm is not None else (None, None, 1e-5)
    extra = {}
    if head is not None:
        extra = {"head_weight": _f32_numpy(head[0]), "head_bias": None if head[1] is None else _f32_numpy(head[1])}
    if second is not None:
        extra.update(x2=_f32_numpy(second[0]), weight2=_f32_numpy(second[1]))
    return torch.from_numpy(_core.linear(
        _f32_numpy(feats), _f32_numpy(weight_t),
        bias=None if bias is None else _f32_numpy(bias),
        gamma=None if gamma is None else _f32_numpy(gamma), beta=None if beta is None else _f32_numpy(beta),
        eps=float(eps), act=act, residual=None if residual is None else _f32_numpy(residual), **extra,
    ))


def fused_layer_norm(feats: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float, *, act: str = "identity",
                     residual: torch.Tensor | None = None) -> torch.Tensor:
    """``act(LayerNorm(feats)) (+ residual)`` per row, in one pass in the Rust core (float32, no gradient)."""
    return torch.from_numpy(_core.layer_norm(
        _f32_numpy(feats), _f32_numpy(gamma), _f32_numpy(beta), eps=float(eps), act=act,
        residual=None if residual is None else _f32_numpy(residual),
    ))
