"""A classic, non-learned traversability baseline: height above a ground estimate and its slope.

Every report puts this beside the network. Points are binned into 0.5 m cells; a cell's ground is
its lowest return unless that lies well above the lowest ground in the surrounding 2.5 m (the roof
of a car, the top of a wall), in which case the surrounding ground is used. A point is traversable
when it sits less than ``max_height`` above its ground and the ground slopes less than
``max_slope_deg``; the returned score is a smooth version of that rule, so PR curves make sense.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["GeometricBaseline"]


def _window_min(grid: np.ndarray, size: int) -> np.ndarray:
    pad = size // 2
    padded = np.pad(grid, pad, mode="edge")
    return sliding_window_view(padded, (size, size)).min(axis=(-1, -2))


@dataclass(frozen=True)
class GeometricBaseline:
    """Height / slope rule over a per-cell ground estimate.

    Args:
        cell: ground-grid cell size, metres.
        window: cells per side of the neighbourhood that vetoes raised "ground".
        max_height: largest height above ground that is still traversable, metres.
        max_slope_deg: steepest traversable ground slope, degrees.
        raised: a cell's lowest return counts as ground only within this of the neighbourhood's.
    """

    cell: float = 0.5
    window: int = 5
    max_height: float = 0.25
    max_slope_deg: float = 25.0
    raised: float = 0.6

    def predict(self, points: np.ndarray) -> np.ndarray:
        """Traversability score in [0, 1] for every point of an ``(N, 3+)`` scan (NaN for non-finite points)."""
        xyz = np.asarray(points, dtype=np.float64)[:, :3]
        out = np.full(xyz.shape[0], np.nan, dtype=np.float32)
        ok = np.isfinite(xyz).all(axis=1)
        if not ok.any():
            return out
        p = xyz[ok]
        ij = np.floor(p[:, :2] / self.cell).astype(np.int64)
        lo = ij.min(axis=0)
        ij -= lo
        shape = tuple(ij.max(axis=0) + 1)
        flat = ij[:, 0] * shape[1] + ij[:, 1]
        cellmin = np.full(shape[0] * shape[1], np.inf)
        np.minimum.at(cellmin, flat, p[:, 2])
        cellmin = cellmin.reshape(shape)
        ref = _window_min(cellmin, self.window)
        with np.errstate(invalid="ignore"):  # empty cells are inf - inf
            ground = np.where(cellmin - ref < self.raised, cellmin, ref)
        filled = np.where(np.isfinite(ground), ground, np.nan)
        # fill empty cells from their neighbourhood so gradients exist at the edges of returns
        nb = _window_min(np.where(np.isfinite(filled), filled, np.inf), 3)
        filled = np.where(np.isfinite(filled), filled, np.where(np.isfinite(nb), nb, 0.0))
        gx, gy = np.gradient(filled, self.cell)
        slope = np.degrees(np.arctan(np.hypot(gx, gy))).reshape(-1)
        height = p[:, 2] - ground.reshape(-1)[flat]
        s_height = 1.0 / (1.0 + np.exp((height - self.max_height) / 0.04))
        s_slope = 1.0 / (1.0 + np.exp((slope[flat] - self.max_slope_deg) / 3.0))
        out[ok] = (s_height * s_slope).astype(np.float32)
        return out
