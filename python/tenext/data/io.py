"""Readers for KITTI-style scan files, with one-line errors that name the file and the problem."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["ScanFileError", "read_kitti_bin", "read_label"]


class ScanFileError(ValueError):
    """A scan or label file is missing, truncated or malformed (the message names the file)."""


def read_kitti_bin(path: str | Path, *, drop_zeros: bool = False) -> np.ndarray:
    """Read a KITTI ``.bin``: float32 ``(N, 4)`` x, y, z, intensity.

    Parameters
    ----------
    path
        The file.
    drop_zeros
        Drop exact (0, 0, 0) no-return points (RELLIS-3D's Ouster scans have ~40% of them).
        Note that this changes the row count relative to the ``.label`` file; use `read_scan`
        to drop them consistently from both.
    """
    p = Path(path)
    if not p.is_file():
        raise ScanFileError(f"{p}: no such file")
    size = p.stat().st_size
    if size == 0:
        raise ScanFileError(f"{p}: empty file")
    if size % 16:
        raise ScanFileError(f"{p}: size {size} B is not a multiple of 16 B (float32 x, y, z, intensity): truncated?")
    pts = np.fromfile(p, dtype="<f4").reshape(-1, 4)
    if drop_zeros:
        pts = pts[np.any(pts[:, :3] != 0.0, axis=1)]
    return pts


def read_label(path: str | Path, n_points: int | None = None) -> np.ndarray:
    """Read a SemanticKITTI-layout ``.label``: uint32 per point; the low 16 bits are the class id."""
    p = Path(path)
    if not p.is_file():
        raise ScanFileError(f"{p}: no such file")
    size = p.stat().st_size
    if size % 4:
        raise ScanFileError(f"{p}: size {size} B is not a multiple of 4 B (uint32 per point): truncated?")
    labels = np.fromfile(p, dtype="<u4")
    if n_points is not None and labels.shape[0] != n_points:
        raise ScanFileError(f"{p}: {labels.shape[0]} labels for {n_points} points")
    return labels
