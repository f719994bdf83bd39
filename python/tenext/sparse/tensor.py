"""`SparseTensor`: features on a sparse set of voxel coordinates, MinkowskiEngine-style.

A sparse tensor is plain data: ``feats`` (M, C), ``coords`` (M, 4) int32 rows ``[batch, x, y, z]``
in voxel units of the finest grid, and the tensor ``stride`` (x, y, z are multiples of it). The
attached `CoordinateManager` is shared by every tensor derived from the same input, so a network's
kernel maps are built once per forward pass.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch

from tenext.sparse import ops
from tenext.sparse.manager import CoordinateManager

__all__ = ["SparseTensor", "cat"]


class SparseTensor:
    """Features ``(M, C)`` on int32 coordinates ``(M, 4)`` ``[batch, x, y, z]`` at a tensor stride.

    Parameters
    ----------
    feats
        ``(M, C)`` float tensor, row-aligned with ``coords``.
    coords
        int32 ``(M, 4)`` tensor or array of unique rows.
    stride
        Tensor stride; every x, y, z must be a multiple of it.
    manager
        Share the coordinate manager of another tensor (internal; layers pass it on).

    Examples
    --------
    >>> import numpy as np, tenext
    >>> x = tenext.SparseTensor.from_points([np.random.rand(100, 3).astype(np.float32)], voxel_size=0.2)
    >>> x.feats.shape[1], x.coords.shape[1], x.stride
    (1, 4, 1)
    """

    def __init__(
        self,
        feats: torch.Tensor,
        coords: torch.Tensor | np.ndarray,
        stride: int = 1,
        *,
        manager: CoordinateManager | None = None,
    ) -> None:
        if not isinstance(feats, torch.Tensor) or feats.dim() != 2:
            got = getattr(feats, "shape", type(feats))
            raise ValueError(f"feats must be a 2-D torch tensor (M, C), got {got}")
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        if manager is None:
            arr = ops.coords_to_numpy(coords)
            if arr.shape[0] != feats.shape[0]:
                raise ValueError(f"feats has {feats.shape[0]} rows but coords has {arr.shape[0]}")
            if stride > 1 and arr.shape[0] and np.any(arr[:, 1:] % stride):
                raise ValueError(f"coordinates must be multiples of the tensor stride {stride}")
            manager = CoordinateManager(arr, stride)
        elif manager.coords(stride).shape[0] != feats.shape[0]:
            rows = manager.coords(stride).shape[0]
            raise ValueError(f"feats has {feats.shape[0]} rows but the stride-{stride} coordinates have {rows}")
        self.feats = feats
        self.stride = stride
        self.manager = manager

    @property
    def coords(self) -> torch.Tensor:
        """int32 ``(M, 4)`` torch tensor of ``[batch, x, y, z]`` rows."""
        return self.manager.coords_torch(self.stride)

    @property
    def C(self) -> torch.Tensor:  # noqa: N802 - MinkowskiEngine's name
        """Alias of `coords`."""
        return self.coords

    @property
    def F(self) -> torch.Tensor:  # noqa: N802 - MinkowskiEngine's name
        """Alias of `feats`."""
        return self.feats

    def __len__(self) -> int:
        return int(self.feats.shape[0])

    def __repr__(self) -> str:
        return f"SparseTensor(voxels={len(self)}, channels={self.feats.shape[1]}, stride={self.stride}, dtype={self.feats.dtype})"

    def replace(self, feats: torch.Tensor) -> SparseTensor:
        """A tensor with new features on the same coordinates (and the same point maps)."""
        return SparseTensor(feats, self.coords, self.stride, manager=self.manager)

    @classmethod
    def from_points(
        cls,
        points: Sequence[npt.ArrayLike] | npt.ArrayLike,
        voxel_size: float | Sequence[float],
        *,
        dtype: torch.dtype = torch.float32,
    ) -> SparseTensor:
        """Voxelize one or more scans into one batched tensor with one feature (1.0) per voxel.

        Parameters
        ----------
        points
            A list of ``(N_i, 3+)`` arrays (extra columns are ignored), or one array for one scan.
        voxel_size
            Voxel edge in metres (0.2 for TE-NeXt).
        dtype
            Feature dtype.

        Returns
        -------
        SparseTensor
            Batch ``i`` holds scan ``i``; the point-to-voxel maps are kept for `to_points`.
        """
        scans = [points] if isinstance(points, np.ndarray | torch.Tensor) and np.ndim(points) == 2 else list(points)
        arrays = []
        for i, p in enumerate(scans):
            a = p.detach().cpu().numpy() if isinstance(p, torch.Tensor) else np.asarray(p)
            if a.ndim != 2 or a.shape[1] < 3:
                raise ValueError(f"scan {i} must have shape (N, 3+), got {a.shape}")
            if a.dtype not in (np.float32, np.float64):
                raise ValueError(f"scan {i} must be float32 or float64, got {a.dtype}")
            arrays.append(a[:, :3])
        sizes = [a.shape[0] for a in arrays]
        common = np.result_type(*[a.dtype for a in arrays]) if arrays else np.float32
        xyz = np.ascontiguousarray(np.concatenate(arrays, axis=0) if arrays else np.zeros((0, 3)), dtype=common)
        batch = np.repeat(np.arange(len(arrays), dtype=np.int32), sizes)
        coords, inverse = ops.voxelize(xyz, voxel_size, batch=batch)
        x = cls(torch.ones((coords.shape[0], 1), dtype=dtype), coords, 1)
        x.manager.point_inverse, x.manager.scan_sizes = inverse, sizes
        return x

    @property
    def point_inverse(self) -> np.ndarray:
        """int64 ``(N,)``: the voxel row of every input point (all scans concatenated)."""
        inverse = self.manager.point_inverse
        if inverse is None:
            raise ValueError("this tensor does not descend from SparseTensor.from_points, so it has no point map")
        return inverse

    def to_points(self, *, split: bool = False) -> torch.Tensor | list[torch.Tensor]:
        """Slice voxel features back to every input point: ``feats[inverse]``.

        Parameters
        ----------
        split
            Return one tensor per scan instead of all points concatenated.
        """
        if self.stride != 1:
            raise ValueError(f"to_points needs a stride-1 tensor, this one has stride {self.stride}")
        per_point = self.feats.index_select(0, torch.from_numpy(self.point_inverse))
        if split:
            assert self.manager.scan_sizes is not None
            return list(torch.split(per_point, self.manager.scan_sizes))
        return per_point


def cat(*tensors: SparseTensor) -> SparseTensor:
    """Concatenate features along channels; all tensors must sit on the same coordinates.

    Examples
    --------
    >>> import numpy as np, tenext
    >>> x = tenext.SparseTensor.from_points([np.zeros((3, 3), np.float32)], 0.2)
    >>> tenext.cat(x, x).feats.shape[1]
    2
    """
    if len(tensors) == 1 and isinstance(tensors[0], list | tuple):
        tensors = tuple(tensors[0])  # type: ignore[assignment]
    if not tensors:
        raise ValueError("cat needs at least one tensor")
    first = tensors[0]
    for t in tensors[1:]:
        same = t.manager is first.manager and t.stride == first.stride
        if not same and not (t.stride == first.stride and torch.equal(t.coords, first.coords)):
            raise ValueError(f"cat needs tensors on the same coordinates (strides {first.stride} and {t.stride})")
    feats = [t.feats for t in tensors]
    if not torch.is_grad_enabled() and all(f.device.type == "cpu" and f.dtype == feats[0].dtype for f in feats):
        # numpy's single-threaded copy: torch.cat would wake torch's OpenMP pool between two core
        # calls, whose spinning workers then compete with tenext's (see tenext.nn._fused).
        return first.replace(torch.from_numpy(np.concatenate([f.detach().numpy() for f in feats], axis=1)))
    return first.replace(torch.cat(feats, dim=1))
