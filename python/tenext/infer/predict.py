"""The library call behind ``python -m tenext.infer``: an array of points in, one probability per point out.

Which points are classified
    A point is classified when its x, y, z are finite, it is not exactly (0, 0, 0) (the no-return
    marker of organized clouds such as RELLIS-3D's Ouster scans) and, when a crop is given, its
    horizontal distance from the origin (after ``transform``) lies in ``[min, max]``. Every other
    point gets NaN, so the output always lines up with the input row for row.

Frames
    Input is expected z-up in the sensor frame, as the network was trained. ``transform`` (a 4x4
    matrix, or ``x y z roll pitch yaw`` in metres and radians, applied as R = Rz(yaw) Ry(pitch)
    Rx(roll), then the translation) maps the input into that frame first.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

import tenext
from tenext import _core
from tenext.sparse._timing import map_build_seconds

__all__ = ["NoPointsError", "PredictResult", "UNCLASSIFIED", "as_transform", "predict", "predict_scan"]

KEY_RANGE = 131071
"""Largest voxel coordinate magnitude the core's keys hold (18 bits per axis, DESIGN.md section 3)."""

UNCLASSIFIED = 0xFFFF
"""The ``.label`` value of a point the network did not classify."""


class NoPointsError(ValueError):
    """A scan has no point that can be classified (empty, all non-finite, all cropped away)."""


@dataclass
class PredictResult:
    """Per-point probabilities plus what a report needs: counts, the threshold and per-stage times."""

    probabilities: np.ndarray
    """float32 ``(N,)``: traversability probability, NaN where not classified."""
    threshold: float
    """The decision threshold: the caller's, else the model's validation threshold."""
    n_voxels: int
    n_nonfinite: int
    """Points with a NaN or infinite coordinate."""
    n_zero: int
    """Points exactly at (0, 0, 0) (no-returns)."""
    n_cropped: int
    """Finite points outside the crop."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """``voxelize``, ``maps`` (kernel maps and conv plans), ``forward`` (the rest of the network), ``slice``."""

    @property
    def classified(self) -> np.ndarray:
        """Bool ``(N,)``: which points have a probability."""
        return ~np.isnan(self.probabilities)

    @property
    def labels(self) -> np.ndarray:
        """uint32 ``(N,)`` in the SemanticKITTI ``.label`` layout: 1 traversable, 0 not, 0xFFFF not classified."""
        out = np.full(self.probabilities.shape[0], UNCLASSIFIED, dtype=np.uint32)
        ok = self.classified
        out[ok] = (self.probabilities[ok] >= self.threshold).astype(np.uint32)
        return out


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def as_transform(transform: Any) -> np.ndarray:
    """A 4x4 float64 rigid transform from a 4x4 array or ``(x, y, z, roll, pitch, yaw)``.

    Raises ``ValueError`` for any other shape, non-finite values or a 4x4 whose last row is not
    ``0 0 0 1``.
    """
    t = np.asarray(transform, dtype=np.float64)
    if t.shape == (6,):
        m = np.eye(4)
        m[:3, :3] = _rotation(*t[3:])
        m[:3, 3] = t[:3]
        t = m
    if t.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix or (x, y, z, roll, pitch, yaw), got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("transform has non-finite entries")
    if not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"transform's last row must be 0 0 0 1, got {t[3].tolist()}")
    return t


@functools.cache
def _shipped_model() -> torch.nn.Module:
    from tenext.models import load_default

    return load_default()


def _check_points(points: Any) -> np.ndarray:
    a = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if a.ndim != 2 or a.shape[1] < 3:
        raise ValueError(f"points must have shape (N, 3) or (N, 4+), got {a.shape}")
    if a.dtype.kind != "f":
        raise ValueError(f"points must be a float array, got {a.dtype}")
    return a


def _network_probabilities(model: torch.nn.Module, xyz: np.ndarray, voxel_size: float,
                           device: torch.device, times: dict[str, float]) -> tuple[np.ndarray, int]:
    t0 = time.perf_counter()
    x = tenext.SparseTensor.from_points([xyz], voxel_size)
    t1 = time.perf_counter()
    if device.type != "cpu":
        x = x.replace(x.feats.to(device))
    maps0 = map_build_seconds()
    with torch.inference_mode():
        logits = model(x).feats[:, 0]
        if device.type == "cuda":
            torch.cuda.synchronize()
    t2 = time.perf_counter()
    maps = map_build_seconds() - maps0
    voxel_prob = torch.sigmoid(logits.float()).cpu().numpy()
    prob = voxel_prob[x.point_inverse]
    t3 = time.perf_counter()
    times.update(voxelize=1e3 * (t1 - t0), maps=1e3 * maps, forward=1e3 * (t2 - t1 - maps), slice=1e3 * (t3 - t2))
    return prob, len(x)


def predict_scan(
    points: Any,
    model: torch.nn.Module | Any | None = None,
    *,
    crop: Sequence[float] | None = None,
    threshold: float | None = None,
    transform: Any = None,
    voxel_size: float = 0.2,
    device: str | torch.device | None = None,
) -> PredictResult:
    """Classify one scan and report counts and per-stage times; `predict` is this without the report.

    Parameters
    ----------
    points
        ``(N, 3)`` or ``(N, 4+)`` float array (extra columns ignored), z-up in the sensor frame.
    model
        A network from `tenext.models` (``model.threshold`` is its decision threshold), an object with
        a ``predict(points) -> scores`` method (the geometric baseline), or None for the shipped weights.
    crop
        ``(min, max)`` horizontal range in metres; points outside get NaN. None: no crop.
    threshold
        Decision threshold for `PredictResult.labels`; None: the model's.
    transform
        Applied to the points first: a 4x4 matrix or ``(x, y, z, roll, pitch, yaw)``.
    voxel_size
        Voxel edge in metres (0.2 as trained).
    device
        Torch device for the network (default: where the model's parameters are).

    Raises
    ------
    ValueError
        Bad shape, dtype, crop or transform; `NoPointsError` when no point can be classified;
        ``OverflowError`` for coordinates beyond the voxel-key range.
    """
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    a = _check_points(points)
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number of metres, got {voxel_size}")
    n = a.shape[0]
    t = None if transform is None else as_transform(transform)
    if crop is not None:
        lo, hi = (float(v) for v in crop)
        if not (0 <= lo < hi) or not math.isfinite(hi):
            raise ValueError(f"crop must be 0 <= min < max < inf, got {lo} {hi}")
        crop = (lo, hi)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    bound = KEY_RANGE * voxel_size
    # One pass in the core: finite, not at the origin, transformed, in the crop, in key range.
    pts, keep, n_nonfinite, n_zero, n_cropped, n_far, first_far = _core.screen_points(
        np.ascontiguousarray(a), bound=bound, transform=None if t is None else t.tolist(), crop=crop)
    if n_far:
        p = a[first_far, :3].astype(np.float64)
        p = p if t is None else t[:3, :3] @ p + t[:3, 3]
        raise OverflowError(f"{n_far} points lie beyond +-{bound:.0f} m, the voxel-key range at {voxel_size} m voxels "
                            f"(first: row {first_far} = {p.tolist()}); crop them or check the units and the transform")
    if not len(pts):
        why = f"{n_nonfinite} non-finite, {n_zero} at (0,0,0), {n_cropped} outside the crop"
        raise NoPointsError(f"no point to classify among {n} ({why})" if n else "the scan is empty")
    times["prepare"] = 1e3 * (time.perf_counter() - t0)

    if model is None:
        model = _shipped_model()
    prob = np.full(n, np.nan, dtype=np.float32)
    all_kept = len(pts) == n
    if isinstance(model, torch.nn.Module):
        dev = torch.device(device) if device is not None else next(model.parameters()).device
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("device cuda was asked for but this torch has no CUDA device")
        model = model.to(dev).eval()
        prob_keep, n_voxels = _network_probabilities(model, pts, voxel_size, dev, times)
    else:
        scorer: Callable[[np.ndarray], np.ndarray] = model.predict
        t1 = time.perf_counter()
        prob_keep = np.asarray(scorer(pts), dtype=np.float32)
        times["forward"] = 1e3 * (time.perf_counter() - t1)
        n_voxels = int(np.unique(np.floor(pts / voxel_size).astype(np.int64), axis=0).shape[0])
    if all_kept:
        prob = prob_keep.astype(np.float32, copy=False)
    else:
        prob[keep] = prob_keep
    thr = float(threshold if threshold is not None else getattr(model, "threshold", 0.5))
    return PredictResult(prob, thr, n_voxels, n_nonfinite, n_zero, n_cropped, times)


def predict(
    points: Any,
    model: torch.nn.Module | Any | None = None,
    *,
    crop: Sequence[float] | None = None,
    threshold: float | None = None,
    transform: Any = None,
    voxel_size: float = 0.2,
    device: str | torch.device | None = None,
) -> np.ndarray:
    """One float32 traversability probability per input point (NaN where not classified).

    With ``threshold`` given, the values are decisions at that threshold instead: 1.0 traversable,
    0.0 not, NaN not classified. Arguments as in `predict_scan`.

    Examples
    --------
    >>> import numpy as np
    >>> from tenext.infer import predict
    >>> from tenext.models import GeometricBaseline
    >>> pts = np.random.default_rng(0).uniform(-10, 10, (2000, 3)).astype(np.float32)
    >>> predict(pts, GeometricBaseline()).shape
    (2000,)
    """
    result = predict_scan(points, model, crop=crop, threshold=threshold, transform=transform, voxel_size=voxel_size,
                          device=device)
    if threshold is None:
        return result.probabilities
    decisions = np.where(result.probabilities >= result.threshold, 1.0, 0.0).astype(np.float32)
    decisions[~result.classified] = np.nan
    return decisions
