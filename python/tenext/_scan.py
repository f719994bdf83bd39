"""A small, deterministic LiDAR-like scan for demos and smoke runs (not the training simulator)."""

from __future__ import annotations

import numpy as np


def demo_scan(n_beams: int = 64, n_columns: int = 2048, seed: int = 0) -> np.ndarray:
    """Ray-cast a spinning 64-beam sensor at 1.73 m over rolling ground and boxes: float32 ``(N, 4)``.

    Beams span +2 to -24.8 degrees; the columns are x, y, z, intensity.

    This is the stand-in main-job input until the procedural simulator lands: it has the density
    fall-off and ring structure of a real scan, so voxel counts and kernel-map sizes are realistic.
    """
    rng = np.random.default_rng(seed)
    elev = np.deg2rad(np.linspace(2.0, -24.8, n_beams))
    az = np.linspace(-np.pi, np.pi, n_columns, endpoint=False)
    el, a = np.meshgrid(elev, az, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)], axis=-1).reshape(-1, 3)
    origin = np.array([0.0, 0.0, 1.73])
    t_hit = np.full(d.shape[0], np.inf)
    # ground z = 0.15 sin(0.2 x) + 0.1 cos(0.15 y): march along the ray (cheap fixed-step search)
    down = d[:, 2] < -1e-3
    t = np.where(down, origin[2] / np.maximum(-d[:, 2], 1e-3), np.inf)
    for _ in range(4):
        p = origin + d * np.where(np.isfinite(t), t, 0.0)[:, None]
        g = 0.15 * np.sin(0.2 * p[:, 0]) + 0.1 * np.cos(0.15 * p[:, 1])
        t = np.where(down, (origin[2] - g) / np.maximum(-d[:, 2], 1e-3), np.inf)
    t_hit = np.minimum(t_hit, np.where(t < 80.0, t, np.inf))
    # axis-aligned boxes (cars, walls) and vertical poles
    boxes = rng.uniform([-40, -40, 0], [40, 40, 0], size=(25, 3))
    sizes = rng.uniform([1.5, 1.5, 1.0], [5.0, 2.5, 3.0], size=(25, 3))
    for c, s in zip(boxes, sizes, strict=True):
        lo, hi = c - s / 2 + [0, 0, s[2] / 2], c + s / 2 + [0, 0, s[2] / 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - origin) / d, (hi - origin) / d
        tn = np.nanmax(np.minimum(t1, t2), axis=1)
        tf = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tn <= tf) & (tn > 0.5)
        t_hit = np.where(hit, np.minimum(t_hit, tn), t_hit)
    ok = np.isfinite(t_hit)
    r = t_hit[ok] + rng.normal(0.0, 0.01, ok.sum())
    pts = origin + d[ok] * r[:, None]
    intensity = rng.uniform(0.0, 1.0, (pts.shape[0], 1))
    return np.hstack([pts, intensity]).astype(np.float32)
