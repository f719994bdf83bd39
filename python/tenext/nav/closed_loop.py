"""The closed navigation loop on a simulated scene: sense, classify, plan, drive, re-sense, re-plan.

Every ``resense_every`` metres driven the robot ray-casts the scene again from its pose
(`tenext.data.synthetic`, range capped at ``sensor.max_range``, with occlusion), classifies the new
scan with the given classifier (the network, never the ground truth), merges it into its map and
re-plans when the rest of its path fails the swept check. Optionally an obstacle is dropped onto the
path ahead during the drive, which only the next scan reveals. The driven trajectory is checked
against the scene's ground truth with the robot radius ``r`` (no tracking margin).

What makes the loop hold up against a classifier that is sometimes wrong and a sensor that sees
little of some hazards:

- Patches where many rays do not come back (water) are hazards whatever the classifier says
  (`tenext.nav.returns`): a network that sees only x, y, z calls flat water traversable.
- Obstacles seen late are avoided by a wider berth first: plans are tried with ``margin +
  extra_margin`` before the design's ``margin`` (a hazard's edge often extends a little beyond the
  points classified non-traversable).
- A plan is accepted only when the controller's own trajectory along it (simulated from the
  current pose: the look-ahead cuts corners) clears the map's obstacles by ``r + check_margin``;
  otherwise another seed, margin or a raw path is tried. After every re-sense both the rest of the
  path (with ``r + margin``) and the predicted trajectory are checked again.
- A goal closer than that to an obstacle is replaced by a stand-in within 0.2 m of it; the scene's
  edge bounds the planner; the sensor's blind zone is assumed ground only at the start.
- The dark strip just past a crest whose far side falls away (a ditch's near wall, a terrace edge
  seen from above, a steep far flank) is a hazard until a closer look shows ground there
  (`tenext.nav.shadows`); a closer look also overrules obstacle points a farther one left.
- A goal the map puts in collision is looked at again from the nearest clear ground within 6 m
  before the loop gives up on it; a goal no scan has shown yet that lies within 4 m of the robot
  (inside its blind zone) is looked at from 4.5-6.5 m back.
- Toward a goal in unseen space the robot drives to the explored node nearest the goal that stands
  clear by the wide margin plus ``check_margin`` (the nearest one is usually pressed against the
  obstacle that stopped the tree), along a shortcut plan to it rather than the tree's zig-zag branch.
- Inferred hazards (dark strips, lost rays) give way to a later return at the point itself
  (`TraversabilityMap.inferred_reach`), never to ground merely in the same cell, which the crest
  before a strip always is.
- A start or goal within the margin of an obstacle costs the margin only on a straight leg of at
  most 1 m at that end of the plan, not on the whole path; a plan whose trajectory still cuts a
  corner too close is driven with a tighter look-ahead (``tight_lookaheads``) if that keeps clear.
- Optionally (``frontier_probe``), where it would stop because no explored node is nearer the goal
  than the robot (a wall between them), it drives to the edge of the known ground with the least
  tree path plus distance to the goal, and from then on never back to where it has been.
- Optionally (``step_height``), a floor cell whose lowest traversable return lies that much above
  or below a neighbour's is an obstacle (`TraversabilityMap.step_points`): the network calls a
  terrace's top and foot traversable, each being flat, and the support rule would join them.
- Optionally (``hazard_cells``) the map fills the gaps between sparse non-traversable returns.

Classification is a callable, so this module needs no torch; `tenext.navigate` passes the model.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tenext import _core
from tenext.nav.controller import ControllerParams, Pose, control, lookahead_target, unicycle_step
from tenext.nav.returns import low_return_hazards
from tenext.nav.shadows import shadow_hazards
from tenext.nav.world import TraversabilityMap, to_world

__all__ = ["LoopParams", "TaskResult", "ground_truth_obstacles", "run_task"]

Classifier = Callable[[np.ndarray], np.ndarray]
"""Sensor-frame points (N, 4) -> traversability probability per point (NaN = unclassified)."""

_AT_END = 0.01
"""A path that ends at (a stand-in for) the goal is driven to within this of its end before the loop gives up on it."""


@dataclass(frozen=True)
class LoopParams:
    """Knobs of the closed loop (planner and controller defaults from DESIGN.md section 7).

    ``check_margin``: a plan is driven only if the simulated trajectory along it keeps
    ``robot_radius + check_margin`` from every mapped obstacle (``fallback_margin`` when no plan
    does). ``extra_margin``: the first plans use ``margin + extra_margin``. ``plan_attempts``: plans
    tried per re-plan (other seeds, margins, no shortcutting) before giving up. ``low_returns``: treat
    patches of lost rays as hazards (`tenext.nav.returns`). ``hazard_cells``: fill gaps between sparse
    non-traversable points (`TraversabilityMap.hazard_cell`; 0, the default, switches it off: on 20
    bench tasks it changed nothing once water was handled). ``revise_cell``: a closer look drops
    obstacle points a farther one left (`TraversabilityMap.revise_cell`; 0 switches it off).
    ``revise_floor``, ``revise_reach``: a look from within that range counts as closer, and its
    traversable returns that near an obstacle point overrule it across cell borders
    (`TraversabilityMap.revise_floor`, `revise_reach`). 0, the default, switches them off: at 5 m
    and 0.3 m the bench reached goals the network's false obstacles had blocked (10, 27, 60, and 8)
    but lost others (47, 63, 85, 90, 94) and collided 24 times instead of 19, on steep-slope rims
    and steps whose obstacle points the closer look, which calls them traversable, erased.
    ``shadows``: the dark strip just past a crest that falls away is a hazard (`tenext.nav.shadows`).
    ``shadow_seen``: strip points within this of a return beyond the crest are not dark
    (`shadow_hazards`' ``seen``). Off by default: with ground-truth classes 0.15 m reached 60 of the
    bench's 64 reachable goals instead of 56, but with the shipped network, which is what drives,
    the bench collided 24 times instead of 21 (13 instead of 8 on reachable tasks, steep slopes 12
    instead of 8), reaching 44 goals either way. ``tight_lookaheads``: the controller's look-aheads
    (metres), tried in turn, for a plan whose trajectory at the default look-ahead cuts a corner too
    close to an obstacle (empty switches the retry off; values not below the default are skipped).
    ``frontier_probe``: where the loop would stop because every attempt ended on the iteration cap
    with no explored node nearer the goal than the robot, drive to the edge of the known ground
    (unknown this far around a tree node) with the least tree path plus distance to the goal, away
    from where the robot has been (`_frontier_plan`). 0, the default, switches it off: on the bench's
    28 tasks that end there, 1.5 m reached one more of the 4 reachable goals (task 8) and collided
    7 times instead of 4 (bushes, logs and steep-slope rims the network calls traversable, met on
    the longer drives), which the zero-collision target does not allow.
    ``step_height``: floor cells this much above or below a neighbour are obstacles
    (`TraversabilityMap.step_points`). 0, the default, switches it off: at 0.28 m it avoided 4 of
    the bench's 8 collisions on steep-slope rims, but grass tips beside bare ground made false steps
    that closed passages (24 goals instead of 28 on the first 59 tasks, with the frontier on).
    ``step_flat``, ``step_returns``: only a jump whose higher cell holds that many returns within
    that height of one another counts (`TraversabilityMap.step_flat`); 0 switches the condition off.
    ``max_replans``: the loop gives up after this many re-plans (a partial path toward unseen
    space is re-planned at every look, every ``resense_every`` metres). 80 since session 21: with
    40, the bench's task 27 (reachable) swung between two ways round until the cap and was reached
    with 61; the loop is the same up to the 40th re-plan, so only tasks that met the cap change.
    """

    robot_radius: float = 0.3
    margin: float = 0.15
    step: float = 0.5
    goal_bias: float = 0.05
    max_iterations: int = 20_000
    seed: int = 0
    shortcut: bool = True
    resense_every: float = 2.0
    max_replans: int = 80
    max_control_steps: int = 8_000
    threshold: float = 0.5
    height_band: tuple[float, float] | None = None
    check_margin: float = 0.15
    fallback_margin: float = 0.05
    extra_margin: float = 0.15
    plan_attempts: int = 6
    low_returns: bool = True
    hazard_cells: float = 0.0
    revise_cell: float = 0.2
    revise_floor: float = 0.0
    revise_reach: float = 0.0
    shadows: bool = True
    shadow_seen: float = 0.0
    tight_lookaheads: tuple[float, ...] = (0.5, 0.25)
    frontier_probe: float = 0.0
    step_height: float = 0.0
    step_flat: float = 0.0
    step_returns: int = 1
    controller: ControllerParams = field(default_factory=ControllerParams)


@dataclass
class TaskResult:
    """What one navigation task did (the keys of ``python -m tenext.navigate``'s JSON)."""

    success: bool
    reason: str
    path: list[list[float]]
    trajectory: list[list[float]]
    path_length_m: float
    plan_time_s: float
    nodes_expanded: int
    control_steps: int
    min_clearance_m: float
    replans: int
    dropped_obstacle: list[float] | None = None
    tree_nodes: np.ndarray | None = field(default=None, repr=False)
    tree_parents: np.ndarray | None = field(default=None, repr=False)
    world: TraversabilityMap | None = field(default=None, repr=False)
    collision_class: int | None = None
    """The ground-truth class of the obstacle the trajectory came closest to, when closer than ``r``."""
    collision_xy: list[float] | None = None
    """Where that obstacle point lies (x, y), when closer than ``r``: what a benchmark looks up in the scene."""

    def summary(self) -> dict[str, Any]:
        """The JSON-ready dict (no arrays)."""
        keys = ("success", "reason", "path", "trajectory", "path_length_m", "plan_time_s", "nodes_expanded", "control_steps",
                "min_clearance_m", "replans", "dropped_obstacle", "collision_class", "collision_xy")
        return {k: getattr(self, k) for k in keys}


def _truth_mask(labels_to_binary: Callable[[np.ndarray], np.ndarray], points_world: np.ndarray, classes: np.ndarray,
                ground_z: np.ndarray, max_height: float) -> np.ndarray:
    truth = labels_to_binary(classes)
    low = np.asarray(points_world)[:, 2] - ground_z < max_height
    return (truth == 0) & low


def ground_truth_obstacles(labels_to_binary: Callable[[np.ndarray], np.ndarray], points_world: np.ndarray,
                           classes: np.ndarray, ground_z: np.ndarray, max_height: float = 1.5) -> np.ndarray:
    """The xy of a scan's ground-truth non-traversable points below ``max_height`` above the true ground.

    The height cut leaves out tree canopy, which overhangs traversable ground the robot may drive under.
    """
    return np.asarray(points_world)[_truth_mask(labels_to_binary, points_world, classes, ground_z, max_height)][:, :2]


@dataclass
class _Plan:
    """A plan the loop may drive: its path, whether it ends short of the goal, its predicted trajectory."""

    path: np.ndarray
    partial: bool
    slack: float
    result: dict[str, Any]
    controller: ControllerParams
    """The controller the plan was predicted with, and is driven with."""


def plan_on_map(world: TraversabilityMap, start: np.ndarray, goal: np.ndarray, p: LoopParams, seed: int, margin: float,
                shortcut: bool, bounds: tuple[float, float, float, float] | None = None) -> dict[str, Any]:
    """One `tenext._core.plan_rrt` call on the map with the loop's parameters (the one place that spells them out)."""
    return _core.plan_rrt(world.planning_obstacles(), np.ascontiguousarray(world.traversable_xyz),
                          (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])),
                          robot_radius=p.robot_radius, margin=margin, step=p.step, goal_bias=p.goal_bias,
                          goal_tolerance=p.controller.goal_tolerance, max_iterations=p.max_iterations, seed=seed,
                          shortcut=shortcut, sensor_origin=world.sensor_xy, bounds=bounds)


def _plan(world: TraversabilityMap, start: np.ndarray, goal: np.ndarray, p: LoopParams, seed: int, margin: float | None = None,
          shortcut: bool | None = None, bounds: tuple[float, float, float, float] | None = None) -> dict[str, Any]:
    """RRT on the current map; when the start or goal lies within the margin of an obstacle, a short leg.

    That happens when the robot has drifted inside the margin or an obstacle stands near the goal (or
    near the sub-goal at the edge of the known ground). The plan then keeps the margin everywhere but
    on a straight leg of at most `_LEG` metres, clear by the bare radius, between the start (goal) and
    the nearest point that has the margin's clearance (`_clear_end`). Only when no such point exists is
    the whole plan made with the bare radius (before legs, one obstacle by the goal took the margin off
    the entire path, and the controller's trajectory along it then rarely stayed clear). The
    trajectory check applies either way.
    """
    margin = p.margin if margin is None else margin
    shortcut = p.shortcut if shortcut is None else shortcut
    result = plan_on_map(world, start, goal, p, seed, margin, shortcut, bounds)
    reason = str(result["reason"])
    if not result["success"] and margin > 0 and ("start is in collision" in reason or "goal is in collision" in reason):
        legged = _plan_with_legs(world, start, goal, p, seed, margin, shortcut, bounds)
        if legged is not None:
            return legged
        result = plan_on_map(world, start, goal, p, seed, 0.0, shortcut, bounds)
    return result


_LEG = 1.0
"""Longest straight leg (m) `_plan` drives with the bare radius at either end of a plan: within a metre of
the robot the trajectory check asks only for the clearance of that place."""

_END_ZONE = _LEG + 0.5
"""Within this of a path's end the trajectory check asks only for the end's clearance (never less than
``r``): the last leg is up to `_LEG` long, and the controller turns onto it before reaching its start,
where its trajectory swings up to half a look-ahead off the path. With the zone at `_LEG`, the bench's
approaches to goals near obstacles failed the check 1.0-1.3 m from the end (clearance 0.33-0.38 m
against 0.45 m) at every look-ahead, which left no plan to drive."""


def _clear_end(world: TraversabilityMap, at: np.ndarray, p: LoopParams, margin: float) -> np.ndarray | None:
    """Where a plan with the margin may start or end near ``at``: ``at`` itself, a point near it, or None.

    ``at`` itself if it clears every obstacle by ``r + margin``; else the supported point within `_LEG`
    of it that does, nearest to it (the clearest on its ring), whose straight leg to ``at`` clears ``r``.
    """
    tree = world.obstacle_tree()
    need = p.robot_radius + margin
    if len(tree) == 0 or tree.nearest_distance(at.reshape(1, 2))[0] >= need:
        return at
    for rr in np.arange(0.1, _LEG + 1e-9, 0.1):
        ang = np.linspace(0, 2 * np.pi, max(16, int(np.ceil(2 * np.pi * rr / 0.05))), endpoint=False)
        ring = np.ascontiguousarray(at + rr * np.column_stack([np.cos(ang), np.sin(ang)]))
        clear = tree.nearest_distance(ring)
        ok = (clear >= need) & ~np.isnan(world.support().query(ring))
        if not np.any(ok):
            continue
        cand, clear = ring[ok], clear[ok]
        legs = tree.segment_free(cand, np.ascontiguousarray(np.repeat(at.reshape(1, 2), cand.shape[0], axis=0)),
                                 p.robot_radius)
        if np.any(legs):
            return cand[legs][int(np.argmax(clear[legs]))]
    return None


def _plan_with_legs(world: TraversabilityMap, start: np.ndarray, goal: np.ndarray, p: LoopParams, seed: int, margin: float,
                    shortcut: bool, bounds: tuple[float, float, float, float] | None) -> dict[str, Any] | None:
    """`_plan`'s plan with the margin between the clear points by the start and goal and legs at the ends, or None.

    None also when a clear point lies outside the planner's sampling box (``bounds``, which holds the
    start and goal but not always a point up to `_LEG` away from them): the planner refuses an end
    outside its box with an error, which stopped a bench run before this check.
    """
    a, b = _clear_end(world, start, p, margin), _clear_end(world, goal, p, margin)
    if a is None or b is None or not (_in_box(a, bounds) and _in_box(b, bounds)):
        return None
    result = plan_on_map(world, a, b, p, seed, margin, shortcut, bounds)
    if not result["success"]:
        return None
    path = np.asarray(result["path"], dtype=np.float64).reshape(-1, 3)
    z = world.support().query(np.ascontiguousarray(np.vstack([start, goal])))
    z = np.where(np.isnan(z), path[[0, -1], 2], z)  # a robot off the known ground: its plan's first height
    head = [[float(start[0]), float(start[1]), float(z[0])]] if a is not start else []
    tail = [[float(goal[0]), float(goal[1]), float(z[1])]] if b is not goal else []
    path = np.vstack([np.asarray(head).reshape(-1, 3), path, np.asarray(tail).reshape(-1, 3)])
    result = dict(result)
    result["path"] = path.tolist()
    result["path_length"] = float(np.sum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)))
    return result


def _in_box(xy: np.ndarray, bounds: tuple[float, float, float, float] | None) -> bool:
    """Whether ``xy`` lies in the box ``(xmin, xmax, ymin, ymax)`` (always, without a box)."""
    return bounds is None or (bounds[0] <= xy[0] <= bounds[1] and bounds[2] <= xy[1] <= bounds[3])


def _substitute_goal(world: TraversabilityMap, goal: np.ndarray, p: LoopParams) -> np.ndarray:
    """The goal, or a stand-in when an obstacle lies within ``r + check_margin`` of it.

    The stand-in is the point within 0.2 m of the goal farthest from every obstacle: reaching it puts the
    robot within the goal tolerance.
    """
    tree = world.obstacle_tree()
    if len(tree) == 0 or tree.nearest_distance(goal.reshape(1, 2))[0] >= p.robot_radius + p.check_margin:
        return goal
    reach = max(0.0, p.controller.goal_tolerance - 0.1)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    cand = np.vstack([goal] + [goal + rr * np.column_stack([np.cos(ang), np.sin(ang)]) for rr in (0.5 * reach, reach)])
    d = tree.nearest_distance(np.ascontiguousarray(cand))
    return cand[int(np.argmax(d))]


def _advance(state: Pose, path_xy: np.ndarray, progress: float, ctrl: ControllerParams) -> tuple[Pose, float]:
    """One control step along ``path_xy`` (the look-ahead target, the control law, the unicycle)."""
    look = lookahead_target(path_xy, (state.x, state.y), ctrl.lookahead, progress=progress, max_advance=ctrl.lookahead)
    cmd = control(state, look.target, ctrl)
    return unicycle_step(state, cmd.v, cmd.w, ctrl.dt), look.progress


def _predict(state: Pose, path_xy: np.ndarray, goal: np.ndarray, ctrl: ControllerParams, progress: float = 0.0,
             max_steps: int = 4000, partial: bool = True) -> np.ndarray:
    """The positions the loop will drive along ``path_xy`` from ``state`` (the loop is deterministic).

    Stops within the goal tolerance of the goal, or of the path's end when the path is ``partial``.
    """
    out = [(state.x, state.y)]
    end = path_xy[-1]
    tol = ctrl.goal_tolerance
    stop_at_end = tol if partial else _AT_END
    for _ in range(max_steps):
        if math.hypot(goal[0] - state.x, goal[1] - state.y) <= tol:
            break
        if math.hypot(end[0] - state.x, end[1] - state.y) <= stop_at_end:
            break
        state, progress = _advance(state, path_xy, progress, ctrl)
        out.append((state.x, state.y))
    return np.asarray(out)


def _trajectory_slack(world: TraversabilityMap, xy: np.ndarray, p: LoopParams, end: np.ndarray | None = None) -> float:
    """How far the predicted positions stay outside ``r + check_margin`` of every mapped obstacle (< 0: inside).

    Within `_LEG` of where the robot stands, or `_END_ZONE` of the path's ``end``, a point is held only
    to the clearance of that place (never less than ``r``): a robot that stands near an obstacle seen
    late must be able to leave, and a goal may lie closer than the margin to an obstacle. The path
    itself is on known ground.
    """
    tree = world.obstacle_tree()
    if len(tree) == 0:
        return math.inf
    q = np.ascontiguousarray(xy)
    d = tree.nearest_distance(q)
    full = p.robot_radius + p.check_margin
    need = np.full(d.shape, full)
    places = [(q[0], float(d[0]), _LEG)]
    if end is not None:
        places.append((end, float(tree.nearest_distance(np.ascontiguousarray(end.reshape(1, 2)))[0]), _END_ZONE))
    for at, clear, reach in places:
        near = np.hypot(q[:, 0] - at[0], q[:, 1] - at[1]) <= reach
        need[near] = np.minimum(need[near], max(p.robot_radius, min(full, clear - 0.01)))
    if os.environ.get("TENEXT_NAV_DEBUG"):
        i = int(np.argmin(d - need))
        to_end = math.inf if end is None else float(np.hypot(*(q[i] - end)))
        print(f"   slack min at step {i}/{len(q)} {q[i].round(2).tolist()} clear {d[i]:.3f} need {need[i]:.3f} to start "
              f"{float(np.hypot(*(q[i] - q[0]))):.2f} to end {to_end:.2f}")
    return float(np.min(d - need))


def _bounds(world: TraversabilityMap, limits: tuple[float, float, float, float] | None, start: np.ndarray,
            goal: np.ndarray) -> tuple[float, float, float, float] | None:
    """The planner's sampling box: the known ground (as the planner's default) clipped to the scene's extent."""
    if limits is None or world.traversable_xyz.shape[0] == 0:
        return None
    pts = np.vstack([world.traversable_xyz[:, :2], start.reshape(1, 2), goal.reshape(1, 2)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    b = (max(lo[0], limits[0]), min(hi[0], limits[1]), max(lo[1], limits[2]), min(hi[1], limits[3]))
    inside = _in_box(start, limits) and _in_box(goal, limits)
    return (float(b[0]), float(b[1]), float(b[2]), float(b[3])) if inside and b[0] < b[1] and b[2] < b[3] else None


def _plan_checked(world: TraversabilityMap, state: Pose, goal: np.ndarray, p: LoopParams, seed: int,
                  bounds: tuple[float, float, float, float] | None,
                  max_steps: int, visited: np.ndarray | None = None) -> tuple[_Plan | None, dict[str, Any], float, int]:
    """Plan, simulate the controller along the plan, and accept the plan if the trajectory stays clear.

    Clear: ``r + check_margin`` from the mapped obstacles (`_trajectory_slack`). Tried in turn: the
    wider margin (twice), then the design's margin with and without shortcutting, each with its own
    seed. Failing all, the same plans are predicted again with each tighter look-ahead in turn
    (``LoopParams.tight_lookaheads``): the controller then follows the path more closely where its
    corners pass near obstacles (at a lower speed, since the speed scales with the look-ahead).
    Failing that too, the best plan is taken if it keeps ``r + fallback_margin``.

    ``visited``: xy places the robot has been, which exploration then leaves out (`_toward_goal`;
    `run_task` passes them once the robot has headed for a frontier, `_frontier_plan`).

    Returns (the plan or None, the last planner result, planning seconds, nodes expanded).
    """
    here = np.array([state.x, state.y])
    known = _known_goal(world, goal)
    target = _substitute_goal(world, known, p)
    # an unseen goal right by the robot first: the approach point would stand in its blind zone too
    closer = _viewpoint(world, goal, here, p) if np.any(known != goal) else None
    if closer is None:
        closer = _approach_point(world, target, here, p)
    if closer is not None:
        target = closer
    if os.environ.get("TENEXT_NAV_DEBUG"):
        print(f" plan from {here.round(2).tolist()} to {target.round(2).tolist()} (goal {goal.round(2).tolist()}, known "
              f"{known.round(2).tolist()}, look {None if closer is None else closer.round(2).tolist()})")
    bounds = _bounds(world, bounds, here, target)
    wide = p.margin + p.extra_margin
    variants = [(wide, p.shortcut), (wide, p.shortcut), (p.margin, p.shortcut), (p.margin, False), (p.margin, p.shortcut),
                (p.margin, False)]
    best: _Plan | None = None
    tried: list[_Plan] = []
    last: dict[str, Any] = {}
    secs, nodes = 0.0, 0
    for k in range(max(1, p.plan_attempts)):
        margin, shortcut = variants[k % len(variants)]
        t0 = time.perf_counter()
        result = _plan(world, here, target, p, seed + 7919 * k, margin, shortcut, bounds)
        secs += time.perf_counter() - t0
        nodes += int(result["nodes_expanded"])
        last = result
        partial = not result["success"] or bool(np.any(known != goal)) or closer is not None
        if result["success"]:
            path = np.asarray(result["path"], dtype=np.float64)
        else:
            # Receding horizon: the goal lies in space not seen yet (unknown is not free), so drive to
            # the explored node nearest to it, look again, and plan again.
            toward = _toward_goal(result, goal, here, world, p.robot_radius + p.check_margin + p.extra_margin,
                                  visited=visited)
            if toward is None:
                if "iteration cap" not in str(result["reason"]) and k >= 1:
                    break  # start or goal invalid: another seed will not help
                continue
            path = toward
            # The tree's own branch zig-zags; a plan to its end is shortcut like any other plan.
            sub = _plan(world, here, path[-1, :2], p, seed + 7919 * k, margin, True, bounds)
            if sub["success"]:
                path = np.asarray(sub["path"], dtype=np.float64)
        ahead = _predict(state, path[:, :2], goal, p.controller, max_steps=max_steps, partial=partial)
        slack = _trajectory_slack(world, ahead, p, path[-1, :2])
        plan = _Plan(path, partial, slack, result, p.controller)
        tried.append(plan)
        if os.environ.get("TENEXT_NAV_DEBUG"):
            print(f"  attempt {k} margin {margin} ok {result['success']} slack {slack:.3f} end {path[-1, :2].round(2).tolist()} "
                  f"here {here.round(2).tolist()} target {target.round(2).tolist()}")
        if slack >= 0:
            return plan, result, secs, nodes
        if best is None or slack > best.slack:
            best = plan
    for tight in _tight_controllers(p):
        for plan in tried:
            ahead = _predict(state, plan.path[:, :2], goal, tight, max_steps=max_steps, partial=plan.partial)
            slack = _trajectory_slack(world, ahead, p, plan.path[-1, :2])
            if os.environ.get("TENEXT_NAV_DEBUG"):
                print(f"  look-ahead {tight.lookahead}: slack {slack:.3f} (was {plan.slack:.3f})")
            retry = _Plan(plan.path, plan.partial, slack, plan.result, tight)
            if slack >= 0:
                return retry, last, secs, nodes
            if best is None or slack > best.slack:
                best = retry
    if best is not None and best.slack >= p.fallback_margin - p.check_margin:
        return best, last, secs, nodes
    return None, last, secs, nodes


def _tight_controllers(p: LoopParams) -> list[ControllerParams]:
    """The controller with each of ``p.tight_lookaheads`` that is positive and tighter than the default."""
    return [dataclasses.replace(p.controller, lookahead=a) for a in p.tight_lookaheads if 0 < a < p.controller.lookahead]


def run_task(scene: Any, start: tuple[float, float, float], goal: tuple[float, float], classify: Classifier,
             params: LoopParams | None = None, *, sensor: Any = None, drop_obstacle: bool = False,
             labels_to_binary: Callable[[np.ndarray], np.ndarray] | None = None) -> TaskResult:
    """Drive from ``start`` (x, y, yaw) to ``goal`` (x, y) in ``scene``, re-sensing and re-planning on the way.

    ``labels_to_binary`` maps the simulator's class ids to 1 / 0 / -1 (default: the shipped
    ``synthetic`` label map); it is used only for the ground-truth clearance of the trajectory.
    """
    from tenext.data.labels import load_label_map
    from tenext.data.synthetic import Sensor

    p = params or LoopParams()
    sensor = sensor or Sensor(max_range=30.0)
    to_binary = labels_to_binary or load_label_map("synthetic").binarize
    world = TraversabilityMap(threshold=p.threshold, height_band=p.height_band, hazard_cell=p.hazard_cells,
                              revise_cell=p.revise_cell, revise_floor=p.revise_floor, revise_reach=p.revise_reach,
                              step_height=p.step_height, step_flat=p.step_flat, step_returns=p.step_returns)
    truth_xy: list[np.ndarray] = [np.zeros((0, 2))]
    truth_cls: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    goal_xy = np.asarray(goal, dtype=np.float64)
    half = getattr(getattr(scene, "params", None), "half_size", None)
    bounds = None if half is None else (-half + p.robot_radius, half - p.robot_radius, -half + p.robot_radius,
                                        half - p.robot_radius)

    def sense(pose: Pose, first: bool = False) -> None:
        pts, cls = scene.scan(sensor, pose=(pose.x, pose.y, pose.psi))
        z0 = float(scene.ground(np.array(pose.x), np.array(pose.y))) + sensor.height
        pw = to_world(pts, (pose.x, pose.y, pose.psi), z0)
        prob = np.array(classify(pts), dtype=np.float64)
        unseen = [np.zeros((0, 3))]  # sensor-frame hazard points that no return (so no classifier) stands for
        if p.low_returns:
            low = low_return_hazards(pts, sensor)
            prob[low.returned] = 0.0
            unseen.append(low.lost_points)
        if p.shadows:
            unseen.append(shadow_hazards(pts, sensor, seen=p.shadow_seen))
        hazards = to_world(np.vstack(unseen), (pose.x, pose.y, pose.psi), z0)
        world.add_scan(np.vstack([pw, hazards]), np.concatenate([prob, np.zeros(hazards.shape[0])]), (pose.x, pose.y),
                       inferred=np.arange(pw.shape[0] + hazards.shape[0]) >= pw.shape[0])
        if first:
            world.add_blind_zone((pose.x, pose.y))
        mask = _truth_mask(to_binary, pw, cls, scene.ground(pw[:, 0], pw[:, 1]), 1.5)
        truth_xy.append(pw[mask][:, :2])
        truth_cls.append(cls[mask].astype(np.int64))

    state = Pose(*map(float, start))
    sense(state, first=True)
    plan_time, nodes, replans, steps = 0.0, 0, 0, 0
    trajectory = [[state.x, state.y, float(scene.ground(np.array(state.x), np.array(state.y)))]]
    dropped: list[float] | None = None
    result: dict[str, Any] = {}
    path = np.zeros((0, 3))
    reason = "max_steps"
    success = False
    around = False  # whether the robot has headed for a frontier (exploration then avoids where it has been)
    while replans <= p.max_replans:
        visited = np.asarray(trajectory)[::10, :2] if p.frontier_probe > 0 else None
        seed = p.seed + 101 * replans
        plan, result, secs, n = _plan_checked(world, state, goal_xy, p, seed, bounds, max(1, p.max_control_steps - steps),
                                              visited if around else None)
        plan_time += secs
        nodes += n
        if plan is None and p.frontier_probe > 0 and not result.get("success", False) and \
                "iteration cap" in str(result.get("reason", "")) and result.get("tree_nodes") is not None:
            assert visited is not None
            plan, secs, n = _frontier_plan(world, state, goal_xy, p, result, seed, bounds,
                                           max(1, p.max_control_steps - steps), visited)
            plan_time += secs
            nodes += n
            around = around or plan is not None
        if plan is None:
            why = result.get("reason", "no plan") if result else "no plan"
            reason = f"no path: {why}" if not result.get("success", False) else "no path: no plan's trajectory stays clear"
            break
        path, partial, ctrl = plan.path, plan.partial, plan.controller
        path_xy = path[:, :2]
        if drop_obstacle and dropped is None and not partial and path.shape[0] >= 2:
            dropped = _drop_on_path(scene, path_xy, state, p.resense_every)
        progress, since_sense, need_replan = 0.0, 0.0, False
        while steps < p.max_control_steps:
            if math.hypot(goal_xy[0] - state.x, goal_xy[1] - state.y) <= p.controller.goal_tolerance:
                success, reason = True, "goal"
                break
            at_end = p.controller.goal_tolerance if partial else _AT_END
            if math.hypot(path_xy[-1, 0] - state.x, path_xy[-1, 1] - state.y) <= at_end:
                sense(state)  # the end of a partial path (or of a stand-in goal's): look again, plan again
                need_replan = True
                break
            nxt, progress = _advance(state, path_xy, progress, ctrl)
            since_sense += math.hypot(nxt.x - state.x, nxt.y - state.y)
            state = nxt
            steps += 1
            trajectory.append([state.x, state.y, float(scene.ground(np.array(state.x), np.array(state.y)))])
            if since_sense >= p.resense_every:
                since_sense = 0.0
                sense(state)
                rest = np.vstack([[state.x, state.y], path_xy[_next_vertex(path_xy, progress):]])
                if partial or not world.path_free(rest, p.robot_radius + p.margin):
                    need_replan = True
                    break
                ahead = _predict(state, path_xy, goal_xy, ctrl, progress, max(1, p.max_control_steps - steps), partial)
                if _trajectory_slack(world, ahead, p, path_xy[-1]) < 0:
                    need_replan = True
                    break
        if success or not need_replan:
            break
        replans += 1
    else:
        reason, replans = "too many re-plans", p.max_replans
    traj = np.asarray(trajectory)
    truth = np.vstack(truth_xy)
    clearance, cls_hit, hit_xy = _clearance(traj[:, :2], truth, np.concatenate(truth_cls), dropped)
    if clearance >= p.robot_radius:
        cls_hit = hit_xy = None
    if success and clearance < p.robot_radius:
        success, reason = False, f"collision (clearance {clearance:.3f} m < r = {p.robot_radius} m)"
    return TaskResult(success, reason, path.tolist(), traj.tolist(), float(result.get("path_length", 0.0)), plan_time, nodes,
                      steps, clearance, replans, dropped, result.get("tree_nodes"), result.get("tree_parents"), world, cls_hit,
                      hit_xy)


def _known_goal(world: TraversabilityMap, goal: np.ndarray) -> np.ndarray:
    """The goal if the map supports it, else the supported traversable point nearest to it (a sub-goal)."""
    if not np.isnan(world.support().query(goal.reshape(1, 2))[0]):
        return goal
    xy = world.traversable_xyz[:, :2]
    return xy[int(np.argmin(np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1])))].astype(np.float64)


def _approach_point(world: TraversabilityMap, goal: np.ndarray, here: np.ndarray, p: LoopParams, reach: float = 6.0,
                    min_move: float = 1.0) -> np.ndarray | None:
    """Where to look again from at a goal the map puts in collision, or None (the goal is clear, or already looked at).

    An obstacle point within ``r`` of the goal may be a far misclassification that a closer look
    overrules (`TraversabilityMap.revise_cell`), so the robot drives to the known ground within
    ``reach`` of the goal nearest to it with the wide margin's clearance, and re-senses there. None
    when the robot stands within ``min_move`` of that place already: it has looked, and the goal stays
    blocked.
    """
    tree = world.obstacle_tree()
    if len(tree) == 0 or tree.nearest_distance(goal.reshape(1, 2))[0] >= p.robot_radius:
        return None
    near = _clear_ground(world, goal, 0.0, reach, p)
    if near.shape[0] == 0:
        return None
    best = near[int(np.argmin(np.hypot(near[:, 0] - goal[0], near[:, 1] - goal[1])))].astype(np.float64)
    return None if math.hypot(*(best - here)) < min_move else best


def _clear_ground(world: TraversabilityMap, at: np.ndarray, lo: float, hi: float, p: LoopParams) -> np.ndarray:
    """The known ground points (xy) ``lo`` to ``hi`` metres from ``at`` that clear every obstacle by the wide margin.

    The places `_approach_point` and `_viewpoint` choose from to look again.
    """
    xy = world.traversable_xyz[:, :2]
    dist = np.hypot(xy[:, 0] - at[0], xy[:, 1] - at[1])
    near = np.ascontiguousarray(xy[(dist >= lo) & (dist <= hi)])
    tree = world.obstacle_tree()
    if near.shape[0] == 0 or len(tree) == 0:
        return near
    return near[tree.nearest_distance(near) >= p.robot_radius + p.margin + p.extra_margin]


def _viewpoint(world: TraversabilityMap, goal: np.ndarray, here: np.ndarray, p: LoopParams, blind: float = 4.0,
               view: tuple[float, float] = (4.5, 6.5), min_move: float = 1.0) -> np.ndarray | None:
    """Where to look at an unseen goal from when the robot stands too close to see it, or None.

    The ground within about 4 m of a spinning LiDAR is never seen (`TraversabilityMap.add_blind_zone`),
    so a goal that no scan has shown yet and that lies within ``blind`` of the robot stays unseen
    however long the robot waits there. The robot backs off to the known ground ``view`` metres from
    the goal nearest to it, clear by the wide margin, and looks again. None when the goal is farther
    than ``blind``, or no such ground lies ``min_move`` or more away.
    """
    if math.hypot(*(goal - here)) > blind:
        return None
    near = _clear_ground(world, goal, view[0], view[1], p)
    away = np.hypot(near[:, 0] - here[0], near[:, 1] - here[1])
    far_enough = away >= min_move
    if not np.any(far_enough):
        return None
    return near[far_enough][int(np.argmin(away[far_enough]))].astype(np.float64)


_VISITED_REACH = 3.0
"""Exploration leaves out tree nodes this close (m) to where the robot has been (`_toward_goal`)."""


def _frontier_plan(world: TraversabilityMap, state: Pose, goal: np.ndarray, p: LoopParams, result: dict[str, Any],
                   seed: int, limits: tuple[float, float, float, float] | None, max_steps: int,
                   visited: np.ndarray) -> tuple[_Plan | None, float, int]:
    """The last resort when `_plan_checked` found nothing: a partial plan to the frontier (`_toward_goal`).

    Used only where the loop would otherwise stop (no explored node nearer the goal, every attempt
    on the iteration cap), so every task that did not stop there drives as before. The tree is the
    last attempt's; the plan to the frontier node is shortcut with the wide margin, and driven with
    the first look-ahead whose predicted trajectory keeps ``r + fallback_margin``.
    Returns (the plan or None, planning seconds, nodes expanded).
    """
    here = np.array([state.x, state.y])
    toward = _toward_goal(result, goal, here, world, p.robot_radius + p.check_margin + p.extra_margin,
                          visited=visited, frontier_probe=p.frontier_probe)
    if toward is None:
        return None, 0.0, 0
    path = toward
    t0 = time.perf_counter()
    sub = _plan(world, here, path[-1, :2], p, seed, p.margin + p.extra_margin, True, _bounds(world, limits, here, path[-1, :2]))
    secs, nodes = time.perf_counter() - t0, int(sub["nodes_expanded"])
    if sub["success"]:
        path = np.asarray(sub["path"], dtype=np.float64)
    for ctrl in [p.controller, *_tight_controllers(p)]:
        ahead = _predict(state, path[:, :2], goal, ctrl, max_steps=max_steps, partial=True)
        slack = _trajectory_slack(world, ahead, p, path[-1, :2])
        if slack >= p.fallback_margin - p.check_margin:
            return _Plan(path, True, slack, result, ctrl), secs, nodes
    return None, secs, nodes


def _toward_goal(result: dict[str, Any], goal: np.ndarray, here: np.ndarray, world: TraversabilityMap | None = None,
                 clearance: float = 0.0, min_gain: float = 1.0, visited: np.ndarray | None = None,
                 frontier_probe: float = 0.0) -> np.ndarray | None:
    """The tree path to the explored node nearest the goal, if it gets at least ``min_gain`` m closer; else a frontier's.

    Only nodes at least ``clearance`` from the ``world``'s obstacles count: the explored node nearest
    the goal usually stands at the frontier, pressed against the obstacle that stopped the tree, where
    the controller's trajectory (which cuts the tree's corners) would not stay clear.

    Nodes within 3 m of a place in ``visited`` do not count either (where the robot has looked from
    already). When no node gets closer (the robot stands behind a wall, the goal beyond it), and
    ``frontier_probe`` > 0, the path goes to the frontier node (`_frontier_node`) with the least tree
    path plus straight distance to the goal instead: the way round.
    """
    nodes, parents = np.asarray(result["tree_nodes"]), np.asarray(result["tree_parents"])
    if nodes.shape[0] < 2:
        return None
    d = np.hypot(nodes[:, 0] - goal[0], nodes[:, 1] - goal[1])
    if world is not None and clearance > 0:
        tree = world.obstacle_tree()
        if len(tree):
            d = np.where(tree.nearest_distance(np.ascontiguousarray(nodes[:, :2])) >= clearance, d, np.inf)
    if visited is not None and len(visited):
        # Heading back to where it has been undid the way round: task 87 swung between a frontier
        # and a node by its old place until the re-plan cap.
        d = np.where(_core.KdTree(np.ascontiguousarray(visited, dtype=np.float64)).nearest_distance(
            np.ascontiguousarray(nodes[:, :2])) > _VISITED_REACH, d, np.inf)
    best = int(np.argmin(d))
    if d[best] > math.hypot(*(goal - here)) - min_gain:
        if world is None or frontier_probe <= 0:
            return None
        found = _frontier_node(nodes, parents, d, world, None, frontier_probe)  # d excludes visited already
        if found is None:
            return None
        best = found
    chain = [best]
    while parents[chain[-1]] >= 0 and len(chain) <= nodes.shape[0]:
        chain.append(int(parents[chain[-1]]))
    xy = nodes[chain[::-1], :2]
    return np.column_stack([xy, np.zeros(len(xy))])


def _frontier_node(nodes: np.ndarray, parents: np.ndarray, to_goal: np.ndarray, world: TraversabilityMap,
                   visited: np.ndarray | None, probe: float, min_unknown: int = 3) -> int | None:
    """The tree node on the edge of the known ground with the least tree path + ``to_goal``, or None.

    On the edge: at least ``min_unknown`` of eight points ``probe`` metres around it have no support.
    Nodes within `_VISITED_REACH` of a ``visited`` place are left out (the robot looked from there
    already), and so are those whose ``to_goal`` is inf (too close to an obstacle).
    """
    cost = np.zeros(nodes.shape[0])
    for i in range(1, nodes.shape[0]):  # parents precede their children
        j = int(parents[i])
        if 0 <= j < i:
            cost[i] = cost[j] + math.hypot(nodes[i, 0] - nodes[j, 0], nodes[i, 1] - nodes[j, 1])
        else:
            cost[i] = math.inf
    ok = np.isfinite(to_goal) & np.isfinite(cost)
    if visited is not None and len(visited):
        ok &= _core.KdTree(np.ascontiguousarray(visited, dtype=np.float64)).nearest_distance(
            np.ascontiguousarray(nodes[:, :2])) > _VISITED_REACH
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = nodes[idx, None, :2] + probe * np.stack([np.cos(ang), np.sin(ang)], axis=1)[None]
    unknown = np.isnan(world.support().query(np.ascontiguousarray(ring.reshape(-1, 2)))).reshape(idx.size, 8).sum(axis=1)
    idx = idx[unknown >= min_unknown]
    if idx.size == 0:
        return None
    return int(idx[np.argmin(cost[idx] + to_goal[idx])])


def _next_vertex(path_xy: np.ndarray, progress: float) -> int:
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return min(len(path_xy) - 1, int(np.searchsorted(cum, progress, side="right")))


def _clearance(traj_xy: np.ndarray, truth_xy: np.ndarray, truth_cls: np.ndarray,
               dropped: list[float] | None) -> tuple[float, int | None, list[float] | None]:
    """Smallest distance from the trajectory to a ground-truth obstacle point or the dropped rock, its class and xy.

    The dropped rock is class 23 (rock); its xy is the rock's centre.
    """
    best, cls, where = math.inf, None, None
    if truth_xy.shape[0]:
        idx, dist = _core.KdTree(np.ascontiguousarray(truth_xy)).knn(np.ascontiguousarray(traj_xy), 1)
        i = int(np.argmin(dist[:, 0]))
        best, cls = float(dist[i, 0]), int(truth_cls[idx[i, 0]])
        where = [float(v) for v in truth_xy[idx[i, 0]]]
        if os.environ.get("TENEXT_NAV_DEBUG"):
            print(f"min clearance {best:.3f} m at trajectory step {i} {traj_xy[i].tolist()} (class {cls})")
    if dropped is not None:
        d = np.hypot(traj_xy[:, 0] - dropped[0], traj_xy[:, 1] - dropped[1]) - dropped[2]
        if float(d.min()) < best:
            best, cls, where = float(d.min()), 23, [float(dropped[0]), float(dropped[1])]
    return best, cls, where


def _drop_on_path(scene: Any, path_xy: np.ndarray, state: Pose, sense_in: float = 2.0) -> list[float] | None:
    """Place a 0.6 m rock on the path 5 m beyond where the robot senses next; returns (x, y, radius).

    The robot senses next ``sense_in`` metres along the path (on a short path the rock lands 4 to 5 m
    beyond that).

    The rock appears after the scan the current plan was made from, so the next scan is the first that can
    see it; 5 m ahead of that scan it is well in view, whereas a rock 3 m ahead of it would stand in the
    sensor's blind zone (the lowest beam passes 0.3 m above the ground 3 m out) and only its top would show.
    """
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < sense_in + 6.0:
        return None
    s = min(sense_in + 5.0, cum[-1] - 2.0)
    i = int(np.searchsorted(cum, s) - 1)
    f = (s - cum[i]) / max(seg[i], 1e-9)
    x, y = path_xy[i] + f * (path_xy[i + 1] - path_xy[i])
    z = float(scene.ground(np.array(x), np.array(y)))
    radius = 0.6
    scene.objects.ellipsoids.append((np.array([x, y, z]), np.array([radius, radius, 0.7]), 23))  # class 23: rock
    return [float(x), float(y), radius]
