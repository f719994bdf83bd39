"""Drop-offs the sensor cannot see: the ground just past a crest whose far side falls away is a hazard.

A spinning LiDAR sees a ditch's near wall, a terrace edge from above, or a hill's steep far flank only
when it is almost on top of them: the rays graze the crest and land well beyond, lower down, and the
first metre past the crest stays dark. The support rule (DESIGN.md section 7: ground within 0.5 m of a
traversable return) bridges that dark strip, so a planner would drive over the edge. The scan itself
tells where this happens: along one column of the range image, two neighbouring beams land much
farther apart than level ground would put them, and the far one lands lower. This module flags the
first ``edge`` metres past such a crest as hazard points. A closer look that sees the strip as ground
drops them again (`TraversabilityMap.revise_cell`); at about 4 m the lowest beams look down at 20-25
degrees, so only descents steeper than that stay hidden, and flagged, until the robot turns away.

Uses numpy and the Rust k-d tree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tenext import _core
from tenext.nav.returns import ray_index

__all__ = ["shadow_hazards"]


def _rolling(a: np.ndarray, half: int, op: Any) -> np.ndarray:
    """``op`` (np.fmin / np.fmax: NaN-aware) over ``half`` columns either side; columns wrap (a full revolution)."""
    out = a.copy()
    for k in range(1, half + 1):
        out = op(op(out, np.roll(a, k, axis=1)), np.roll(a, -k, axis=1))
    return out


def shadow_hazards(points: np.ndarray, sensor: Any, *, min_drop: float = 0.25, stretch: float = 2.0, min_gap: float = 0.3,
                   edge: float = 0.6, spacing: float = 0.1, max_skip: int = 2, max_range: float = 20.0,
                   window: int = 2, seen: float = 0.0) -> np.ndarray:
    """Sensor-frame hazard points ``(M, 3)`` in the dark strips just past crests that fall away.

    Args:
        points: ``(N, 3+)`` one revolution in the sensor frame (x forward, z up), as `Scene.scan` returns it.
        sensor: the `tenext.data.synthetic.Sensor` (beams, fov_up, fov_down, columns).
        min_drop: the far return must lie at least this much lower than the near one (metres; a step
            lower than this is passable).
        stretch, min_gap: the gap between the two returns must exceed ``stretch`` times the gap level
            ground at the near return's height would leave, plus ``min_gap`` metres. Relative, because
            far away the rings are metres apart and a gentle descent stretches them a little too.
        edge: length of the flagged strip past the near return (metres; the support rule bridges 0.5 m).
        spacing: distance between the flagged points along the ray (metres).
        max_skip: neighbouring beams may be this many rows apart (lost rays in between).
        window: the drop is the lowest near return minus the highest far return over this many
            columns either side (NaN-aware), so a crest must fall away along a stretch of the edge,
            not between one tall grass blade and one short one.
        max_range: only near returns closer than this (metres) start a strip: farther out the rings
            are metres apart, a gentle descent stretches them as much, and the robot looks again
            on its way.
        seen: a flagged point with a return of the same scan this close to it (in xy) is not dark:
            another beam or column landed there (a strip drawn along one column crosses ground
            that its neighbours see). Only returns beyond the strip's crest count: the crest
            line's own returns leave its strip in place. 0 (the default) turns this off: on a
            slope falling away past a crest those returns are the slope's own, a classifier may
            call them traversable, and the strip was what kept the robot off the slope.
    """
    pts = np.asarray(points)
    beams, cols = int(sensor.beams), int(sensor.columns)
    if pts.shape[0] == 0:
        return np.zeros((0, 3))
    beam, col = ray_index(pts, sensor)
    inside = (beam >= 0) & (beam < beams)
    xyz = pts[inside, :3].astype(np.float64)
    dist = np.full((beams, cols), np.nan)
    height = np.full((beams, cols), np.nan)
    azimuth = np.full((beams, cols), np.nan)
    dist[beam[inside], col[inside]] = np.hypot(xyz[:, 0], xyz[:, 1])
    height[beam[inside], col[inside]] = xyz[:, 2]
    azimuth[beam[inside], col[inside]] = np.arctan2(xyz[:, 1], xyz[:, 0])
    elevation = np.radians(sensor.fov_up - np.arange(beams) * (sensor.fov_up - sensor.fov_down) / (beams - 1))
    # Row b is the near return; its far neighbour is the nearest returned beam above it (row b - k).
    rows, columns = np.arange(beams)[:, None], np.arange(cols)[None, :]
    far_row = np.full((beams, cols), -1)
    for k in range(max_skip, 0, -1):  # nearer rows overwrite farther ones
        above = np.maximum(rows - k, 0)
        far_row = np.where((rows >= k) & np.isfinite(dist[above, columns]), rows - k, far_row)
    has_far, row = far_row >= 0, np.maximum(far_row, 0)
    far_d = np.where(has_far, dist[row, columns], np.nan)
    far_z = np.where(has_far, height[row, columns], np.nan)
    far_e = np.where(has_far, elevation[row], np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        level = -height / np.tan(-far_e)  # where level ground at the near return's height meets the far beam
        drop = _rolling(height, window, np.fmin) - _rolling(far_z, window, np.fmax)
        dark = (np.isfinite(dist) & (dist < max_range) & np.isfinite(far_d) & (height < 0) & (far_e < 0)
                & (drop >= min_drop) & (far_d - dist > stretch * (level - dist) + min_gap))
    b, c = np.nonzero(dark)
    if b.size == 0:
        return np.zeros((0, 3))
    d0, z0, az, d1 = dist[b, c], height[b, c], azimuth[b, c], far_d[b, c]
    steps = np.arange(1, int(math.floor(edge / spacing)) + 1) * spacing
    r = d0[:, None] + steps[None, :]
    keep = r < d1[:, None] - spacing
    ray = np.nonzero(keep)[0]
    r = r[keep]
    flagged = np.column_stack([r * np.cos(az[ray]), r * np.sin(az[ray]), z0[ray]])
    if seen > 0 and flagged.shape[0]:
        # Returns past the flagged point's own crest (farther than its crest by half a spacing):
        # the crest line's own returns, this column's and its neighbours', never clear the strip.
        k = min(8, xyz.shape[0])
        idx, d = _core.KdTree(np.ascontiguousarray(xyz[:, :2])).knn(np.ascontiguousarray(flagged[:, :2]), k)
        beyond = np.hypot(xyz[idx, 0], xyz[idx, 1]) > d0[ray][:, None] + 0.5 * spacing
        flagged = flagged[~np.any((d < seen) & beyond, axis=1)]
    return flagged
