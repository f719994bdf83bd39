"""Procedural LiDAR simulator: labelled scans for tests, demos and pre-training (DESIGN.md section 5).

A `Scene` is a height field (0.1 m cells) with surface classes and terrain hazards, plus primitive
obstacles; a spinning multi-beam `Sensor` ray-casts it from a pose, with range noise and drop-outs.
Everything is deterministic given the seed. The scene is built so that height alone cannot solve it:

- slopes steeper than 25 degrees, steps higher than 0.25 m and ditches are non-traversable, while
  gentler slopes and lower steps are traversable;
- grass up to 0.4 m is traversable, while bushes and rocks of 0.3 to 0.8 m are not;
- tree canopy overhangs traversable ground;
- water (few, weak returns) is not traversable, puddles are.

``python -m tenext.data.synthetic --out DIR --seeds 0:20`` writes ``DIR/FFFFFF.bin`` (float32 x, y,
z, intensity) and ``DIR/FFFFFF.label`` (uint32 class ids, `CLASSES`), the same files as the real
datasets; the ``synthetic`` label map binarises them.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["CLASSES", "GENERATOR_VERSION", "Scene", "SceneParams", "Sensor", "TRAVERSABLE", "generate_scan", "write_scan"]

CLASSES: dict[int, str] = {
    0: "unlabeled", 1: "asphalt", 2: "dirt", 3: "grass", 4: "mud", 5: "puddle",
    10: "water", 11: "steep-slope", 12: "step", 13: "ditch",
    20: "trunk", 21: "canopy", 22: "bush", 23: "rock", 24: "log", 25: "wall", 26: "vehicle", 27: "person", 28: "pole",
}
TRAVERSABLE = frozenset({1, 2, 3, 4, 5})
"""Class ids a robot may drive on (mirrors ``tenext/data/labels/synthetic.yaml``)."""

CELL = 0.1  # height-field resolution, metres

GENERATOR_VERSION = 2
"""Bumped whenever a seed's scene or labels change (2: passable steps lost their steep-slope rim).

Caches of simulated scans (`tenext.train`'s ``synthetic_dir``) are keyed by it, so a scan written by
an older generator is never mistaken for the current one."""


@dataclass(frozen=True)
class SceneParams:
    """How a scene is drawn; every count is a mean, drawn per scene from the seed."""

    half_size: float = 40.0
    n_hills: int = 4
    n_steps: int = 6
    n_ditches: int = 8
    n_ponds: int = 5
    n_puddles: int = 6
    n_trees: int = 22
    n_bushes: int = 34
    n_rocks: int = 26
    n_logs: int = 6
    n_walls: int = 5
    n_vehicles: int = 5
    n_people: int = 6
    n_poles: int = 8
    clear_radius: float = 3.0
    """No obstacles within this distance of the origin (where the sensor starts)."""
    terrain_clear: tuple[float, float, float] = (8.0, 5.0, 4.0)
    """No hill centre, ditch, or pond / puddle centre within these distances of the origin.

    Smaller values (with a small ``clear_radius``) give the scans a robot takes as it drives among
    hazards, which a sensor that starts in the open never sees up close."""


@dataclass(frozen=True)
class Sensor:
    """A spinning multi-beam LiDAR (default: 64 beams, +2 to -24.8 degrees, 1024 columns).

    Args:
        beams: number of lasers.
        fov_up, fov_down: elevation of the top and bottom beams, degrees.
        columns: azimuth samples per revolution.
        height: sensor height above the ground under it, metres.
        max_range: returns beyond this are dropped, metres.
        range_noise: Gaussian range noise, metres.
        dropout: probability that a return is lost (water loses most of them).
    """

    beams: int = 64
    fov_up: float = 2.0
    fov_down: float = -24.8
    columns: int = 1024
    height: float = 1.73
    max_range: float = 60.0
    range_noise: float = 0.015
    dropout: float = 0.03


# ----------------------------------------------------------------------------- primitives
@dataclass
class _Objects:
    """Obstacle primitives in struct-of-arrays form (centres at ground level unless noted)."""

    ellipsoids: list[tuple[np.ndarray, np.ndarray, int]] = field(default_factory=list)  # centre, radii, class
    cylinders: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)  # x, y, r, z0, z1, cls
    boxes: list[tuple[np.ndarray, np.ndarray, float, int]] = field(default_factory=list)  # centre, half, yaw, cls


class Scene:
    """A procedurally generated outdoor scene, deterministic given ``seed``.

    Args:
        seed: the random seed.
        params: what to draw.
    """

    def __init__(self, seed: int, params: SceneParams | None = None) -> None:
        self.seed = int(seed)
        self.params = params or SceneParams()
        rng = np.random.default_rng(self.seed)
        p = self.params
        n = int(round(2 * p.half_size / CELL)) + 1
        self.n = n
        axis = np.linspace(-p.half_size, p.half_size, n)
        gx, gy = np.meshgrid(axis, axis, indexing="ij")
        self._draw_terrain(rng, gx, gy)
        self.objects = _Objects()
        self._draw_objects(rng)

    # -- terrain -----------------------------------------------------------------------------
    def _draw_terrain(self, rng: np.random.Generator, gx: np.ndarray, gy: np.ndarray) -> None:
        p = self.params
        h = np.zeros_like(gx)
        for _ in range(4):  # gentle rolling ground (slopes of a few degrees)
            k = rng.uniform(0.03, 0.12, 2)
            h += rng.uniform(0.1, 0.35) * np.sin(k[0] * gx + rng.uniform(0, 6.3)) * np.cos(k[1] * gy + rng.uniform(0, 6.3))
        hazard = np.zeros(gx.shape, dtype=np.uint8)
        for _ in range(rng.poisson(p.n_hills)):  # hills: gentle or steep flanks
            cx, cy = self._away_from_origin(rng, p.terrain_clear[0])
            height, width = rng.uniform(1.0, 4.0), rng.uniform(2.0, 7.0)
            h += height * np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2 * width**2))
        # steps: terrace edges along random lines, some passable (<= 0.25 m), some not
        step_edge = np.zeros(gx.shape, dtype=bool)
        low_rises = np.zeros_like(gx)  # the passable steps' share of h, left out of the slope test below
        for _ in range(rng.poisson(p.n_steps)):
            a = rng.uniform(0, np.pi)
            nx, ny = np.cos(a), np.sin(a)
            d0 = rng.uniform(4.0, 25.0) * rng.choice([-1, 1])
            along = gx * nx + gy * ny - d0
            rise = rng.choice([rng.uniform(0.08, 0.2), rng.uniform(0.3, 0.8)])
            lateral = np.abs(-gx * ny + gy * nx - rng.uniform(-10, 10))
            extent = lateral < rng.uniform(5.0, 15.0)
            terrace = np.where((along > 0) & extent, rise, 0.0)
            h += terrace
            if rise > 0.25:
                step_edge |= (np.abs(along) < 0.25) & extent
            else:
                low_rises += terrace
        # ditches: trenches along random segments
        ditch = np.zeros(gx.shape, dtype=bool)
        for _ in range(rng.poisson(p.n_ditches)):
            x0, y0 = self._away_from_origin(rng, p.terrain_clear[1])
            a = rng.uniform(0, np.pi)
            length, width, depth = rng.uniform(8, 25), rng.uniform(0.8, 2.2), rng.uniform(0.4, 1.0)
            u = (gx - x0) * np.cos(a) + (gy - y0) * np.sin(a)
            v = -(gx - x0) * np.sin(a) + (gy - y0) * np.cos(a)
            inside = (np.abs(u) < length / 2) & (np.abs(v) < width / 2)
            h -= np.where(inside, depth * np.sqrt(np.clip(np.cos(np.pi * v / width), 0.0, 1.0)), 0.0)
            ditch |= inside
        # surface classes: a coarse random Voronoi over asphalt / dirt / grass / mud
        surf = np.full(gx.shape, 2, dtype=np.uint8)
        sites = rng.uniform(-p.half_size, p.half_size, (24, 2))
        kinds = rng.choice([1, 2, 3, 3, 4], size=24)
        best = np.full(gx.shape, np.inf)
        for (sx, sy), kind in zip(sites, kinds, strict=True):
            d = (gx - sx) ** 2 + (gy - sy) ** 2
            surf = np.where(d < best, kind, surf)
            best = np.minimum(best, d)
        # water ponds (non-traversable, flat, weak returns) and puddles (traversable)
        water = np.zeros(gx.shape, dtype=bool)
        for count, cls, rmin, rmax in ((p.n_ponds, 10, 2.5, 6.0), (p.n_puddles, 5, 0.4, 1.2)):
            for _ in range(rng.poisson(count)):
                cx, cy = self._away_from_origin(rng, p.terrain_clear[2])
                r = rng.uniform(rmin, rmax)
                inside = (gx - cx) ** 2 + (gy - cy) ** 2 < r**2
                level = float(np.median(h[inside])) if inside.any() else 0.0
                h = np.where(inside, np.minimum(h, level) if cls == 10 else h, h)
                if cls == 10:
                    h = np.where(inside, level, h)
                    water |= inside
                surf = np.where(inside, cls, surf)
        # Slope of the terrain without the passable steps: a 0.08-0.2 m step rises within one cell, which
        # the gradient would otherwise call a 45-degree face and label steep, contradicting "lower steps
        # are traversable" (a robot drives over them; the closed-loop benchmark counted them as hits).
        gy_, gx_ = np.gradient(h - low_rises, CELL)
        slope = np.degrees(np.arctan(np.hypot(gx_, gy_)))
        hazard[slope > 25.0] = 11
        hazard[step_edge] = 12
        hazard[ditch] = 13
        hazard[water] = 0  # water keeps its own class
        self.height = h.astype(np.float32)
        self.surface = np.where(hazard > 0, hazard, surf).astype(np.uint8)
        # grass blades: up to 0.4 m on grass cells
        self.grass = np.where(self.surface == 3, rng.uniform(0.15, 0.4, gx.shape), 0.0).astype(np.float32)

    def _away_from_origin(self, rng: np.random.Generator, min_dist: float) -> tuple[float, float]:
        """A random spot at least ``min_dist`` from the origin, a little denser near it than uniform."""
        lim = self.params.half_size - 2.0
        r = min_dist + (lim - min_dist) * rng.uniform() ** 0.75
        a = rng.uniform(-np.pi, np.pi)
        return float(np.clip(r * np.cos(a), -lim, lim)), float(np.clip(r * np.sin(a), -lim, lim))

    def ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height at (x, y), nearest cell (outside the scene: the border value)."""
        i, j = self._cell(x, y)
        return self.height[i, j]

    def _cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hs = self.params.half_size
        i = np.clip(np.rint((np.asarray(x) + hs) / CELL).astype(np.int64), 0, self.n - 1)
        j = np.clip(np.rint((np.asarray(y) + hs) / CELL).astype(np.int64), 0, self.n - 1)
        return i, j

    # -- obstacles ---------------------------------------------------------------------------
    def _draw_objects(self, rng: np.random.Generator) -> None:
        p, o = self.params, self.objects

        def spot() -> tuple[float, float, float]:
            x, y = self._away_from_origin(rng, p.clear_radius)
            return x, y, float(self.ground(np.array(x), np.array(y)))

        for _ in range(rng.poisson(p.n_trees)):
            x, y, z = spot()
            r, trunk = rng.uniform(0.12, 0.3), rng.uniform(1.8, 3.0)
            o.cylinders.append((x, y, r, z - 0.2, z + trunk + 0.5, 20))
            radii = np.array([rng.uniform(1.5, 3.0), rng.uniform(1.5, 3.0), rng.uniform(1.0, 2.0)])
            o.ellipsoids.append((np.array([x, y, z + trunk + radii[2]]), radii, 21))
        for count, cls, hmin, hmax in ((p.n_bushes, 22, 0.3, 0.8), (p.n_rocks, 23, 0.3, 0.8)):
            for _ in range(rng.poisson(count)):
                x, y, z = spot()
                hh = rng.uniform(hmin, hmax)
                radii = np.array([rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9), hh])
                o.ellipsoids.append((np.array([x, y, z]), radii, cls))  # lower half buried
        for _ in range(rng.poisson(p.n_logs)):
            x, y, z = spot()
            r = rng.uniform(0.15, 0.3)
            o.boxes.append((np.array([x, y, z + r]), np.array([rng.uniform(1.0, 3.0), r, r]), rng.uniform(0, np.pi), 24))
        for _ in range(rng.poisson(p.n_walls)):
            x, y, z = spot()
            hh = rng.uniform(1.0, 2.5)
            o.boxes.append((np.array([x, y, z + hh / 2]), np.array([rng.uniform(2, 6), 0.15, hh / 2]),
                            rng.uniform(0, np.pi), 25))
        for _ in range(rng.poisson(p.n_vehicles)):
            x, y, z = spot()
            o.boxes.append((np.array([x, y, z + 0.8]), np.array([2.2, 0.9, 0.75]), rng.uniform(0, np.pi), 26))
        for _ in range(rng.poisson(p.n_people)):
            x, y, z = spot()
            o.cylinders.append((x, y, 0.25, z - 0.1, z + rng.uniform(1.5, 1.9), 27))
        for _ in range(rng.poisson(p.n_poles)):
            x, y, z = spot()
            o.cylinders.append((x, y, rng.uniform(0.05, 0.12), z - 0.1, z + rng.uniform(2.5, 5.0), 28))

    def obstacle_footprints(self) -> list[tuple[float, float, float]]:
        """(x, y, radius) discs that cover every obstacle's footprint (for planners and tests)."""
        out = [(x, y, r) for x, y, r, _, _, _ in self.objects.cylinders]
        out += [(float(c[0]), float(c[1]), float(max(rad[0], rad[1]))) for c, rad, cls in self.objects.ellipsoids
                if cls != 21]
        out += [(float(c[0]), float(c[1]), float(np.hypot(hf[0], hf[1]))) for c, hf, _, _ in self.objects.boxes]
        return out

    def footprint_points(self, spacing: float = CELL) -> np.ndarray:
        """Points (x, y) ``spacing`` apart filling every obstacle's exact footprint (tree canopy excluded).

        Cylinders are discs, ellipsoids axis-aligned ellipses, boxes rotated rectangles: unlike the
        bounding discs of `obstacle_footprints`, a 12 m wall covers a 12 x 0.3 m strip, not a 6 m disc.
        """
        out: list[np.ndarray] = [np.zeros((0, 2))]

        def fill(hx: float, hy: float) -> np.ndarray:
            """A grid at most ``spacing`` apart over [-hx, hx] x [-hy, hy], edges included."""
            u = np.linspace(-hx, hx, max(2, int(np.ceil(2 * hx / spacing)) + 1))
            v = np.linspace(-hy, hy, max(2, int(np.ceil(2 * hy / spacing)) + 1))
            gu, gv = np.meshgrid(u, v, indexing="ij")
            return np.column_stack([gu.ravel(), gv.ravel()])

        def outline(ax: float, by: float) -> np.ndarray:
            """Points at most ``spacing`` apart on the ellipse with semi-axes ax, by."""
            t = np.linspace(0, 2 * np.pi, max(8, int(np.ceil(2 * np.pi * max(ax, by) / spacing))), endpoint=False)
            return np.column_stack([ax * np.cos(t), by * np.sin(t)])

        o = self.objects
        for x, y, r, _, _, _ in o.cylinders:
            g = fill(r, r)
            out.append(np.vstack([g[np.hypot(g[:, 0], g[:, 1]) <= r + 1e-9], outline(r, r)]) + [x, y])
        for c, rad, cls in o.ellipsoids:
            if cls == 21:
                continue
            g = fill(rad[0], rad[1])
            inside = g[(g[:, 0] / rad[0]) ** 2 + (g[:, 1] / rad[1]) ** 2 <= 1 + 1e-9]
            out.append(np.vstack([inside, outline(rad[0], rad[1])]) + c[:2])
        for c, half, yaw, _ in o.boxes:
            g = fill(half[0], half[1])
            cy_, sy_ = np.cos(yaw), np.sin(yaw)  # box frame -> world (the inverse of `_cast_objects`' rotation)
            out.append(np.column_stack([cy_ * g[:, 0] - sy_ * g[:, 1], sy_ * g[:, 0] + cy_ * g[:, 1]]) + c[:2])
        return np.vstack(out)

    # -- ray casting -------------------------------------------------------------------------
    def cast(self, origin: np.ndarray, dirs: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """First hit of each ray: range (inf where none) and class id."""
        t_best = np.full(dirs.shape[0], np.inf)
        cls = np.zeros(dirs.shape[0], dtype=np.uint32)
        t_g, c_g = self._cast_ground(origin, dirs, max_range)
        better = t_g < t_best
        t_best[better], cls[better] = t_g[better], c_g[better]
        for t, c in self._cast_objects(origin, dirs):
            better = t < t_best
            t_best[better], cls[better] = t[better], c
        return t_best, cls

    def _cast_ground(self, origin: np.ndarray, dirs: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """March each ray over the height field (plus grass layer), then refine by bisection."""
        n = dirs.shape[0]
        top = self.height + self.grass
        t_prev = np.zeros(n)
        hit_t = np.full(n, np.inf)
        active = np.arange(n)
        t = np.full(n, 0.3)
        while active.size:
            ta = t[active]
            p = origin + dirs[active] * ta[:, None]
            i, j = self._cell(p[:, 0], p[:, 1])
            below = p[:, 2] <= top[i, j]
            done = below | (ta > max_range)
            # refine the crossing between the previous and this sample
            if below.any():
                lo, hi = t_prev[active[below]], ta[below]
                d = dirs[active[below]]
                for _ in range(7):
                    mid = 0.5 * (lo + hi)
                    q = origin + d * mid[:, None]
                    qi, qj = self._cell(q[:, 0], q[:, 1])
                    under = q[:, 2] <= top[qi, qj]
                    hi, lo = np.where(under, mid, hi), np.where(under, lo, mid)
                hit_t[active[below]] = hi
            t_prev[active] = ta
            t[active] = ta + 0.05 + 0.015 * ta  # finer steps near the sensor
            active = active[~done]
        cls = np.zeros(n, dtype=np.uint32)
        ok = np.isfinite(hit_t)
        q = origin + dirs[ok] * hit_t[ok, None]
        qi, qj = self._cell(q[:, 0], q[:, 1])
        cls[ok] = self.surface[qi, qj]
        return hit_t, cls

    def _cast_objects(self, origin: np.ndarray, dirs: np.ndarray):  # noqa: ANN202 - generator of (t, cls)
        o = self.objects
        for centre, radii, c in o.ellipsoids:
            oc = (origin - centre) / radii
            dd = dirs / radii
            a = np.einsum("ij,ij->i", dd, dd)
            b = 2 * dd @ oc
            cc = oc @ oc - 1.0
            disc = b * b - 4 * a * cc
            t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
            yield np.where(t > 0.1, t, np.inf), c
        for x, y, r, z0, z1, c in o.cylinders:
            ox, oy = origin[0] - x, origin[1] - y
            a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
            b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
            cc = ox * ox + oy * oy - r * r
            disc = b * b - 4 * a * cc
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
            z = origin[2] + t * dirs[:, 2]
            yield np.where((t > 0.1) & (z >= z0) & (z <= z1), t, np.inf), c
        for centre, half, yaw, c in o.boxes:
            cy_, sy_ = np.cos(yaw), np.sin(yaw)
            rot = np.array([[cy_, sy_, 0], [-sy_, cy_, 0], [0, 0, 1]])
            lo_ = rot @ (origin - centre)
            dl = dirs @ rot.T
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (-half - lo_) / dl, (half - lo_) / dl
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            yield np.where((tn <= tf) & (tn > 0.1), tn, np.inf), c

    def scan(self, sensor: Sensor | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
             seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ray-cast one revolution from ``pose`` (x, y, yaw) in the sensor frame (z up, origin at the sensor).

        Returns
        -------
        points
            float32 ``(N, 4)`` x, y, z, intensity in the sensor frame.
        labels
            uint32 ``(N,)`` class ids.
        """
        s = sensor or Sensor()
        rng = np.random.default_rng(self.seed * 7919 + (0 if seed is None else seed + 1))
        x0, y0, yaw = pose
        origin = np.array([x0, y0, float(self.ground(np.array(x0), np.array(y0))) + s.height])
        el = np.deg2rad(np.linspace(s.fov_up, s.fov_down, s.beams))
        az = np.linspace(-np.pi, np.pi, s.columns, endpoint=False) + yaw
        e, a = np.meshgrid(el, az, indexing="ij")
        dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
        t, cls = self.cast(origin, dirs, s.max_range)
        keep = np.isfinite(t) & (t <= s.max_range)
        drop_p = np.where(cls == 10, 0.5, s.dropout)  # water returns fewer and weaker
        keep &= rng.random(t.shape[0]) >= drop_p
        r = t[keep] + rng.normal(0.0, s.range_noise, int(keep.sum()))
        world = origin + dirs[keep] * r[:, None]
        c, sn = np.cos(-yaw), np.sin(-yaw)
        rel = world - origin
        local = np.column_stack([c * rel[:, 0] - sn * rel[:, 1], sn * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
        intensity = np.where(cls[keep] == 10, 0.02, rng.uniform(0.1, 0.9, int(keep.sum())))
        pts = np.column_stack([local, intensity]).astype(np.float32)
        return pts, cls[keep].astype(np.uint32)


def generate_scan(seed: int, sensor: Sensor | None = None, params: SceneParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One labelled scan of the scene of ``seed`` from its origin: ``(points (N, 4), class ids (N,))``."""
    return Scene(seed, params).scan(sensor)


def write_scan(out_dir: str | Path, seed: int, sensor: Sensor | None = None, params: SceneParams | None = None) -> Path:
    """Write ``out_dir/{seed:06d}.bin`` and ``.label`` atomically (temp file + rename); return the ``.bin``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pts, cls = generate_scan(seed, sensor, params)
    target = out / f"{seed:06d}.bin"
    for path, arr in ((target.with_suffix(".label"), cls.astype("<u4")), (target, pts.astype("<f4"))):
        fd, tmp = tempfile.mkstemp(dir=out, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(arr.tobytes())
        os.replace(tmp, path)
    return target


def _parse_seeds(text: str) -> range:
    if ":" in text:
        a, b = text.split(":", 1)
        return range(int(a), int(b))
    return range(int(text), int(text) + 1)


def main(argv: list[str] | None = None) -> int:
    """Write simulated scans: ``python -m tenext.data.synthetic --out DIR --seeds 0:20``."""
    ap = argparse.ArgumentParser(prog="python -m tenext.data.synthetic", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seeds", default="0:10", help="a seed or a half-open range A:B")
    ap.add_argument("--columns", type=int, default=1024)
    args = ap.parse_args(argv)
    seeds = _parse_seeds(args.seeds)
    sensor = Sensor(columns=args.columns)
    for k, seed in enumerate(seeds, 1):
        path = write_scan(args.out, seed, sensor)
        print(f"[{k}/{len(seeds)}] {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
