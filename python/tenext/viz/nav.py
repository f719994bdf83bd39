"""The navigation picture: classes from above, the RRT tree, the planned path and the driven trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tenext._atomic import atomic_path
from tenext.viz.bev import bev_image
from tenext.viz.colors import CLASS_COLORS, NOT_TRAVERSABLE, TRAVERSABLE

__all__ = ["write_navigation_png"]


def write_navigation_png(path: str | Path, traversable_xyz: np.ndarray, obstacles_xy: np.ndarray, *,
                         tree_nodes: np.ndarray | None, tree_parents: np.ndarray | None, planned: np.ndarray,
                         driven: np.ndarray, start: tuple[float, float], goal: tuple[float, float], title: str) -> Path:
    """Write the bird's-eye navigation PNG atomically (extent: everything drawn, plus 3 m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Patch

    obstacles_xy = np.asarray(obstacles_xy).reshape(-1, 2)
    obst = np.column_stack([obstacles_xy, np.full(len(obstacles_xy), 1e3)])  # z high: drawn above the ground
    pts = np.vstack([np.asarray(traversable_xyz)[:, :3], obst])
    cls = np.concatenate([np.full(len(traversable_xyz), TRAVERSABLE), np.full(len(obst), NOT_TRAVERSABLE)]).astype(np.uint8)
    drawn = [np.asarray(a)[:, :2] for a in (planned, driven) if len(a)] + [np.array([start, goal])]
    centre = np.vstack(drawn).mean(axis=0)
    extent = float(np.max(np.abs(np.vstack(drawn) - centre))) + 3.0
    shifted = pts.copy()
    shifted[:, :2] -= centre
    img = bev_image(shifted, cls, extent)
    box = (centre[0] - extent, centre[0] + extent, centre[1] - extent, centre[1] + extent)
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    ax.imshow(img, extent=box, interpolation="nearest")
    if tree_nodes is not None and tree_parents is not None and len(tree_nodes) > 1:
        nodes, parents = np.asarray(tree_nodes), np.asarray(tree_parents)
        child = np.nonzero(parents >= 0)[0]
        segs = np.stack([nodes[parents[child], :2], nodes[child, :2]], axis=1)
        ax.add_collection(LineCollection(segs, colors=(0.45, 0.45, 0.45), linewidths=0.4, alpha=0.7))
    if len(planned):
        ax.plot(np.asarray(planned)[:, 0], np.asarray(planned)[:, 1], color=(0.1, 0.3, 0.8), lw=2, label="planned path")
    if len(driven):
        ax.plot(np.asarray(driven)[:, 0], np.asarray(driven)[:, 1], color="black", lw=1.5, ls="--", label="driven")
    ax.plot(*start, marker="o", color="green", markersize=9, label="start")
    ax.plot(*goal, marker="*", color="red", markersize=14, label="goal")
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(color=CLASS_COLORS[TRAVERSABLE] / 255, label="traversable"),
                Patch(color=CLASS_COLORS[NOT_TRAVERSABLE] / 255, label="obstacle")]
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title, xlim=box[:2], ylim=box[2:])
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)
