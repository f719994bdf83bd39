# Hand-written stubs of the private compiled module (checked with `python -m mypy.stubtest tenext._core`).
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "BATCH_MAX",
    "COORD_MAX",
    "COORD_MIN",
    "ConvPlan",
    "KdTree",
    "Support",
    "TenextError",
    "build_info",
    "downsample",
    "get_num_threads",
    "kernel_map",
    "kernel_map_plan",
    "kernel_offsets",
    "layer_norm",
    "linear",
    "plan_rrt",
    "screen_points",
    "set_doze_ms",
    "set_linger_us",
    "set_num_threads",
    "strided_map_from_downsample",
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
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int64], npt.NDArray[np.uint32], int]:
    """``(coords, inverse, counts, dropped)``.

    coords are ``(M, 3)`` ``[x, y, z]`` rows without ``batch``, ``(M, 4)`` ``[b, x, y, z]`` with it.
    """
def kernel_map(
    in_coords: npt.NDArray[np.int32],
    out_coords: npt.NDArray[np.int32],
    kernel_size: int,
    *,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int64]]: ...
def kernel_map_plan(
    in_coords: npt.NDArray[np.int32],
    out_coords: npt.NDArray[np.int32],
    kernel_size: int,
    *,
    tensor_stride: int = 1,
    dilation: int = 1,
    transposed: bool = False,
) -> tuple[npt.NDArray[np.int64], ConvPlan]: ...
def strided_map_from_downsample(
    fine: npt.NDArray[np.int32],
    coarse: npt.NDArray[np.int32],
    inverse: npt.NDArray[np.int64],
    kernel_size: int,
    *,
    tensor_stride: int = 1,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int64]]: ...
def downsample(
    coords: npt.NDArray[np.int32], stride: int, *, tensor_stride: int = 1
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int64]]: ...
def kernel_offsets(kernel_size: int) -> npt.NDArray[np.int32]: ...
def screen_points(
    points: npt.NDArray[np.float32] | npt.NDArray[np.float64],
    *,
    bound: float,
    transform: npt.NDArray[np.float64] | None = None,
    crop: tuple[float, float] | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], int, int, int, int, int | None]: ...
def linear(
    x: npt.NDArray[np.float32],
    weight: npt.NDArray[np.float32],
    *,
    bias: npt.NDArray[np.float32] | None = None,
    gamma: npt.NDArray[np.float32] | None = None,
    beta: npt.NDArray[np.float32] | None = None,
    eps: float = 1e-5,
    act: str = "identity",
    residual: npt.NDArray[np.float32] | None = None,
    head_weight: npt.NDArray[np.float32] | None = None,
    head_bias: npt.NDArray[np.float32] | None = None,
    x2: npt.NDArray[np.float32] | None = None,
    weight2: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]: ...
def layer_norm(
    x: npt.NDArray[np.float32],
    gamma: npt.NDArray[np.float32],
    beta: npt.NDArray[np.float32],
    *,
    eps: float = 1e-5,
    act: str = "identity",
    residual: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]: ...
def set_num_threads(n: int) -> None: ...
def set_linger_us(us: int) -> None: ...
def set_doze_ms(ms: int) -> None: ...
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
    def sub_kernel(self, rows: list[int]) -> ConvPlan: ...
    def pairs(self) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]: ...
    @property
    def n_in(self) -> int: ...
    @property
    def n_out(self) -> int: ...
    @property
    def n_offsets(self) -> int: ...
    @property
    def n_pairs(self) -> int: ...
    @property
    def sorted_order(self) -> bool:
        """Whether the plan runs in the coordinate sets' sorted order (a dense map of unsorted rows)."""
    def forward(
        self,
        feats: npt.NDArray[np.float32],
        weight: npt.NDArray[np.float32],
        *,
        gamma: npt.NDArray[np.float32] | None = None,
        beta: npt.NDArray[np.float32] | None = None,
        eps: float = 1e-5,
        act: str = "identity",
        then_weight: npt.NDArray[np.float32] | None = None,
        then_bias: npt.NDArray[np.float32] | None = None,
        then_gamma: npt.NDArray[np.float32] | None = None,
        then_beta: npt.NDArray[np.float32] | None = None,
        then_eps: float = 1e-5,
        then_act: str = "identity",
    ) -> npt.NDArray[np.float32] | tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """With ``then_weight``: ``(h, then(h))``, the next Linear (+ norm) applied in the same pass."""
    def backward_features(
        self, grad_out: npt.NDArray[np.float32], weight: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]: ...
    def backward_weight(
        self, feats: npt.NDArray[np.float32], grad_out: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]: ...

@final
class KdTree:
    """A k-d tree over 2-D or 3-D points for exact k-NN, radius and disc / swept-disc collision queries.

    Built from a C-contiguous ``(N, 2)`` or ``(N, 3)`` float32 / float64 array (widened to float64);
    query results index its rows. Every query takes a C-contiguous ``(M, dim)`` float32 / float64
    array, releases the GIL and does not depend on the thread count. Bad input raises ValueError.
    """

    def __new__(cls, points: npt.NDArray[np.float32] | npt.NDArray[np.float64]) -> KdTree: ...
    @property
    def n(self) -> int:
        """Number of points."""
    @property
    def dim(self) -> int:
        """Dimension of the points (2 or 3)."""
    def __len__(self) -> int: ...
    def knn(
        self, queries: npt.NDArray[np.float32] | npt.NDArray[np.float64], k: int
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """``(indices, distances)`` of the ``k`` nearest points, ``(M, k)`` each, sorted by distance then index.

        Columns beyond the number of points are ``-1`` / ``inf``.
        """
    def radius(self, queries: npt.NDArray[np.float32] | npt.NDArray[np.float64], r: float) -> list[npt.NDArray[np.int64]]:
        """Ascending indices of the points within distance ``r`` (inclusive) of every query."""
    def nearest_distance(self, queries: npt.NDArray[np.float32] | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Distance to the nearest point, ``(M,)``; ``inf`` for an empty tree."""
    def disc_free(self, points: npt.NDArray[np.float32] | npt.NDArray[np.float64], r: float) -> npt.NDArray[np.bool_]:
        """Whether no point is strictly closer than ``r`` to every row, ``(M,)``."""
    def segment_free(
        self,
        a: npt.NDArray[np.float32] | npt.NDArray[np.float64],
        b: npt.NDArray[np.float32] | npt.NDArray[np.float64],
        r: float,
    ) -> npt.NDArray[np.bool_]:
        """Whether no point is closer than ``r`` to the segment ``a[i] -> b[i]`` (exact swept disc), ``(M,)``."""

@final
class Support:
    """Height of known ground: the median z of traversable points within ``rho`` in xy (NaN: unsupported).

    ``rho = min(max_radius, max(min_radius, factor * R**2 * beam_spacing_rad / sensor_height))``, with ``R``
    the horizontal distance from ``origin``. ``beam_spacing_rad`` defaults to 26.8 deg / 63.
    """

    def __new__(
        cls,
        points: npt.NDArray[np.float32] | npt.NDArray[np.float64],
        *,
        min_radius: float = 0.5,
        factor: float = 0.6,
        beam_spacing_rad: float = ...,
        sensor_height: float = 1.73,
        origin: tuple[float, float] | list[float] | npt.NDArray[np.float64] | None = None,
        max_radius: float = ...,
    ) -> Support: ...
    @property
    def n(self) -> int:
        """Number of traversable points."""
    def __len__(self) -> int: ...
    def query(self, xy: npt.NDArray[np.float32] | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Median support z at every ``(M, 2)`` row, NaN where unsupported."""
    def radius_at(self, xy: npt.NDArray[np.float32] | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The support radius ``rho`` at every ``(M, 2)`` row."""

def plan_rrt(
    obstacles_xy: npt.NDArray[np.float32] | npt.NDArray[np.float64],
    traversable_xyz: npt.NDArray[np.float32] | npt.NDArray[np.float64],
    start: tuple[float, ...] | list[float] | npt.NDArray[np.float64],
    goal: tuple[float, ...] | list[float] | npt.NDArray[np.float64],
    *,
    robot_radius: float = 0.3,
    margin: float = 0.15,
    step: float = 0.5,
    goal_bias: float = 0.05,
    goal_tolerance: float = 0.3,
    bounds: tuple[float, float, float, float] | list[float] | None = None,
    max_iterations: int = 10000,
    max_time: float | None = None,
    seed: int = 0,
    star: bool = False,
    shortcut: bool = False,
    edge_resolution: float = 0.25,
    star_gamma: float | None = None,
    star_radius_steps: float = 2.0,
    support_min_radius: float = 0.5,
    support_factor: float = 0.6,
    beam_spacing_rad: float = ...,
    sensor_height: float = 1.73,
    sensor_origin: tuple[float, float] | list[float] | None = None,
    support_max_radius: float = ...,
) -> dict[str, Any]:
    """Plan with RRT (RRT* with ``star``) over (x, y) with z from the support of ``traversable_xyz``.

    Planning uses the disc radius ``robot_radius + margin``. Returns ``success``, ``reason``, ``path``
    ``(K, 3)``, ``path_length``, ``iterations``, ``nodes_expanded``, ``validity_checks``, ``time_s`` (planning
    only, not building the obstacle tree and support), ``tree_nodes`` ``(M, 2)`` and ``tree_parents`` ``(M,)``
    int64 (``-1`` for the root). Deterministic for a ``seed`` unless ``max_time`` ends the search; invalid input
    raises ValueError; a start or goal in collision or without support is a reported failure.
    """
