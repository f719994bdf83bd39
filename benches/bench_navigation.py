"""The closed navigation loop over random tasks in simulated scenes (issue 5's closed-loop benchmark).

Each task: a scene (`tenext.data.synthetic.Scene`), a start on open ground (no ground-truth hazard
within 4 m: the sensor's blind zone at the start is the one place the robot cannot have seen) and a
goal 15 m or more away with no straight-line solution. A goal counts as reachable when an
independent 8-connected grid search over the scene's ground truth (0.1 m cells: the terrain's
surface classes plus every object's exact footprint but tree canopy, dilated by the robot disc) connects
start and goal. The robot classifies what it senses with the shipped network (never the ground
truth), re-senses every 2 m, and re-plans; in every fifth task a rock is dropped onto its path.
Obstacles are the non-traversable points up to 1.3 m above the local ground (``--height-band``): the
robot drives under tree canopy, as the ground truth's 1.5 m cut assumes.

Reports success among reachable goals, collisions (trajectory closer than r to a ground-truth
obstacle), re-plans, and driven length over the grid-search length. Targets: >= 95% of reachable
goals reached, zero collisions.

``--model truth`` classifies every return by its ground-truth class instead: what the loop itself
reaches when the classifier makes no mistake (a diagnostic row, not the target).

    python benches/bench_navigation.py [--tasks 100] [--seed 0] [--model tenext|tenext-sim|geometric|truth] [--workers 2]
        [--only K ...] [--max-replans 80]
"""

from __future__ import annotations

import argparse
import math
import signal
import statistics
import time
import traceback
from collections.abc import Iterator
from typing import Any

import numpy as np
from tenext import _core
from tenext.data.synthetic import CELL, CLASSES, TRAVERSABLE, Scene, Sensor
from tenext.nav.closed_loop import LoopParams, run_task

R = 0.3


def free_grid(scene: Scene, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(free mask over the scene's terrain cells, cell-centre axis) from the ground truth."""
    n = scene.n
    axis = np.linspace(-scene.params.half_size, scene.params.half_size, n)
    hazard = ~np.isin(scene.surface, list(TRAVERSABLE))
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    obst = [np.column_stack([gx[hazard], gy[hazard]]), scene.footprint_points(CELL)]  # exact shapes, not bounding discs
    tree = _core.KdTree(np.ascontiguousarray(np.vstack(obst)))
    cells = np.ascontiguousarray(np.column_stack([gx.ravel(), gy.ravel()]))
    free = (tree.nearest_distance(cells) >= radius).reshape(n, n)
    return free, axis


def grid_path_length(free: np.ndarray, axis: np.ndarray, start: np.ndarray, goal: np.ndarray) -> float:
    """8-connected shortest path length (m) between two cells over ``free`` (inf when disconnected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    def cell(p: np.ndarray) -> tuple[int, int]:
        return int(np.rint((p[0] - axis[0]) / CELL)), int(np.rint((p[1] - axis[0]) / CELL))

    (si, sj), (gi, gj) = cell(start), cell(goal)
    lo_i, hi_i = max(0, min(si, gi) - 150), min(free.shape[0], max(si, gi) + 151)
    lo_j, hi_j = max(0, min(sj, gj) - 150), min(free.shape[1], max(sj, gj) + 151)
    sub = free[lo_i:hi_i, lo_j:hi_j]
    h, w = sub.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, wts = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        j0, j1 = max(0, -dj), w - max(0, dj)
        a, b = sub[: h - di, j0:j1], sub[di:, j0 + dj:j1 + dj]
        ia, ib = idx[: h - di, j0:j1], idx[di:, j0 + dj:j1 + dj]
        ok = a & b
        rows.append(ia[ok])
        cols.append(ib[ok])
        wts.append(np.full(int(ok.sum()), CELL * math.hypot(di, dj)))
    g = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)).tocsr()
    s, t = idx[si - lo_i, sj - lo_j], idx[gi - lo_i, gj - lo_j]
    if not (sub.flat[s] and sub.flat[t]):
        return math.inf
    return float(dijkstra(g, directed=False, indices=s)[t])


def hit_context(scene: Scene, xy: list[float] | None, reach: float = 0.5) -> str:
    """Where a terrain hazard that was hit lies: beside a ditch, water or a step, or on a slope.

    The simulator labels the 0.1 m cells whose height gradient exceeds 25 degrees steep slope, so a
    ditch's or a pond's rim is a ring of steep-slope cells one or two wide; a hill's flank is a wide
    band. Tells the two apart: a rim hit says the hazard beside it was missed, a flank hit that the
    slope itself was.
    """
    if xy is None:
        return ""
    i, j = scene._cell(np.array(xy[0]), np.array(xy[1]))
    k = int(math.ceil(reach / CELL))
    di, dj = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
    disc = di**2 + dj**2 <= k * k
    ii = np.clip(int(i) + di[disc], 0, scene.n - 1)
    jj = np.clip(int(j) + dj[disc], 0, scene.n - 1)
    around = scene.surface[ii, jj]
    for cls, name in ((13, "a ditch"), (10, "water"), (12, "a step")):
        if np.any(around == cls):
            return f"beside {name}"
    return "on a slope" if float(np.mean(around == 11)) >= 0.4 else "on a slope's rim"


def sample_task(rng: np.random.Generator, scene: Scene, free: np.ndarray, axis: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """A start with no hazard within 4 m and a goal 15-25 m away, both free, with no straight-line solution."""
    half = scene.params.half_size - 12.0
    open4, _ = free_grid(scene, 4.0)
    for _ in range(200):
        start = rng.uniform(-half, half, 2)
        i, j = (np.rint((start - axis[0]) / CELL)).astype(int)
        if not open4[i, j]:
            continue
        ang, dist = rng.uniform(0, 2 * np.pi), rng.uniform(15.0, 25.0)
        goal = start + dist * np.array([np.cos(ang), np.sin(ang)])
        gi, gj = (np.rint((goal - axis[0]) / CELL)).astype(int)
        if not (0 <= gi < free.shape[0] and 0 <= gj < free.shape[1] and free[gi, gj]):
            continue
        line = start + np.linspace(0, 1, 400)[:, None] * (goal - start)
        li, lj = (np.rint((line - axis[0]) / CELL)).astype(int).T
        if free[li, lj].all():
            continue  # a straight line would do: not a planning task
        return start, goal
    return None


_CLASSIFY: Any = None
_THRESHOLD = 0.5
_TRUTH = "truth"
_USE_TRUTH = False


class LabelledScene:
    """A scene that remembers its last scan's classes, so that a classifier can read them back.

    The ground-truth row: ``run_task`` senses through ``scan`` and classifies the points it just
    got, so the classes of the last scan are those of the points being classified.
    """

    def __init__(self, scene: Scene) -> None:
        from tenext.data.labels import load_label_map

        self._scene = scene
        self._to_binary = load_label_map("synthetic").binarize
        self._last: np.ndarray | None = None

    def scan(self, sensor: Sensor | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
             seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        points, classes = self._scene.scan(sensor, pose=pose, seed=seed)
        self._last = classes
        return points, classes

    def classify(self, points: np.ndarray) -> np.ndarray:
        """1.0 for a return of a traversable class, 0.0 for any other (unlabelled and water included)."""
        if self._last is None or self._last.shape[0] != points.shape[0]:
            raise RuntimeError("classify() must follow scan() on the same points")
        return np.where(self._to_binary(self._last) == 1, 1.0, 0.0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._scene, name)


def _init_worker(model: str, threshold: float | None, threads: int, weights: str | None = None) -> None:
    """Load the classifier once per process (workers are spawned: no torch state crosses a fork)."""
    global _CLASSIFY, _THRESHOLD, _USE_TRUTH
    import tenext
    import torch
    from tenext.infer import predict
    from tenext.models import GeometricBaseline, load_default
    from tenext.models.pretrained import load_model
    from tenext.nav.world import driving_threshold

    tenext.tune_allocator()
    torch.set_num_threads(threads)
    tenext.set_num_threads(threads)
    _USE_TRUTH = model == _TRUTH
    if _USE_TRUTH:
        _CLASSIFY, _THRESHOLD = None, 0.5  # each task classifies through its own LabelledScene
    elif model == "geometric":
        g = GeometricBaseline()
        _CLASSIFY, _THRESHOLD = (lambda pts: predict(pts, g)), 0.5
    else:
        net = load_model(weights) if weights else load_default("sim" if model == "tenext-sim" else None)
        _CLASSIFY, _THRESHOLD = (lambda pts: predict(pts, net)), driving_threshold(float(net.threshold))
    if threshold is not None:
        _THRESHOLD = threshold


Task = tuple[int, int, Scene, np.ndarray, np.ndarray, float, float]


def _tasks(args: argparse.Namespace) -> Iterator[Task]:
    """(task number, scene seed, scene, start, goal, yaw, grid length), drawn in order from ``--seed`` whatever
    ``--only`` keeps. The scene travels to the worker with its task, so it is built once."""
    rng = np.random.default_rng(args.seed)
    for k in range(args.tasks):
        scene_seed = int(rng.integers(0, 10_000))
        scene = Scene(scene_seed)
        free, axis = free_grid(scene, R)
        task = sample_task(rng, scene, free, axis)
        if task is None:
            continue
        start, goal = task
        yaw = float(rng.uniform(-np.pi, np.pi))
        if args.only is not None and k not in args.only:
            continue
        yield k, scene_seed, scene, start, goal, yaw, grid_path_length(free, axis, start, goal)


def _run_one(job: tuple[Task, dict[str, Any]]) -> tuple[tuple, str]:
    """One closed-loop task, with the command line's `LoopParams` fields: (summary row, printed line)."""
    (k, scene_seed, scene, start, goal, yaw, grid_len), loop = job
    reachable = math.isfinite(grid_len)
    t0 = time.perf_counter()
    classify = _CLASSIFY
    if _USE_TRUTH:
        scene = LabelledScene(scene)
        classify = scene.classify
    try:
        res = run_task(scene, (float(start[0]), float(start[1]), yaw), tuple(goal), classify,
                       LoopParams(threshold=_THRESHOLD, seed=k, **loop),
                       sensor=Sensor(max_range=30.0), drop_obstacle=k % 5 == 0)
    except Exception as e:  # noqa: BLE001 - a bug in one task must not cost the whole run; reported and counted
        traceback.print_exc()
        return (reachable, False, False, 0, None, None, True), f"{k:>4} {scene_seed:>5} {reachable!s:>5} ERROR {type(e).__name__}: {e}"
    secs = time.perf_counter() - t0
    traj = np.asarray(res.trajectory)[:, :2]
    driven = float(np.sum(np.linalg.norm(np.diff(traj, axis=0), axis=1))) if len(traj) > 1 else 0.0
    collided = res.min_clearance_m < R
    hit = CLASSES.get(res.collision_class, str(res.collision_class)) if collided else None
    if collided and res.dropped_obstacle is not None and res.collision_class == 23:
        hit = "rock (dropped or not)"
    if collided and res.collision_class == 11:
        hit = f"{hit} {hit_context(scene, res.collision_xy)}"
    row = (reachable, res.success, collided, res.replans, driven / grid_len if reachable and res.success else None, hit, False)
    ratio = f"{driven / grid_len:6.2f}" if reachable and res.success else "     -"
    line = (f"{k:>4} {scene_seed:>5} {reachable!s:>5} {res.success!s:>3} {collided!s:>4} {res.replans:>7} {driven:>7.1f} "
            f"{grid_len:>6.1f} {ratio} {res.min_clearance_m:>6.2f} {secs:>6.1f}  {res.reason[:60]}"
            f"{f' ({hit})' if hit else ''}")
    return row, line


def _exit_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM as SystemExit: `main` then terminates its worker pool instead of leaving the workers running."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", type=int, nargs="+", metavar="K",
                    help="run only these task numbers (the same tasks as in the full run: every task is still drawn)")
    ap.add_argument("--model", choices=["tenext", "tenext-sim", "geometric", _TRUTH], default="tenext")
    ap.add_argument("--weights", default=None, help="a training checkpoint instead of the shipped weights")
    ap.add_argument("--threshold", type=float, default=None,
                    help="probability below which a point is an obstacle (default: the checkpoint's, at least "
                         "tenext.nav.world.DRIVING_THRESHOLD, as python -m tenext.navigate drives)")
    ap.add_argument("--height-band", type=float, nargs=2, default=(-10.0, 1.3), metavar=("ZMIN", "ZMAX"),
                    help="non-traversable points this high above the local ground are obstacles (default -10 1.3)")
    ap.add_argument("--revise-cell", type=float, default=LoopParams.revise_cell,
                    help="cell (m) in which a closer look drops obstacles a farther one left (0: never; default %(default)s)")
    ap.add_argument("--revise-floor", type=float, default=LoopParams.revise_floor,
                    help="a look from within this range (m) also counts as closer (0: off; default %(default)s)")
    ap.add_argument("--revise-reach", type=float, default=LoopParams.revise_reach,
                    help="a closer look's traversable return this near (m) an obstacle point also overrules it, "
                         "whatever the cell (0: off; default %(default)s)")
    ap.add_argument("--max-iterations", type=int, default=LoopParams.max_iterations,
                    help="the planner's iteration cap per plan (default %(default)s)")
    ap.add_argument("--max-replans", type=int, default=LoopParams.max_replans,
                    help="re-plans per task before the loop gives up (default %(default)s)")
    ap.add_argument("--step-height", type=float, default=LoopParams.step_height,
                    help="floor cells this much (m) above or below a neighbour are obstacles (0: off; default %(default)s)")
    ap.add_argument("--step-flat", type=float, default=LoopParams.step_flat,
                    help="a step counts only where its higher cell's returns lie within this height (m) of one another "
                         "(0: any; default %(default)s)")
    ap.add_argument("--step-returns", type=int, default=LoopParams.step_returns,
                    help="...and number at least this many (default %(default)s)")
    ap.add_argument("--frontier-probe", type=float, default=LoopParams.frontier_probe,
                    help="where the loop would stop, explore the frontier: unknown ground this far (m) around a tree "
                         "node (0: off; default %(default)s)")
    ap.add_argument("--workers", type=int, default=1,
                    help="tasks run in this many processes at once, one thread each (default 1: one process, 2 threads)")
    args = ap.parse_args(argv)
    band = (float(args.height_band[0]), float(args.height_band[1]))
    workers = max(1, args.workers)
    init = (args.model, args.threshold, 1 if workers > 1 else 2, args.weights)
    loop = dict(height_band=band, revise_cell=args.revise_cell, revise_floor=args.revise_floor, revise_reach=args.revise_reach,
                max_iterations=args.max_iterations, max_replans=args.max_replans, step_height=args.step_height,
                step_flat=args.step_flat, step_returns=args.step_returns,
                frontier_probe=args.frontier_probe)
    jobs = ((task, loop) for task in _tasks(args))
    pool = None
    if workers > 1:
        import multiprocessing

        signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that `kill` runs the clean-up below

        pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=init)
        results: Iterator[tuple[tuple, str]] = pool.imap(_run_one, jobs)
    else:
        _init_worker(*init)
        results = map(_run_one, jobs)
    threshold = f"{args.threshold:.3f}" if args.threshold is not None else "the checkpoint's, at least the driving threshold"
    if args.model == _TRUTH:
        threshold = "none: ground-truth classes"
    print(f"# closed loop, model {args.weights or args.model} (threshold {threshold}), "
          f"robot radius {R} m, re-sense every 2 m, sensor range 30 m, revise cell {args.revise_cell} m "
          f"(floor {args.revise_floor} m, reach {args.revise_reach} m), "
          f"step height {args.step_height} m (flat top {args.step_flat} m, {args.step_returns} returns), frontier probe {args.frontier_probe} m, "
          f"at most {args.max_replans} re-plans, {workers} worker(s)")
    print(f"{'task':>4} {'scene':>5} {'reach':>5} {'ok':>3} {'coll':>4} {'replans':>7} {'driven':>7} {'grid':>6} "
          f"{'ratio':>6} {'clear':>6} {'s':>6}  reason (class hit)")
    rows = []
    try:
        for row, line in results:
            rows.append(row)
            print(line, flush=True)
    except BaseException:
        if pool is not None:
            pool.terminate()  # a spawned worker is no child of the shell: stopping the bench must stop it too
        raise
    if pool is not None:
        pool.close()
        pool.join()
    reach = [r for r in rows if r[0]]
    ok = [r for r in reach if r[1]]
    ratios = [r[4] for r in ok if r[4] is not None]
    print(f"\n{len(rows)} tasks, {len(reach)} reachable; reached {len(ok)}/{len(reach)} "
          f"({100 * len(ok) / max(1, len(reach)):.0f}%, target >= 95%); collisions {sum(r[2] for r in rows)} (target 0); "
          f"median re-plans {statistics.median([r[3] for r in rows]) if rows else 0}; "
          f"median driven / grid length {statistics.median(ratios) if ratios else float('nan'):.2f}")
    hits = [r[5] for r in rows if r[2]]
    if hits:
        print("collisions by ground-truth class hit: " + ", ".join(f"{c} {hits.count(c)}" for c in sorted(set(hits))))
    errors = sum(r[6] for r in rows)
    if errors:
        print(f"{errors} task(s) stopped on an error (counted as not reached; tracebacks above)")
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
