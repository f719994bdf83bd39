"""``python -m tenext.navigate``: plan a path over a classified scan and drive a simulated robot along it.

    python -m tenext.navigate cloud.bin --goal 20 5 --out nav/          # classify with the shipped model
    python -m tenext.navigate cloud.bin --goal 20 5 --labels cloud.label --out nav/   # ground-truth classes
    python -m tenext.navigate --goal 18 -6 --out nav/ --scene-seed 3    # a simulated scene, closed loop

With a file, the scan is classified once (the network, the geometric baseline with --model
geometric, or the ground truth with --labels), RRT plans from --start to --goal with the robot radius
plus a 0.15 m tracking margin, and the Lyapunov controller drives a unicycle along the path; the
driven trajectory is checked against the obstacles with the radius alone. Without a file the robot
drives in a simulated scene and re-senses every 2 m (ray-cast from its pose, classified by the
network; patches of lost rays, such as water, count as hazards), re-planning when its path or the
controller's predicted trajectory along it is no longer clear (`tenext.nav.closed_loop`). DIR
receives navigation.png (classes from above, RRT tree, path, trajectory) and summary.json (success,
path, trajectory, path_length_m, plan_time_s, nodes_expanded, control_steps, min_clearance_m, replans).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, cast

import numpy as np

__all__ = ["main"]

_PROG = "tenext.navigate"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tenext.navigate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scan", nargs="?", help="a scan file (any format tenext.infer reads); none: a simulated scene")
    ap.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"), required=True)
    ap.add_argument("--start", type=float, nargs="+", metavar="V", default=[0.0, 0.0], help="X Y [YAW] (default 0 0 0)")
    ap.add_argument("--out", type=Path, default=Path("tenext-nav"))
    ap.add_argument("--labels", type=Path, help="ground-truth .label file instead of a model")
    ap.add_argument("--label-map", default="semantickitti",
                    help="semantickitti / rellis (raw class ids), binary (tenext.infer's .label output), synthetic, or a YAML")
    ap.add_argument("--model", choices=["tenext", "tenext-sim", "geometric"], default="tenext")
    ap.add_argument("--weights", help="a checkpoint instead of the shipped weights")
    ap.add_argument("--threshold", type=float, default=None,
                    help="traversability below which a point is an obstacle (default for a network: the checkpoint's, "
                         "at least 0.7, tenext.nav.world.DRIVING_THRESHOLD; higher is more cautious)")
    ap.add_argument("--robot-radius", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0, help="RRT seed")
    ap.add_argument("--scene-seed", type=int, default=0, help="simulated scene when no scan is given")
    ap.add_argument("--drop-obstacle", action="store_true", help="simulated scene: drop a rock onto the path while driving")
    ap.add_argument("--height-band", type=float, nargs=2, metavar=("ZMIN", "ZMAX"),
                    help="only non-traversable points this high above the local ground are obstacles")
    ap.add_argument("--k-v", type=float, default=1.0)
    ap.add_argument("--k-w", type=float, default=1.5)
    ap.add_argument("--v-max", type=float, default=1.0)
    ap.add_argument("--w-max", type=float, default=1.5)
    ap.add_argument("--max-iterations", type=int, default=20_000, help="RRT iteration cap")
    ap.add_argument("--threads", type=int, default=None)
    return ap


def _classifier(args: argparse.Namespace) -> tuple[Any, float]:
    """(points -> probabilities, threshold) for the chosen model."""
    from tenext.infer import predict
    from tenext.models import GeometricBaseline, load_default, load_model
    from tenext.nav.world import driving_threshold

    if args.model == "geometric" and not args.weights:
        g = GeometricBaseline()
        return (lambda pts: predict(pts, g)), 0.5 if args.threshold is None else args.threshold
    model = load_model(args.weights) if args.weights else load_default("sim" if args.model == "tenext-sim" else None)
    checkpoint_threshold = cast(float, model.threshold)  # set by load_model; nn.Module's attribute typing cannot say so
    threshold = driving_threshold(checkpoint_threshold) if args.threshold is None else args.threshold
    return (lambda pts: predict(pts, model)), threshold


def _static_task(args: argparse.Namespace, params: Any, start: tuple[float, float, float]) -> Any:
    """Plan and drive on one classified scan (no re-sensing: the scan is all there is)."""
    from tenext.data import load_label_map, read_label
    from tenext.data.formats import read_cloud_file
    from tenext.nav.closed_loop import TaskResult, plan_on_map
    from tenext.nav.controller import follow_path
    from tenext.nav.world import TraversabilityMap

    points = read_cloud_file(args.scan)
    if args.labels is not None:
        truth = load_label_map(args.label_map).binarize(read_label(args.labels, points.shape[0]))
        prob = np.where(truth < 0, np.nan, truth.astype(np.float32))
        threshold = 0.5
    else:
        classify, threshold = _classifier(args)
        prob = classify(points)
    world = TraversabilityMap(threshold=threshold, height_band=tuple(args.height_band) if args.height_band else None)
    world.add_scan(points[:, :3], prob, (0.0, 0.0))
    world.add_blind_zone((0.0, 0.0))
    if world.traversable_xyz.shape[0] == 0:
        raise ValueError(f"{args.scan}: no traversable point to drive on")
    lo, hi = world.traversable_xyz[:, :2].min(axis=0), world.traversable_xyz[:, :2].max(axis=0)
    gx, gy = args.goal
    if not (lo[0] <= gx <= hi[0] and lo[1] <= gy <= hi[1]):
        raise ValueError(f"goal ({gx:g}, {gy:g}) is outside the scan's traversable extent "
                         f"x {lo[0]:.1f}..{hi[0]:.1f}, y {lo[1]:.1f}..{hi[1]:.1f} m")
    t0 = time.perf_counter()
    plan = plan_on_map(world, np.asarray(start[:2]), np.array([gx, gy]), params, params.seed, params.margin, shortcut=True)
    plan_time = time.perf_counter() - t0
    if not plan["success"]:
        return TaskResult(False, f"no path: {plan['reason']}", [], [list(start[:2]) + [0.0]], 0.0, plan_time,
                          int(plan["nodes_expanded"]), 0, math.inf, 0, None, plan["tree_nodes"], plan["tree_parents"], world)
    path = np.asarray(plan["path"])
    tree = world.obstacle_tree()

    def hits(p0: Any, p1: Any) -> bool:
        a = np.array([[p0[0], p0[1]]])
        b = np.array([[p1[0], p1[1]]])
        return not bool(tree.segment_free(a, b, params.robot_radius)[0])

    run = follow_path(path[:, :2], start, params.controller, params.max_control_steps, collision_check=hits)
    states = np.asarray(run.states)
    z = world.support().query(np.ascontiguousarray(states[:, :2]))
    traj = np.column_stack([states[:, :2], np.nan_to_num(z, nan=0.0)])
    clearance = float(np.min(tree.nearest_distance(np.ascontiguousarray(states[:, :2])))) if len(world.obstacles_xy) else math.inf
    ok = bool(run.success) and clearance >= params.robot_radius
    reason = "goal" if ok else (run.reason if not run.success else f"collision (clearance {clearance:.3f} m)")
    return TaskResult(ok, reason, path.tolist(), traj.tolist(), float(plan["path_length"]), plan_time,
                      int(plan["nodes_expanded"]), int(run.steps), clearance, 0, None, plan["tree_nodes"],
                      plan["tree_parents"], world)


def main(argv: list[str] | None = None) -> int:
    """Run the tool; return 0 when the goal was reached, 1 when not (reported), 2 on bad input."""
    args = _parser().parse_args(argv)

    def fail(msg: str) -> int:
        print(f"{_PROG}: error: {msg}", file=sys.stderr)
        return 2

    from tenext.nav.closed_loop import LoopParams, run_task
    from tenext.nav.controller import ControllerParams

    if len(args.start) not in (2, 3):
        return fail("--start takes X Y or X Y YAW")
    start = (args.start[0], args.start[1], args.start[2] if len(args.start) == 3 else 0.0)
    values = [*start, *args.goal, args.robot_radius]
    if not all(math.isfinite(v) for v in values):
        return fail("--start, --goal and --robot-radius must be finite numbers")
    if args.robot_radius <= 0:
        return fail(f"--robot-radius must be > 0, got {args.robot_radius}")
    if args.threshold is not None and not 0.0 < args.threshold < 1.0:
        return fail(f"--threshold must be between 0 and 1, got {args.threshold}")
    try:
        ctrl = ControllerParams(k_v=args.k_v, k_w=args.k_w, v_max=args.v_max, w_max=args.w_max)
    except ValueError as e:
        return fail(f"controller gains: {e}")
    params = LoopParams(robot_radius=args.robot_radius, seed=args.seed, max_iterations=args.max_iterations,
                        height_band=tuple(args.height_band) if args.height_band else None, controller=ctrl)
    if args.threads:
        import tenext

        tenext.set_num_threads(args.threads)
    from tenext.data import ScanFileError
    from tenext.training import CheckpointError

    try:
        if args.scan:
            result = _static_task(args, params, start)
            title = f"{args.scan}"
        else:
            from tenext.data.synthetic import Scene

            classify, threshold = _classifier(args)
            params = LoopParams(**{**params.__dict__, "threshold": threshold})
            result = run_task(Scene(args.scene_seed), start, tuple(args.goal), classify, params,
                              drop_obstacle=args.drop_obstacle)
            title = f"simulated scene {args.scene_seed}, re-sensing every {params.resense_every:g} m"
    except (ScanFileError, CheckpointError, FileNotFoundError, ValueError, OverflowError) as e:
        return fail(str(e))
    from tenext._atomic import atomic_path
    from tenext.viz.nav import write_navigation_png

    world = result.world
    assert world is not None
    summary = {**result.summary(), "threshold": world.threshold, "obstacle_points": int(world.obstacles_xy.shape[0])}
    args.out.mkdir(parents=True, exist_ok=True)
    write_navigation_png(args.out / "navigation.png", world.traversable_xyz, world.planning_obstacles(),
                         tree_nodes=result.tree_nodes, tree_parents=result.tree_parents,
                         planned=np.asarray(result.path).reshape(-1, 3), driven=np.asarray(result.trajectory).reshape(-1, 3),
                         start=start[:2], goal=tuple(args.goal),
                         title=f"{title}\n{'reached' if result.success else 'failed'}: {result.reason}")
    with atomic_path(args.out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1, default=float))
    print(f"{'reached the goal' if result.success else 'did not reach the goal'} ({result.reason}); "
          f"path {result.path_length_m:.2f} m planned in {1e3 * result.plan_time_s:.1f} ms "
          f"({result.nodes_expanded} nodes), {result.control_steps} control steps, "
          f"min clearance {result.min_clearance_m:.2f} m, {result.replans} re-plans -> {args.out}")
    return 0 if result.success else 1


if __name__ == "__main__":
    from tenext._allocator import tune_allocator

    tune_allocator()  # the process entry point, not main(): see tenext._allocator
    raise SystemExit(main())
