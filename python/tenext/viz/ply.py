"""A coloured point cloud as binary PLY (opens in CloudCompare, MeshLab, Open3D, Blender)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tenext._atomic import atomic_path
from tenext.viz.colors import CLASS_COLORS

__all__ = ["write_colored_ply"]


def write_colored_ply(path: str | Path, points: np.ndarray, classes: np.ndarray, probabilities: np.ndarray) -> Path:
    """Write x, y, z (float32), red, green, blue (uint8) and the probability per point, atomically.

    Non-finite points are left out (viewers choke on NaN vertices); the probability property keeps
    NaN for points that are finite but were not classified (cropped, or (0, 0, 0)).
    """
    from plyfile import PlyData, PlyElement

    xyz = np.asarray(points)[:, :3]
    keep = np.isfinite(xyz).all(axis=1)
    rgb = CLASS_COLORS[np.asarray(classes)[keep]]
    vertex = np.empty(int(keep.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                              ("blue", "u1"), ("probability", "<f4")])
    for j, name in enumerate("xyz"):
        vertex[name] = xyz[keep, j]
    vertex["red"], vertex["green"], vertex["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    vertex["probability"] = np.asarray(probabilities)[keep]
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(vertex, "vertex")], byte_order="<").write(str(tmp))
    return Path(path)
