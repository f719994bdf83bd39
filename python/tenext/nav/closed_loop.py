"""The closed navigation loop on a simulated scene: sense, classify, plan, drive, re-sense, re-plan.

Every ``resense_every`` metres driven the robot ray-casts the scene again from its pose
(`tenext.data.synthetic`, range capped at ``sensor.max_range``, with occlusion), classifies the new
scan with the given classifier (the network, never the ground truth), merges it into its map and
re-plans when the rest of its path fails the swept check. Optionally an obstacle is dropped onto the
path ahead during the drive, which only the next scan reveals. The driven trajectory is checked
against the scene's ground truth with the robot radius ``r`` (no tracking margin).

Classification is a callable, so this module needs no torch; `tenext.navigate` passes the model.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tenext import _core
from tenext.nav.controller import ControllerParams, Pose, control, lookahead_target, unicycle_step
from tenext.nav.world import TraversabilityMap, to_world

__all__ = ["LoopParams", "TaskResult", "ground_truth_obstacles", "run_task"]

Classifier = Callable[[np.ndarray], np.ndarray]
"""Sensor-frame points (N, 4) -> traversability probability per point (NaN = unclassified)."""


@dataclass(frozen=True)
class LoopParams:
    """Knobs of the closed loop (planner and controller defaults from DESIGN.md section 7)."""

    robot_radius: float = 0.3
    margin: float = 0.15
    step: float = 0.5
    goal_bias: float = 0.05
    max_iterations: int = 20_000
    seed: int = 0
    shortcut: bool = True
    resense_every: float = 2.0
    max_replans: int = 30
    max_control_steps: int = 6_000
    threshold: float = 0.5
    height_band: tuple[float, float] | None = None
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

    def summary(self) -> dict[str, Any]:
        """The JSON-ready dict (no arrays)."""
        keys = ("success", "reason", "path", "trajectory", "path_length_m", "plan_time_s", "nodes_expanded", "control_steps",
                "min_clearance_m", "replans", "dropped_obstacle")
        return {k: getattr(self, k) for k in keys}


def ground_truth_obstacles(labels_to_binary: Callable[[np.ndarray], np.ndarray], points_world: np.ndarray,
                           classes: np.ndarray, ground_z: np.ndarray, max_height: float = 1.5) -> np.ndarray:
    """The xy of a scan's ground-truth non-traversable points below ``max_height`` above the true ground.

    The height cut leaves out tree canopy, which overhangs traversable ground the robot may drive under.
    """
    truth = labels_to_binary(classes)
    low = np.asarray(points_world)[:, 2] - ground_z < max_height
    return np.asarray(points_world)[(truth == 0) & low][:, :2]


def _plan(world: TraversabilityMap, start: np.ndarray, goal: np.ndarray, p: LoopParams, seed: int) -> dict[str, Any]:
    """RRT on the current map; when the robot has drifted inside the tracking margin, plan with the bare radius."""
    for margin in (p.margin, 0.0):
        result = _core.plan_rrt(np.ascontiguousarray(world.obstacles_xy), np.ascontiguousarray(world.traversable_xyz),
                                (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])),
                                robot_radius=p.robot_radius, margin=margin, step=p.step, goal_bias=p.goal_bias,
                                goal_tolerance=p.controller.goal_tolerance, max_iterations=p.max_iterations, seed=seed,
                                shortcut=p.shortcut, sensor_origin=world.sensor_xy)
        if result["success"] or not str(result["reason"]).startswith("start is in collision"):
            break
    return result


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
    world = TraversabilityMap(threshold=p.threshold, height_band=p.height_band)
    truth_xy = [np.zeros((0, 2))]
    goal_xy = np.asarray(goal, dtype=np.float64)

    def sense(pose: Pose) -> None:
        pts, cls = scene.scan(sensor, pose=(pose.x, pose.y, pose.psi))
        z0 = float(scene.ground(np.array(pose.x), np.array(pose.y))) + sensor.height
        pw = to_world(pts, (pose.x, pose.y, pose.psi), z0)
        world.add_scan(pw, classify(pts), (pose.x, pose.y))
        world.add_blind_zone((pose.x, pose.y))
        truth_xy.append(ground_truth_obstacles(to_binary, pw, cls, scene.ground(pw[:, 0], pw[:, 1])))

    state = Pose(*map(float, start))
    sense(state)
    plan_time, nodes, replans, steps = 0.0, 0, 0, 0
    trajectory = [[state.x, state.y, float(scene.ground(np.array(state.x), np.array(state.y)))]]
    dropped: list[float] | None = None
    result: dict[str, Any] = {}
    path = np.zeros((0, 3))
    reason = "max_steps"
    success = False
    while replans <= p.max_replans:
        t0 = time.perf_counter()
        target = _known_goal(world, goal_xy)
        result = _plan(world, np.array([state.x, state.y]), target, p, p.seed + replans)
        plan_time += time.perf_counter() - t0
        nodes += int(result["nodes_expanded"])
        partial = not result["success"] or bool(np.any(target != goal_xy))
        if partial:
            # Receding horizon: the goal lies in space not seen yet (unknown is not free), so drive to
            # the explored node nearest to it, look again, and plan again.
            frontier = (np.asarray(result["path"], dtype=np.float64) if result["success"]
                        else _toward_goal(result, goal_xy, np.array([state.x, state.y])))
            if frontier is None:
                reason = f"no path: {result['reason']}"
                break
            path = frontier
        else:
            path = np.asarray(result["path"], dtype=np.float64)
        path_xy = path[:, :2]
        if drop_obstacle and dropped is None and not partial and path.shape[0] >= 2:
            dropped = _drop_on_path(scene, path_xy, state)
        progress, since_sense, need_replan = 0.0, 0.0, False
        while steps < p.max_control_steps:
            look = lookahead_target(path_xy, (state.x, state.y), p.controller.lookahead, progress=progress,
                                    max_advance=p.controller.lookahead)
            progress = look.progress
            if math.hypot(goal_xy[0] - state.x, goal_xy[1] - state.y) <= p.controller.goal_tolerance:
                success, reason = True, "goal"
                break
            if partial and math.hypot(path_xy[-1, 0] - state.x, path_xy[-1, 1] - state.y) <= p.controller.goal_tolerance:
                sense(state)
                need_replan = True
                break
            cmd = control(state, look.target, p.controller)
            nxt = unicycle_step(state, cmd.v, cmd.w, p.controller.dt)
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
        if success or not need_replan:
            break
        replans += 1
    else:
        reason = "too many re-plans"
    traj = np.asarray(trajectory)
    truth = np.vstack(truth_xy)
    clearance = _clearance(traj[:, :2], truth, scene, dropped)
    if success and clearance < p.robot_radius:
        success, reason = False, f"collision (clearance {clearance:.3f} m < r = {p.robot_radius} m)"
    return TaskResult(success, reason, path.tolist(), traj.tolist(), float(result.get("path_length", 0.0)), plan_time, nodes,
                      steps, clearance, replans, dropped, result.get("tree_nodes"), result.get("tree_parents"), world)


def _known_goal(world: TraversabilityMap, goal: np.ndarray) -> np.ndarray:
    """The goal if the map supports it, else the supported traversable point nearest to it (a sub-goal)."""
    if not np.isnan(world.support().query(goal.reshape(1, 2))[0]):
        return goal
    xy = world.traversable_xyz[:, :2]
    return xy[int(np.argmin(np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1])))].astype(np.float64)


def _toward_goal(result: dict[str, Any], goal: np.ndarray, here: np.ndarray, min_gain: float = 1.0) -> np.ndarray | None:
    """The tree path to the explored node nearest the goal, if it gets at least ``min_gain`` m closer; else None."""
    nodes, parents = np.asarray(result["tree_nodes"]), np.asarray(result["tree_parents"])
    if nodes.shape[0] < 2:
        return None
    d = np.hypot(nodes[:, 0] - goal[0], nodes[:, 1] - goal[1])
    best = int(np.argmin(d))
    if d[best] > math.hypot(*(goal - here)) - min_gain:
        return None
    chain = [best]
    while parents[chain[-1]] >= 0 and len(chain) <= nodes.shape[0]:
        chain.append(int(parents[chain[-1]]))
    xy = nodes[chain[::-1], :2]
    return np.column_stack([xy, np.zeros(len(xy))])


def _next_vertex(path_xy: np.ndarray, progress: float) -> int:
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return int(min(len(path_xy) - 1, np.searchsorted(cum, progress, side="right")))


def _clearance(traj_xy: np.ndarray, truth_xy: np.ndarray, scene: Any, dropped: list[float] | None) -> float:
    """Smallest distance from the trajectory to a ground-truth obstacle point or a dropped obstacle's disc."""
    best = math.inf
    if truth_xy.shape[0]:
        d = _core.KdTree(np.ascontiguousarray(truth_xy)).nearest_distance(np.ascontiguousarray(traj_xy))
        best = float(np.min(d))
        if os.environ.get("TENEXT_NAV_DEBUG"):
            i = int(np.argmin(d))
            print(f"min clearance {best:.3f} m at trajectory step {i} {traj_xy[i].tolist()}")
    if dropped is not None:
        d = np.hypot(traj_xy[:, 0] - dropped[0], traj_xy[:, 1] - dropped[1]) - dropped[2]
        best = min(best, float(d.min()))
    return best


def _drop_on_path(scene: Any, path_xy: np.ndarray, state: Pose) -> list[float] | None:
    """Place a 0.6 m rock on the path 4-6 m ahead (along the path) of the robot; returns (x, y, radius)."""
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < 7.0:
        return None
    s = min(5.0, cum[-1] - 2.0)
    i = int(np.searchsorted(cum, s) - 1)
    f = (s - cum[i]) / max(seg[i], 1e-9)
    x, y = path_xy[i] + f * (path_xy[i + 1] - path_xy[i])
    z = float(scene.ground(np.array(x), np.array(y)))
    radius = 0.6
    scene.objects.ellipsoids.append((np.array([x, y, z]), np.array([radius, radius, 0.7]), 23))  # class 23: rock
    return [float(x), float(y), radius]
