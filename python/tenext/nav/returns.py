"""Where a spinning LiDAR's rays fail to come back: low-return patches are hazards, not free ground.

Water (and glass, or very dark surfaces) swallows a large share of the rays that hit it, and what does
come back is flat and ground-like, so a classifier that sees only x, y, z calls it traversable. The
sensor still tells: on ordinary ground a ray is lost only now and then (a few per cent), whereas over
water half the rays of a patch are missing. This module rebuilds the range image of one revolution
(beam x column, from each point's direction in the sensor frame), estimates where every lost ray would
have landed from its returned neighbours on the same beam, and flags the rays of patches whose share of
lost rays is far above the sensor's drop-out rate. Both the returned points and the estimated landing
points of the lost rays in such a patch are hazards.

Uses only numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LowReturn", "low_return_hazards", "ray_index"]


@dataclass(frozen=True)
class LowReturn:
    """The low-return patches of one scan.

    Attributes
    ----------
    returned
        ``(N,)`` bool, the scan's points that lie in a low-return patch.
    lost_points
        ``(M, 3)`` sensor-frame points where the lost rays of those patches would have landed.
    """

    returned: np.ndarray
    lost_points: np.ndarray


def ray_index(points: np.ndarray, sensor: Any) -> tuple[np.ndarray, np.ndarray]:
    """(beam, column) of every sensor-frame point, from its elevation and azimuth."""
    x, y, z = (points[:, k].astype(np.float64) for k in range(3))
    el = np.degrees(np.arctan2(z, np.hypot(x, y)))
    span = sensor.fov_up - sensor.fov_down
    beam = np.rint((sensor.fov_up - el) / span * (sensor.beams - 1)).astype(np.int64)
    col = np.rint((np.arctan2(y, x) + math.pi) / (2 * math.pi) * sensor.columns).astype(np.int64) % sensor.columns
    return beam, col


def _box(a: np.ndarray, half_rows: int, half_cols: int) -> np.ndarray:
    """Sum over a (2 half_rows + 1) x (2 half_cols + 1) window; columns wrap around (a full revolution)."""
    out = np.zeros_like(a)
    for dc in range(-half_cols, half_cols + 1):
        out += np.roll(a, dc, axis=1)
    rows = np.zeros_like(out)
    for dr in range(-half_rows, half_rows + 1):
        lo, hi = max(0, dr), out.shape[0] + min(0, dr)
        rows[lo - dr:hi - dr] += out[lo:hi]
    return rows


def low_return_hazards(points: np.ndarray, sensor: Any, *, lost_share: float = 0.3, half_rows: int = 1,
                       half_cols: int = 4, max_gap: int = 3, range_margin: float = 3.0) -> LowReturn:
    """Flag the rays of patches where at least ``lost_share`` of the rays did not come back.

    Args:
        points: ``(N, 3+)`` one revolution in the sensor frame (x forward, z up), as `Scene.scan` returns it.
        sensor: the `tenext.data.synthetic.Sensor` (beams, fov_up, fov_down, columns, max_range).
        lost_share: share of lost rays in a window that marks a patch (ground loses ~``sensor.dropout``).
        half_rows, half_cols: the window is (2 half_rows + 1) beams by (2 half_cols + 1) columns.
        max_gap: a lost ray counts only when its beam returned within ``max_gap`` columns on both sides at
            similar ranges (then its landing point is interpolated); a ray that left for the sky or past
            the sensor's range does not count.
        range_margin: lost rays whose interpolated range is within this of ``sensor.max_range`` do not
            count (the ring at the range limit is ragged by itself).
    """
    pts = np.asarray(points)
    n = pts.shape[0]
    beams, cols = int(sensor.beams), int(sensor.columns)
    if n == 0:
        return LowReturn(np.zeros(0, dtype=bool), np.zeros((0, 3)))
    beam, col = ray_index(pts, sensor)
    inside = (beam >= 0) & (beam < beams)
    rng = np.full((beams, cols), np.nan)
    rng[beam[inside], col[inside]] = np.linalg.norm(pts[inside, :3].astype(np.float64), axis=1)
    # The nearest returned ray to the left and to the right on the same beam, within max_gap columns.
    left = np.full_like(rng, np.nan)
    right = np.full_like(rng, np.nan)
    left_k = np.zeros(rng.shape, dtype=np.int64)
    right_k = np.zeros(rng.shape, dtype=np.int64)
    for k in range(max_gap, 0, -1):  # nearer neighbours overwrite farther ones
        lv, rv = np.roll(rng, k, axis=1), np.roll(rng, -k, axis=1)
        ok_l, ok_r = np.isfinite(lv), np.isfinite(rv)
        left[ok_l], left_k[ok_l] = lv[ok_l], k
        right[ok_r], right_k[ok_r] = rv[ok_r], k
    lost = np.isnan(rng) & np.isfinite(left) & np.isfinite(right)
    lost &= np.abs(left - right) <= 0.1 * np.fmin(left, right) + 0.3
    est = np.where(lost, (left * right_k + right * left_k) / np.maximum(left_k + right_k, 1), np.nan)
    lost &= est < float(sensor.max_range) - range_margin
    expected = np.isfinite(rng) | lost
    n_lost = _box(lost.astype(np.float64), half_rows, half_cols)
    n_expected = _box(expected.astype(np.float64), half_rows, half_cols)
    window = (2 * half_rows + 1) * (2 * half_cols + 1)
    patch = (n_expected >= 0.5 * window) & (n_lost >= lost_share * np.maximum(n_expected, 1.0))
    returned = np.zeros(n, dtype=bool)
    returned[inside] = patch[beam[inside], col[inside]]
    b, c = np.nonzero(patch & lost)
    el = np.radians(sensor.fov_up - b * (sensor.fov_up - sensor.fov_down) / (beams - 1))
    az = -math.pi + 2 * math.pi * c / cols
    r = est[b, c]
    lost_points = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    return LowReturn(returned, lost_points)
