# Hand-written stubs of the private compiled module (checked with `python -m mypy.stubtest tenext._core`).
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "BATCH_MAX",
    "COORD_MAX",
    "COORD_MIN",
    "ConvPlan",
    "TenextError",
    "build_info",
    "downsample",
    "get_num_threads",
    "kernel_map",
    "kernel_offsets",
    "set_num_threads",
    "voxelize",
]

COORD_MIN: int
COORD_MAX: int
BATCH_MAX: int

class TenextError(Exception): ...

def voxelize(
    points: npt.NDArray[np.float32] | npt.NDArray[np.float64],
    voxel_size: tuple[float, float, float] | list[float],
    *,
    batch: npt.NDArray[np.int32] | None = None,
    drop_non_finite: bool = False,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int64], npt.NDArray[np.uint32], int]: ...
def kernel_map(
    in_coords: npt.NDArray[np.int32],
    out_coords: npt.NDArray[np.int32],
    kernel_size: int,
    *,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int64]]: ...
def downsample(
    coords: npt.NDArray[np.int32], stride: int, *, tensor_stride: int = 1
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int64]]: ...
def kernel_offsets(kernel_size: int) -> npt.NDArray[np.int32]: ...
def set_num_threads(n: int) -> None: ...
def get_num_threads() -> int: ...
def build_info() -> dict[str, Any]: ...

@final
class ConvPlan:
    def __new__(
        cls,
        in_idx: npt.NDArray[np.int32],
        out_idx: npt.NDArray[np.int32],
        offset_ptr: npt.NDArray[np.int64],
        n_in: int,
        n_out: int,
    ) -> ConvPlan: ...
    @property
    def n_in(self) -> int: ...
    @property
    def n_out(self) -> int: ...
    @property
    def n_offsets(self) -> int: ...
    @property
    def n_pairs(self) -> int: ...
    def forward(self, feats: npt.NDArray[np.float32], weight: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
    def backward_features(
        self, grad_out: npt.NDArray[np.float32], weight: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]: ...
    def backward_weight(
        self, feats: npt.NDArray[np.float32], grad_out: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]: ...
