"""Training-time augmentation (off by default, as released): yaw rotation, flips, scaling, jitter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Augment"]


@dataclass(frozen=True)
class Augment:
    """Random rigid / scale perturbations of a scan's x, y, z (z stays up).

    Args:
        yaw: rotate by a uniform angle in ``[-pi, pi)`` about z.
        flip: mirror x and / or y with probability 0.5 each.
        scale: scale by a factor uniform in ``[1 - scale, 1 + scale]`` (0 = off).
        jitter: add Gaussian noise with this standard deviation in metres (0 = off).
    """

    yaw: bool = False
    flip: bool = False
    scale: float = 0.0
    jitter: float = 0.0

    @property
    def enabled(self) -> bool:
        """Whether any perturbation is on."""
        return self.yaw or self.flip or self.scale > 0 or self.jitter > 0

    def __call__(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Return an augmented copy of ``points`` ``(N, 3+)`` (extra columns untouched)."""
        if not self.enabled:
            return points
        out = points.copy()
        xyz = out[:, :3].astype(np.float64)
        if self.yaw:
            a = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(a), np.sin(a)
            xyz[:, :2] = xyz[:, :2] @ np.array([[c, s], [-s, c]])
        if self.flip:
            if rng.random() < 0.5:
                xyz[:, 0] = -xyz[:, 0]
            if rng.random() < 0.5:
                xyz[:, 1] = -xyz[:, 1]
        if self.scale > 0:
            xyz *= rng.uniform(1 - self.scale, 1 + self.scale)
        if self.jitter > 0:
            xyz += rng.normal(0.0, self.jitter, xyz.shape)
        out[:, :3] = xyz
        return out
