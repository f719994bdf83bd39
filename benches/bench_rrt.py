"""RRT benchmark: tenext's Rust planner (``tenext._core.plan_rrt``) against OMPL's RRT, same maps, in ONE run.

    python benches/bench_rrt.py            # 10 scenes x 6 start/goal pairs (a few minutes at most on 2 cores)
    python benches/bench_rrt.py --quick    # 5 scenes x 2 pairs
    python benches/bench_rrt.py --scenes 0-19 --pairs-per-scene 5 --budget 1.0

Maps: ``Scene(seed).scan(Sensor(max_range=30.0))`` from the origin, moved to the world frame with
``tenext.nav.world.to_world``; obstacles = the ground-truth non-traversable points projected to xy,
support = the ground-truth traversable points (ignored classes dropped), both cut to the
40 x 40 m box around the sensor, which is also the sampling box of both planners. Start/goal pairs:
random 0.1 m grid cells that are collision free (robot radius 0.3 + margin 0.15) and supported, at
least 10 m apart and in the same 8-connected component of the free cells (scipy.ndimage; without
scipy the connectivity filter is skipped), so a failure is the planner's, not the map's.

Both planners: step 0.5 m (OMPL ``setRange``), goal bias 0.05 (``setGoalBias``), goal tolerance 0.3 m,
the same time budget (default 1 s; ours with no iteration cap). OMPL's state validity checker is a
Python callback on our ``KdTree.disc_free`` + ``Support.query`` (the "OMPL driven from Python" case)
and its motion check samples states at most r / 4 = 0.075 m apart
(``setStateValidityCheckingResolution`` as a fraction of the space's maximum extent). Our planner
checks edges exactly (swept disc) plus support samples every 0.25 m, and counts one check per node
and one per edge; OMPL's count is the number of callback calls. Like ours, an OMPL path that ends
within the tolerance is completed with the straight edge to the exact goal when that edge is free.
Every path (OMPL's and ours) is re-validated with the exact swept check ``segment_free`` at r + margin.
Shortcutting: ours ``shortcut=True`` (greedy, same seed: the raw path then shortcut); OMPL's
``PathSimplifier.reduceVertices`` (its vertex shortcutting; the bindings have no ``shortcutPath``) and,
for reference, ``simplifyMax``. Path lengths are 3-D polylines with z from the support at the vertices.
The planners alternate which runs first at every pair. Ratios are OMPL / tenext (> 1: tenext is better).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import tenext
from bench_spatial import check_build, fmt_ms, fmt_ratio, load_average, table
from tenext import _core
from tenext.data.labels import load_label_map
from tenext.data.synthetic import Scene, Sensor
from tenext.nav.world import to_world

ROBOT_R = 0.3
MARGIN = 0.15
R_PLAN = ROBOT_R + MARGIN
STEP = 0.5
GOAL_BIAS = 0.05
GOAL_TOL = 0.3
HALF = 20.0  # 40 x 40 m around the sensor
MIN_PAIR_DIST = 10.0
CELL = 0.1
OMPL_SPACING = ROBOT_R / 4  # checked spacing along OMPL motions, metres


# --------------------------------------------------------------------------- peers (optional)
def try_ompl(seed: int):
    try:
        from importlib.metadata import version

        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_ERROR)
        ou.RNG.setSeed(seed)  # before any OMPL sampler exists, or it is ignored
        return ob, og, version("ompl")
    except Exception as e:  # noqa: BLE001 - any import failure just means "not installed"
        print(f"# skipping OMPL: {type(e).__name__}: {e} (pip install ompl)")
        return None, None, None


def try_ndimage():
    try:
        from scipy import ndimage

        return ndimage
    except Exception as e:  # noqa: BLE001
        print(f"# scipy.ndimage missing ({type(e).__name__}: {e}): start/goal pairs are not filtered for connectivity")
        return None


# --------------------------------------------------------------------------- maps and pairs
def build_map(seed: int) -> dict:
    scene = Scene(seed)
    sensor = Sensor(max_range=30.0)
    pts, cls = scene.scan(sensor, pose=(0.0, 0.0, 0.0))
    z0 = float(scene.ground(np.array(0.0), np.array(0.0))) + sensor.height
    pw = to_world(pts, (0.0, 0.0, 0.0), z0)
    truth = load_label_map("synthetic").binarize(cls)
    pad = HALF + 1.0
    box = (np.abs(pw[:, 0]) <= pad) & (np.abs(pw[:, 1]) <= pad)
    obstacles = np.ascontiguousarray(pw[(truth == 0) & box, :2])
    traversable = np.ascontiguousarray(pw[(truth == 1) & box])
    return {"seed": seed, "obstacles": obstacles, "traversable": traversable, "tree": _core.KdTree(obstacles),
            "support": _core.Support(traversable, origin=(0.0, 0.0))}


def sample_pairs(m: dict, n_pairs: int, rng: np.random.Generator, ndimage) -> tuple[list, dict]:
    axis = np.arange(-HALF + CELL / 2, HALF, CELL)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    cells = np.ascontiguousarray(np.column_stack([gx.ravel(), gy.ravel()]))
    free = m["tree"].disc_free(cells, R_PLAN) & ~np.isnan(m["support"].query(cells))
    if ndimage is not None:
        labels, _ = ndimage.label(free.reshape(gx.shape), structure=np.ones((3, 3), bool))
        labels = labels.ravel()
    else:
        labels = np.where(free, 1, 0)
    free_idx = np.flatnonzero(free)
    stats = {"free_cells": int(free_idx.size), "rejected_disconnected": 0, "straight_line": 0}
    pairs = []
    for _ in range(1000 * n_pairs):
        if len(pairs) == n_pairs or free_idx.size < 2:
            break
        a, b = rng.choice(free_idx, 2, replace=False)
        if np.hypot(*(cells[a] - cells[b])) < MIN_PAIR_DIST:
            continue
        if labels[a] != labels[b]:
            stats["rejected_disconnected"] += 1
            continue
        start, goal = tuple(map(float, cells[a])), tuple(map(float, cells[b]))
        stats["straight_line"] += int(m["tree"].segment_free(cells[a][None], cells[b][None], R_PLAN)[0])
        pairs.append((start, goal))
    return pairs, stats


# --------------------------------------------------------------------------- path helpers
def path_length(m: dict, xy: np.ndarray) -> float:
    if xy.shape[0] < 2:
        return 0.0
    z = m["support"].query(np.ascontiguousarray(xy[:, :2]))
    p = np.column_stack([xy[:, :2], z])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def swept_ok(m: dict, xy: np.ndarray) -> bool:
    p = np.ascontiguousarray(xy[:, :2], dtype=np.float64)
    if p.shape[0] < 2:
        return True
    return bool(m["tree"].segment_free(np.ascontiguousarray(p[:-1]), np.ascontiguousarray(p[1:]), R_PLAN).all())


def clearance_deficit(m: dict, xy: np.ndarray, spacing: float = 0.002) -> float:
    """How far inside r + margin the path gets (0 when clear), from points every ``spacing`` metres along it."""
    pts = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:]):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / spacing)))
        t = np.arange(1, n + 1)[:, None] / n
        pts.append(a + t * (b - a))
    d = m["tree"].nearest_distance(np.ascontiguousarray(np.vstack(pts)))
    return max(0.0, R_PLAN - float(d.min()))


def complete_to_goal(m: dict, xy: np.ndarray, goal: tuple[float, float]) -> np.ndarray:
    """Append the exact goal when the path ends within the tolerance and the last edge is free (as ours does)."""
    g = np.asarray(goal, dtype=np.float64)
    if xy.shape[0] and np.hypot(*(xy[-1] - g)) > 0 and m["tree"].segment_free(xy[-1:], g[None], R_PLAN)[0]:
        return np.vstack([xy, g[None]])
    return xy


# --------------------------------------------------------------------------- planners
def run_ours(m: dict, start: tuple, goal: tuple, seed: int, budget: float, shortcut: bool, repeats: int) -> dict:
    """Plan ``repeats`` times with the same seed (the same search unless the budget fires); median time."""
    times, walls = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        res = _core.plan_rrt(m["obstacles"], m["traversable"], start, goal, robot_radius=ROBOT_R, margin=MARGIN, step=STEP,
                             goal_bias=GOAL_BIAS, goal_tolerance=GOAL_TOL, bounds=(-HALF, HALF, -HALF, HALF), max_iterations=0,
                             max_time=budget, seed=seed, shortcut=shortcut, sensor_origin=(0.0, 0.0))
        walls.append(time.perf_counter() - t)
        times.append(float(res["time_s"]))
        if not res["success"]:
            break  # a failure ran to the budget: once is enough
    xy = np.asarray(res["path"], dtype=np.float64).reshape(-1, 3)[:, :2]
    ok = bool(res["success"])
    return {"success": ok, "time": statistics.median(times), "wall": statistics.median(walls), "checks": int(res["validity_checks"]),
            "iterations": int(res["iterations"]), "nodes": int(res["nodes_expanded"]),
            "length": path_length(m, xy) if ok else None, "swept_ok": swept_ok(m, xy) if ok else None,
            "deficit": clearance_deficit(m, xy) if ok else None, "reason": res["reason"]}


def make_checker(m: dict) -> tuple:
    """OMPL's state validity callback (disc free at r + margin, then supported) and its call counter."""
    tree, support = m["tree"], m["support"]
    buf = np.zeros((1, 2))
    calls = [0]

    def valid(s) -> bool:
        calls[0] += 1
        buf[0, 0] = s[0]
        buf[0, 1] = s[1]
        return bool(tree.disc_free(buf, R_PLAN)[0]) and not math.isnan(support.query(buf)[0])

    return valid, calls


def check_costs(m: dict, reps: int = 5) -> list[list[str]]:
    """Per-query cost of the checks, batched (Rust, one call) and one call per state from Python (OMPL's callback)."""
    rng = np.random.default_rng(1)
    n = 20_000
    a = np.ascontiguousarray(rng.uniform(-HALF, HALF, (n, 2)))
    ang = rng.uniform(-np.pi, np.pi, n)
    b = np.ascontiguousarray(a + STEP * np.column_stack([np.cos(ang), np.sin(ang)]))
    tree, support = m["tree"], m["support"]

    def per_query_us(fn, count: int) -> float:
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return 1e6 * statistics.median(ts) / count

    valid, _ = make_checker(m)

    class S:  # the callback reads s[0], s[1] like an OMPL state
        def __init__(self, p: np.ndarray) -> None:
            self.p = (float(p[0]), float(p[1]))

        def __getitem__(self, i: int) -> float:
            return self.p[i]

    states = [S(p) for p in a[:5000]]
    return [["disc_free at r + margin (batched)", f"{per_query_us(lambda: tree.disc_free(a, R_PLAN), n):.3f}"],
            ["support query (batched)", f"{per_query_us(lambda: support.query(a), n):.3f}"],
            ["segment_free, 0.5 m edges (batched)", f"{per_query_us(lambda: tree.segment_free(a, b, R_PLAN), n):.3f}"],
            ["OMPL's Python callback, one state per call", f"{per_query_us(lambda: [valid(x) for x in states], len(states)):.3f}"]]


def run_ompl(ob, og, m: dict, start: tuple, goal: tuple, budget: float) -> dict:
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    for d in range(2):
        bounds.setLow(d, -HALF)
        bounds.setHigh(d, HALF)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    valid, calls = make_checker(m)
    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(OMPL_SPACING / space.getMaximumExtent())
    s0, s1 = space.allocState(), space.allocState()
    s0[0], s0[1] = start
    s1[0], s1[1] = goal
    ss.setStartAndGoalStates(s0, s1, GOAL_TOL)
    planner = og.RRT(si)
    planner.setRange(STEP)
    planner.setGoalBias(GOAL_BIAS)
    ss.setPlanner(planner)
    ss.setup()
    spacing = space.getLongestValidSegmentLength()
    t = time.perf_counter()
    ss.solve(budget)
    elapsed = time.perf_counter() - t
    data = ob.PlannerData(si)
    planner.getPlannerData(data)
    out = {"success": bool(ss.haveExactSolutionPath()), "time": elapsed, "checks": calls[0], "spacing": spacing,
           "nodes": int(data.numVertices()) - 1, "iterations": None}
    if not out["success"]:
        return out
    path = ss.getSolutionPath()

    def as_xy(p) -> np.ndarray:
        return complete_to_goal(m, np.array([[s[0], s[1]] for s in p.getStates()], dtype=np.float64), goal)

    raw = as_xy(path)
    out.update(length=path_length(m, raw), swept_ok=swept_ok(m, raw), deficit=clearance_deficit(m, raw))
    simplifier = og.PathSimplifier(si)
    for name, fn in (("reduce", simplifier.reduceVertices), ("max", simplifier.simplifyMax)):
        p = og.PathGeometric(path)
        calls[0] = 0
        t = time.perf_counter()
        fn(p)
        dt = time.perf_counter() - t
        xy = as_xy(p)
        out[name] = {"time": elapsed + dt, "checks": out["checks"] + calls[0], "length": path_length(m, xy), "swept_ok": swept_ok(m, xy),
                     "deficit": clearance_deficit(m, xy), "nodes": out["nodes"], "iterations": None}
    return out


# --------------------------------------------------------------------------- report
def med(v: list[float]) -> float | None:
    return statistics.median(v) if v else None


def pct(v: list[float], q: float) -> float | None:
    return float(np.percentile(v, q)) if v else None


def summarize(name: str, runs: list[dict | None], budget: float) -> dict:
    ok = [r for r in runs if r is not None and r["success"]]
    n = len(runs)
    times = [r["time"] if r is not None and r["success"] else budget for r in runs]  # a failure counts as the budget
    return {"name": name, "n": n, "succ": len(ok), "t_med": med(times), "t_p90": pct(times, 90), "t_max": max(times) if times else None,
            "checks": med([r["checks"] for r in ok]), "length": med([r["length"] for r in ok]),
            "nodes": med([r["nodes"] for r in ok]), "swept_fail": sum(1 for r in ok if not r["swept_ok"]),
            "deficit": max([r["deficit"] for r in ok], default=None)}


def fmt_num(v: float | None, spec: str = "9.1f") -> str:
    return "n/a" if v is None else format(v, spec)


def row(s: dict) -> list[str]:
    return [s["name"], f"{s['succ']}/{s['n']}", fmt_ms(None if s["t_med"] is None else 1e3 * s["t_med"]),
            fmt_ms(None if s["t_p90"] is None else 1e3 * s["t_p90"]), fmt_ms(None if s["t_max"] is None else 1e3 * s["t_max"]),
            fmt_num(s["checks"], "9.0f"), fmt_num(s["nodes"], "7.0f"), fmt_num(s["length"], "7.2f"), f"{s['swept_fail']}",
            "n/a" if s["deficit"] is None else f"{1e3 * s['deficit']:.3f}"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="5 scenes x 2 pairs")
    parser.add_argument("--scenes", default=None, help="scene seeds, e.g. 0-9 or 0,3,5 (default 0-9; --quick 0-4)")
    parser.add_argument("--pairs-per-scene", type=int, default=None, help="default 6 (--quick 2)")
    parser.add_argument("--budget", type=float, default=1.0, help="time budget per plan, seconds, both planners")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="identical runs of our planner per pair (median time)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    info = tenext.build_info()
    print(f"# tenext {tenext.__version__} from {Path(tenext.__file__).parent}")
    print(f"# build_info: {info}")
    why = check_build(info)
    if why:
        print(why, file=sys.stderr)
        return 2
    tenext.set_num_threads(args.threads)
    ob, og, ompl_ver = try_ompl(args.seed)
    ndimage = try_ndimage()
    spec = args.scenes or ("0-4" if args.quick else "0-9")
    if "-" in spec:
        lo, hi = spec.split("-")
        seeds = list(range(int(lo), int(hi) + 1))
    else:
        seeds = [int(s) for s in spec.split(",")]
    per_scene = args.pairs_per_scene or (2 if args.quick else 6)
    print(f"# numpy {np.__version__}; OMPL {ompl_ver or 'n/a'} (RRT, Python validity callback); tenext threads {args.threads} "
          f"(the planners are single-threaded); machine: {os.cpu_count()} cpus; load average at start {load_average()}")
    print(f"# robot r = {ROBOT_R} m + margin {MARGIN} m; step {STEP} m; goal bias {GOAL_BIAS}; goal tolerance {GOAL_TOL} m; "
          f"budget {args.budget} s each; scenes {seeds}, {per_scene} pairs each, start-goal >= {MIN_PAIR_DIST} m")

    rng = np.random.default_rng(args.seed)
    runs: dict[str, list] = {k: [] for k in ("ours", "ours_sc", "ompl", "ompl_reduce", "ompl_max")}
    walls: list[float] = []
    spacing = None
    t_maps = 0.0
    per_pair_len: list[tuple[float, float]] = []
    per_pair_len_sc: list[tuple[float, float]] = []
    pair_id = 0
    for seed in seeds:
        t = time.perf_counter()
        m = build_map(seed)
        pairs, st = sample_pairs(m, per_scene, rng, ndimage)
        t_maps += time.perf_counter() - t
        print(f"# scene {seed}: {m['obstacles'].shape[0]:,} obstacle points, {m['traversable'].shape[0]:,} traversable; "
              f"{st['free_cells']:,} free 0.1 m cells; {len(pairs)} pairs ({st['straight_line']} with a straight-line "
              f"solution; {st['rejected_disconnected']} disconnected candidates rejected)")
        sys.stdout.flush()
        for start, goal in pairs:
            order = ["ours", "ompl"] if pair_id % 2 == 0 else ["ompl", "ours"]
            for who in order:
                if who == "ours":
                    r = run_ours(m, start, goal, pair_id, args.budget, False, args.repeats)
                    rs = run_ours(m, start, goal, pair_id, args.budget, True, args.repeats)
                    runs["ours"].append(r)
                    runs["ours_sc"].append(rs)
                    walls.append(r["wall"])
                elif ob is not None:
                    o = run_ompl(ob, og, m, start, goal, args.budget)
                    spacing = o["spacing"]
                    runs["ompl"].append(o)
                    runs["ompl_reduce"].append({"success": o["success"], **o["reduce"]} if o["success"] else o)
                    runs["ompl_max"].append({"success": o["success"], **o["max"]} if o["success"] else o)
            if ob is not None and runs["ours"][-1]["success"] and runs["ompl"][-1]["success"]:
                per_pair_len.append((runs["ours"][-1]["length"], runs["ompl"][-1]["length"]))
                per_pair_len_sc.append((runs["ours_sc"][-1]["length"], runs["ompl_reduce"][-1]["length"]))
            pair_id += 1
    print(f"# maps and pairs: {t_maps:.1f} s; OMPL checked spacing along motions: "
          f"{'n/a' if spacing is None else f'{spacing:.4f} m'} (<= r/4 = {OMPL_SPACING} m)")

    budget = args.budget
    sums = [summarize("tenext RRT (raw)", runs["ours"], budget)]
    if ob is not None:
        sums.append(summarize("OMPL RRT (raw, Python checker)", runs["ompl"], budget))
    sums.append(summarize("tenext RRT + shortcut", runs["ours_sc"], budget))
    if ob is not None:
        sums.append(summarize("OMPL RRT + reduceVertices", runs["ompl_reduce"], budget))
        sums.append(summarize("OMPL RRT + simplifyMax", runs["ompl_max"], budget))
    n = len(runs["ours"])
    table(f"RRT over {n} start/goal pairs on {len(seeds)} simulated 40 x 40 m scans, budget {budget} s each "
          "(times: first solution, + simplification for the shortcut rows; a failure counts as the budget)",
          ["planner", "success", "median ms", "p90 ms", "max ms", "median checks/solution", "median tree nodes",
           "median length m", "swept-check failures", "worst intrusion mm"], [row(s) for s in sums])
    print(f"# tenext plan_rrt call wall time incl. building its k-d tree and support from the arrays: median "
          f"{1e3 * statistics.median(walls):.2f} ms (time_s above excludes that build, as OMPL's excludes ours)")
    ok = [r for r in runs["ours"] if r["success"]]
    if ok:
        print(f"# tenext RRT raw: median {statistics.median(r['iterations'] for r in ok):.0f} iterations, "
              f"{1e6 * statistics.median(r['time'] / max(1, r['checks']) for r in ok):.2f} us of planning per validity check")
    table(f"validity-check cost on scene {seeds[-1]} (us per query, median of 5)", ["check", "us"], check_costs(m))
    failures = [r["reason"] for r in runs["ours"] if not r["success"]]
    if failures:
        print(f"# tenext failures: {sorted(set(failures))}")

    ours, ours_sc = sums[0], sums[1 if ob is None else 2]
    checks = []
    t_ok = ours["t_med"] is not None and ours["t_med"] <= 2e-3
    checks.append(f"median time to first solution {fmt_ms(1e3 * ours['t_med']).strip()} ms <= 2 ms: {'met' if t_ok else 'MISSED'}")
    if ob is not None:
        ompl_raw, ompl_red = sums[1], sums[3]
        rows = [["time to first solution (median)", fmt_ratio(ompl_raw["t_med"], ours["t_med"]), "printed, not a target"],
                ["validity checks per solution (median)", fmt_ratio(ompl_raw["checks"], ours["checks"]),
                 "different units: OMPL = callback calls, tenext = node + exact edge checks"],
                ["path length raw (median of per-pair OMPL/tenext)",
                 fmt_ratio(med([b / a for a, b in per_pair_len]), 1.0), f"{len(per_pair_len)} pairs both solved"],
                ["path length shortcut vs reduceVertices (per-pair)",
                 fmt_ratio(med([b / a for a, b in per_pair_len_sc]), 1.0), f"{len(per_pair_len_sc)} pairs both solved"]]
        table("OMPL / tenext", ["measure", "ratio", "note"], rows)
        s_ok = ours["succ"] >= ompl_raw["succ"]
        l_ok = ours["length"] is not None and ompl_raw["length"] is not None and ours["length"] <= ompl_raw["length"]
        l_sc_ok = ours_sc["length"] is not None and ompl_red["length"] is not None and ours_sc["length"] <= ompl_red["length"]
        checks.append(f"success {ours['succ']}/{n} >= OMPL's {ompl_raw['succ']}/{n} at {budget} s: {'met' if s_ok else 'MISSED'}")
        checks.append(f"median path length raw {fmt_num(ours['length'], '.2f')} m <= OMPL's {fmt_num(ompl_raw['length'], '.2f')} m: "
                      f"{'met' if l_ok else 'MISSED'}")
        checks.append(f"median path length shortcut {fmt_num(ours_sc['length'], '.2f')} m <= OMPL reduceVertices "
                      f"{fmt_num(ompl_red['length'], '.2f')} m: {'met' if l_sc_ok else 'MISSED'}")
        checks.append(f"OMPL paths failing the exact swept check at r + margin: raw {ompl_raw['swept_fail']}, reduceVertices "
                      f"{ompl_red['swept_fail']}, simplifyMax {sums[4]['swept_fail']} (of {ompl_raw['succ']} solved)")
    else:
        checks.append("OMPL comparisons skipped (OMPL not importable)")
    print("\n# targets (tenext RRT):")
    for c in checks:
        print(f"#   {c}")
    print(f"# load average at end {load_average()}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # OMPL's nanobind module reports "leaked instances" at interpreter exit; skip that teardown noise.
    os._exit(code)
