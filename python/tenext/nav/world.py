"""What the planner sees: obstacle points and supporting ground points from classified scans (DESIGN.md section 7).

Obstacles are the non-traversable points projected to xy (optionally only those within a height band
above the local ground); support comes from the traversable points. Scans taken at different poses
are merged in the world frame, so space the robot has seen stays known after it drives on.
Unknown space (no support) is never free. With ``hazard_cell`` the planner also avoids the cells
nearer to a non-traversable point than to any traversable one (within the support radius), so it
cannot slip between the sparse returns of a hazard seen from afar. With ``revise_cell`` a closer
look overrules a farther one: obstacle points in a cell that a later scan sees from nearer, and finds
traversable only, are dropped (the classifier is more often wrong far away, and a map that never
forgets a far misclassified point can wall off a goal). Uses only numpy and the Rust core: no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tenext import _core

__all__ = ["DRIVING_THRESHOLD", "TraversabilityMap", "driving_threshold", "to_world"]

DRIVING_THRESHOLD = 0.7
"""The traversability a network's point needs before the robot drives on it.

A checkpoint's own threshold maximises point F1, which weighs a missed obstacle and a false one
alike; driving does not. On 48 simulated scans taken 2-7 m from bushes, rocks and logs, raising the
shipped weights' 0.51 to 0.7 finds 81-91% of the hazard points within 12 m instead of 74-86%, and
calls 6.3% of the traversable ones obstacles instead of 4.0%. In the 100-task closed loop it cut
collisions from 25 (session 5, the checkpoint's threshold) to 18 and reached 45 of 64 goals
instead of 44.
"""


def driving_threshold(checkpoint_threshold: float) -> float:
    """The threshold to drive with: the network's validation threshold, never below `DRIVING_THRESHOLD`."""
    return max(float(checkpoint_threshold), DRIVING_THRESHOLD)


def to_world(points_local: np.ndarray, pose: tuple[float, float, float], sensor_z: float) -> np.ndarray:
    """Sensor-frame points (x forward, z up, origin at the sensor) to the world frame of a pose (x, y, yaw)."""
    x0, y0, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points_local, dtype=np.float64)[:, :3]
    return np.column_stack([x0 + c * p[:, 0] - s * p[:, 1], y0 + s * p[:, 0] + c * p[:, 1], sensor_z + p[:, 2]])


@dataclass
class TraversabilityMap:
    """Accumulated classified points in the world frame, with the Rust structures the planner queries.

    Args:
        threshold: probability at or above which a point is traversable.
        height_band: ``(zmin, zmax)`` metres above the local ground; non-traversable points outside
            it (overhanging canopy, say) are not obstacles. None: every non-traversable point is one.
        hazard_cell: grid cell (metres) of `hazard_points`, which close the gaps between sparse
            non-traversable returns; 0 (the default): the obstacles are the points alone.
        revise_cell: grid cell (metres) in which a closer look overrules a farther one (see
            `add_scan`); 0 (the default): obstacle points are never dropped.
        revise_ratio: a look is closer when its nearest traversable return in the cell was sensed
            at most this fraction of the range the obstacle point was sensed at.
        revise_floor: ...or at most this range (metres) and no farther than the point itself. A
            spinning LiDAR sees no ground within about 4 m of itself, so without it an obstacle point
            sensed within 4 m / ``revise_ratio`` (5.7 m) can never be looked at more closely and
            stays, whatever later scans see there. 0 (the default): off.
        revise_reach: the new scan's traversable return nearest an obstacle point, if within this
            distance (metres) and sensed closer, overrules it in whichever cell it lies: a look
            from nearer than 5.7 m that still reaches the point has it on the sensor's lowest ring,
            which misses many of the cells. 0 (the default): off.
        inferred_ratio, inferred_reach: an inferred hazard (``add_scan``'s ``inferred``: the dark
            strip past a crest, a patch of lost rays), which no return stands for, is overruled by a
            traversable return within ``inferred_reach`` metres of it (less than the strip's 0.1 m
            spacing, so the crest return does not clear its strip) sensed from at most
            ``inferred_ratio`` times its range: ground seen where the scan that inferred the hazard
            saw nothing.
        step_height: a ``step_cell`` grid cell whose lowest traversable return (over every scan) lies
            more than this (metres) above or below that of a neighbouring cell is an obstacle
            (`step_points`); 0 (the default): off.
        step_cell: the grid cell (metres) of the floor `step_points` compares.
        step_flat, step_returns: a jump counts only where its higher cell holds at least
            ``step_returns`` traversable returns (over every scan) within ``step_flat`` metres of
            height of one another: a solid top, as a terrace's or a kerb's is. Grass tips beside bare
            ground make the same jump in the lowest returns, but a grass cell's returns spread over
            the blades' height, and a cell with one return is no evidence of a top at all. 0 (the
            default): no such condition.
    """

    threshold: float = 0.5
    height_band: tuple[float, float] | None = None
    hazard_cell: float = 0.0
    revise_cell: float = 0.0
    revise_ratio: float = 0.7
    revise_floor: float = 0.0
    revise_reach: float = 0.0
    inferred_ratio: float = 1.0
    inferred_reach: float = 0.075
    step_height: float = 0.0
    step_cell: float = 0.2
    step_flat: float = 0.0
    step_returns: int = 1
    obstacles_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_range: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The range (metres, in xy) each obstacle point was sensed at; 0 for points added by hand."""
    obstacle_inferred: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Which obstacle points are inferred hazards rather than returns (``add_scan``'s ``inferred``)."""
    traversable_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sensor_xy: tuple[float, float] = (0.0, 0.0)
    _tree: object | None = field(default=None, repr=False)
    _support: object | None = field(default=None, repr=False)
    _planning: np.ndarray | None = field(default=None, repr=False)
    _floor_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)
    _floor_z: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _floor_top: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _floor_count: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)

    def add_scan(self, points_world: np.ndarray, probabilities: np.ndarray, sensor_xy: tuple[float, float],
                 inferred: np.ndarray | None = None) -> None:
        """Merge one classified scan (NaN probabilities are skipped) taken from ``sensor_xy``.

        ``inferred`` marks the points that are hazards inferred from what the scan did not see
        rather than returns (a later look overrules them only with a return at the point:
        ``inferred_reach``, ``inferred_ratio``). With
        ``revise_cell`` on, earlier obstacle points are dropped first where this scan overrules
        them (`_overruled`).
        """
        p = np.asarray(points_world, dtype=np.float64)[:, :3]
        prob = np.asarray(probabilities)
        virtual = np.zeros(p.shape[0], dtype=bool) if inferred is None else np.asarray(inferred, dtype=bool)
        if virtual.shape != (p.shape[0],):
            raise ValueError(f"inferred has shape {virtual.shape}, expected ({p.shape[0]},)")
        ok = np.isfinite(prob) & np.isfinite(p).all(axis=1)
        trav = ok & (prob >= self.threshold)
        ranges = np.hypot(p[:, 0] - float(sensor_xy[0]), p[:, 1] - float(sensor_xy[1]))
        if self.revise_cell > 0 and self.obstacles_xy.shape[0]:
            keep = ~self._overruled(p[trav, :2], ranges[trav], p[ok & ~trav, :2])
            self.obstacles_xy, self.obstacle_range = self.obstacles_xy[keep], self.obstacle_range[keep]
            self.obstacle_inferred = self.obstacle_inferred[keep]
        self.traversable_xyz = np.vstack([self.traversable_xyz, p[trav]])
        if self.step_height > 0:
            self._add_floor(p[trav])
        self.sensor_xy = (float(sensor_xy[0]), float(sensor_xy[1]))
        self._support = self._planning = None
        obstacles, obstacle_range, obstacle_inferred = p[ok & ~trav], ranges[ok & ~trav], virtual[ok & ~trav]
        if self.height_band is not None and obstacles.shape[0]:
            ground = self.support().query(np.ascontiguousarray(obstacles[:, :2]))
            height = obstacles[:, 2] - ground
            lo, hi = self.height_band
            keep = np.isnan(height) | ((height >= lo) & (height <= hi))  # no ground known: stay an obstacle
            obstacles, obstacle_range, obstacle_inferred = obstacles[keep], obstacle_range[keep], obstacle_inferred[keep]
        self.obstacles_xy = np.vstack([self.obstacles_xy, obstacles[:, :2]])
        self.obstacle_range = np.concatenate([self.obstacle_range, obstacle_range])
        self.obstacle_inferred = np.concatenate([self.obstacle_inferred, obstacle_inferred])
        self._tree = self._planning = None

    def _cells(self, xy: np.ndarray, cell: float | None = None) -> np.ndarray:
        """One int64 key per grid cell (``cell``, default ``revise_cell``) of each xy point."""
        ij = np.floor(xy / (self.revise_cell if cell is None else cell)).astype(np.int64)
        return (ij[:, 0] << 32) + (ij[:, 1] & 0xFFFFFFFF)

    def _overruled(self, trav_xy: np.ndarray, trav_range: np.ndarray, new_obstacles_xy: np.ndarray) -> np.ndarray:
        """Which stored obstacle points a new scan overrules.

        A point is overruled when its cell (or, with ``revise_reach``, the point's surroundings)
        holds a traversable return of the new scan sensed closer than the point (at most
        ``revise_ratio`` times its range, or within ``revise_floor``; an inferred hazard: such a
        return within ``inferred_reach`` of the point, at most ``inferred_ratio`` times its
        range), and no new non-traversable return. Occluded cells get no new returns and so keep
        their obstacles; points added by hand (range 0) stay.
        """
        if trav_xy.shape[0] == 0:
            return np.zeros(self.obstacles_xy.shape[0], dtype=bool)
        cells, nearest = _min_per_key(self._cells(trav_xy), trav_range)
        old = self._cells(self.obstacles_xy)
        at = np.clip(np.searchsorted(cells, old), 0, cells.shape[0] - 1)
        closer = np.minimum(self.obstacle_range, np.maximum(self.revise_ratio * self.obstacle_range, self.revise_floor))
        seen_closer = (cells[at] == old) & (nearest[at] <= closer)
        inferred = np.flatnonzero(self.obstacle_inferred)
        if self.revise_reach > 0 or inferred.size:
            # the new scan's traversable return nearest each stored point (of all, or the inferred)
            queried = np.arange(old.size) if self.revise_reach > 0 else inferred
            idx, dist = _core.KdTree(np.ascontiguousarray(trav_xy)).knn(np.ascontiguousarray(self.obstacles_xy[queried]), 1)
            nearest_idx, nearest_dist = np.zeros(old.size, dtype=np.int64), np.full(old.size, np.inf)
            nearest_idx[queried], nearest_dist[queried] = idx[:, 0], dist[:, 0]
        if self.revise_reach > 0:  # inferred points are decided below, by their own rule
            seen_closer |= (nearest_dist <= self.revise_reach) & (trav_range[nearest_idx] <= closer)
        if inferred.size:
            # An inferred hazard borders the ground that was seen (the crest before a dark strip, the
            # shore of a patch of lost rays), so ground in its cell proves nothing: only a return at
            # the point itself, from no farther (``inferred_ratio``), overrules it.
            at_point = (nearest_dist[inferred] <= self.inferred_reach) & (
                trav_range[nearest_idx[inferred]] <= self.inferred_ratio * self.obstacle_range[inferred])
            seen_closer[inferred] = at_point
        if new_obstacles_xy.shape[0]:
            seen_closer &= ~np.isin(old, self._cells(new_obstacles_xy))
        return seen_closer

    def _add_floor(self, xyz: np.ndarray) -> None:
        """Fold traversable returns into the floor: the lowest z per ``step_cell`` cell, over every scan.

        The lowest, not the median: on grass the returns come off blade tips 0.15-0.4 m up, and the
        lowest of several is the one nearest the ground. Only returns count (not `add_blind_zone`'s
        fill, which is flat and would make a step at the zone's edge on a slope). The highest z and
        the number of returns per cell are kept too (``step_flat``).
        """
        if xyz.shape[0] == 0:
            return
        keys = np.concatenate([self._floor_keys, self._cells(xyz[:, :2], self.step_cell)])
        unique, order, first = _group_by_key(keys)
        self._floor_z = np.minimum.reduceat(np.concatenate([self._floor_z, xyz[:, 2]])[order], first)
        self._floor_top = np.maximum.reduceat(np.concatenate([self._floor_top, xyz[:, 2]])[order], first)
        counts = np.concatenate([self._floor_count, np.ones(xyz.shape[0], dtype=np.int64)])[order]
        self._floor_count = np.add.reduceat(counts, first)
        self._floor_keys = unique

    def step_points(self) -> np.ndarray:
        """Centres of the floor cells (`_add_floor`) more than ``step_height`` above or below a neighbour's.

        A terrace edge, the side of a raised bank, a kerb too high to climb: the network may call both
        the top and the foot traversable (each is flat), and the support rule joins them. Both cells of
        such a pair are returned, so the robot keeps its margin from either side. With ``step_flat``,
        only pairs whose higher cell is a solid top count. Empty when off.
        """
        if not self.step_height > 0 or self._floor_keys.size == 0:
            return np.zeros((0, 2))
        i = self._floor_keys >> 32
        j = (self._floor_keys & 0xFFFFFFFF).astype(np.int64)
        j = np.where(j >= 1 << 31, j - (1 << 32), j)
        i0, j0 = int(i.min()) - 1, int(j.min()) - 1
        grid = np.full((int(i.max()) - i0 + 2, int(j.max()) - j0 + 2), np.nan)
        ii, jj = i - i0, j - j0
        grid[ii, jj] = self._floor_z
        solid = np.ones(ii.size, dtype=bool)
        if self.step_flat > 0:
            solid = (self._floor_top - self._floor_z <= self.step_flat) & (self._floor_count >= self.step_returns)
        top = np.zeros(grid.shape, dtype=bool)
        top[ii, jj] = solid
        step = np.zeros(ii.size, dtype=bool)
        for di, dj in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
            rise = grid[ii + di, jj + dj] - self._floor_z  # NaN (no neighbour there) compares false
            step |= ((rise > self.step_height) & top[ii + di, jj + dj]) | ((-rise > self.step_height) & solid)
        return np.column_stack([(i[step] + 0.5) * self.step_cell, (j[step] + 0.5) * self.step_cell])

    def add_blind_zone(self, xy: tuple[float, float], *, spacing: float = 0.25, max_radius: float = 6.0) -> float:
        """Mark the sensor's blind zone around the robot at ``xy`` as supported ground; return its radius.

        A spinning LiDAR never sees the ground right around itself (a 64-beam sensor at 1.73 m with a
        -24.8 degree lowest beam misses the first 3.7 m), yet the robot stands there. The zone reaches
        to the nearest traversable return (plus half a metre, at most ``max_radius``) at the median
        height of the returns within 2 m of that ring; obstacles inside it still count.
        """
        if self.traversable_xyz.shape[0] == 0:
            return 0.0
        d = np.hypot(self.traversable_xyz[:, 0] - xy[0], self.traversable_xyz[:, 1] - xy[1])
        inner = float(d.min())
        radius = min(max_radius, inner + 0.5)
        ring = self.traversable_xyz[d <= inner + 2.0, 2]
        g = np.arange(-radius, radius + 1e-9, spacing)
        gx, gy = np.meshgrid(g, g, indexing="ij")
        keep = np.hypot(gx, gy) <= radius
        fill = np.column_stack([gx[keep] + xy[0], gy[keep] + xy[1], np.full(int(keep.sum()), float(np.median(ring)))])
        self.traversable_xyz = np.vstack([self.traversable_xyz, fill])
        self._support = self._tree = self._planning = None
        return radius

    def add_obstacle_points(self, xy: np.ndarray) -> None:
        """Add known obstacle points (e.g. from another sensor) in xy."""
        added = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        self.obstacles_xy = np.vstack([self.obstacles_xy, added])
        self.obstacle_range = np.concatenate([self.obstacle_range, np.zeros(added.shape[0])])
        self.obstacle_inferred = np.concatenate([self.obstacle_inferred, np.zeros(added.shape[0], dtype=bool)])
        self._tree = self._planning = None

    def hazard_points(self) -> np.ndarray:
        """Centres of the ``hazard_cell`` grid cells that belong to a non-traversable point (empty when off).

        A cell belongs to a non-traversable point when that point is nearer than every traversable one
        and within the support radius (so the gap between two sparse rings of a hazard seen from afar is
        closed up to the next traversable return, but known ground stays free).
        """
        c = float(self.hazard_cell)
        obs, trav = self.obstacles_xy, self.traversable_xyz[:, :2]
        if not c > 0 or obs.shape[0] == 0 or trav.shape[0] == 0:
            return np.zeros((0, 2))
        rho_obs = self.support().radius_at(np.ascontiguousarray(obs))
        pad = float(min(np.max(rho_obs), 3.0))
        lo = np.floor((obs.min(axis=0) - pad) / c).astype(np.int64)
        hi = np.ceil((obs.max(axis=0) + pad) / c).astype(np.int64)
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1) * c, np.arange(lo[1], hi[1] + 1) * c, indexing="ij")
        cells = np.ascontiguousarray(np.column_stack([gx.ravel(), gy.ravel()]))
        d_obs = _core.KdTree(np.ascontiguousarray(obs)).nearest_distance(cells)
        near = (d_obs > 0.5 * c) & (d_obs <= pad)
        cells, d_obs = cells[near], d_obs[near]
        d_trav = _core.KdTree(np.ascontiguousarray(trav)).nearest_distance(np.ascontiguousarray(cells))
        rho = self.support().radius_at(np.ascontiguousarray(cells))
        return cells[(d_obs < d_trav) & (d_obs <= rho)]

    def planning_obstacles(self) -> np.ndarray:
        """What the planner and the swept checks avoid: the non-traversable points, `hazard_points`, `step_points`."""
        if self._planning is None:
            self._planning = np.ascontiguousarray(np.vstack([self.obstacles_xy, self.hazard_points(), self.step_points()]))
        return self._planning

    def obstacle_tree(self) -> _core.KdTree:
        """The 2-D k-d tree over `planning_obstacles` (rebuilt after new points)."""
        if self._tree is None:
            self._tree = _core.KdTree(np.ascontiguousarray(self.planning_obstacles()))
        return self._tree  # type: ignore[return-value]

    def support(self) -> _core.Support:
        """The support structure over the traversable points (ring spacing measured from the last sensor pose)."""
        if self._support is None:
            self._support = _core.Support(np.ascontiguousarray(self.traversable_xyz), origin=self.sensor_xy)
        return self._support  # type: ignore[return-value]

    def path_free(self, path_xy: np.ndarray, radius: float) -> bool:
        """Whether every segment of ``path_xy`` is clear of obstacles by ``radius`` and every vertex is supported."""
        p = np.ascontiguousarray(np.asarray(path_xy, dtype=np.float64)[:, :2])
        if p.shape[0] < 2:
            return True
        free = self.obstacle_tree().segment_free(np.ascontiguousarray(p[:-1]), np.ascontiguousarray(p[1:]), radius)
        supported = ~np.isnan(self.support().query(p))
        return bool(np.all(free) and np.all(supported))


def _group_by_key(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distinct ``keys`` ascending, the order that sorts ``keys``, where each group starts in that order).

    ``np.<ufunc>.reduceat(values[order], first)`` then reduces the values of each key.
    """
    order = np.argsort(keys, kind="stable")
    unique, first = np.unique(keys[order], return_index=True)
    return unique, order, first


def _min_per_key(keys: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct ``keys`` (ascending) and the smallest of the ``values`` that share each."""
    unique, order, first = _group_by_key(keys)
    return unique, np.minimum.reduceat(values[order], first)
