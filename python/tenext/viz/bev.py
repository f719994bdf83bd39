"""A bird's-eye-view PNG of a classified scan: one pixel per 0.1 m cell, coloured by class.

Points are rasterised with NumPy instead of drawn one marker each (a 120k-point scan takes about
20 ms instead of seconds); within a cell the highest point wins, as seen from above. Matplotlib only
adds axes in metres, a legend and a title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tenext._atomic import atomic_path
from tenext.viz.colors import CLASS_COLORS, CLASS_NAMES, GT_NAMES

__all__ = ["bev_image", "write_bev_png"]


def bev_image(points: np.ndarray, classes: np.ndarray, extent: float, cell: float = 0.1) -> np.ndarray:
    """RGB uint8 image (rows = +y up) of ``[-extent, extent]^2`` metres; empty cells white."""
    n = int(np.ceil(2 * extent / cell))
    img = np.full((n, n, 3), 255, dtype=np.uint8)
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    ok = np.isfinite(xyz).all(axis=1)
    col = np.floor((xyz[ok, 0] + extent) / cell).astype(np.int64)
    row = np.floor((extent - xyz[ok, 1]) / cell).astype(np.int64)
    inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
    col, row, z, cls = col[inside], row[inside], xyz[ok, 2][inside], np.asarray(classes)[ok][inside]
    order = np.argsort(z, kind="stable")  # later (higher) points overwrite lower ones
    img[row[order], col[order]] = CLASS_COLORS[cls[order]]
    return img


def write_bev_png(path: str | Path, points: np.ndarray, classes: np.ndarray, title: str, *,
                  with_truth: bool = False, extent: float | None = None) -> Path:
    """Write the bird's-eye view of ``points`` coloured by ``classes`` as a PNG, atomically.

    ``extent`` (metres from the origin; default: the 98th percentile of the points' range, at
    least 10 m) bounds the square view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    xyz = np.asarray(points)[:, :3]
    ok = np.isfinite(xyz).all(axis=1)
    if extent is None:
        r = np.hypot(xyz[ok, 0], xyz[ok, 1])
        extent = max(10.0, float(np.percentile(r, 98)) if r.size else 10.0)
    img = bev_image(points, classes, extent)
    names = GT_NAMES if with_truth else CLASS_NAMES
    present = sorted(set(np.unique(np.asarray(classes)).tolist()))
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    ax.imshow(img, extent=(-extent, extent, -extent, extent), interpolation="nearest")
    ax.plot([0], [0], marker="^", color="black", markersize=8)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title)
    ax.legend(handles=[Patch(color=CLASS_COLORS[c] / 255, label=names[c]) for c in present], loc="upper right",
              fontsize=8, framealpha=0.9)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)
