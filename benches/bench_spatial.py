"""k-nearest-neighbour benchmark: tenext's Rust k-d tree against scipy's cKDTree and pykdtree, in ONE run.

    python benches/bench_spatial.py            # 15 interleaved repeats (well under a minute on 2 cores)
    python benches/bench_spatial.py --quick    # 7 repeats
    python benches/bench_spatial.py --threads 1,2 --repeats 21

Input: the real 120k-point KITTI scan (x y z of the float32 .bin), the same float32 array handed to
every library (each converts it the way a user would get it converted). Queries: 10,000 random
points of the scan plus N(0, 5 cm) noise, seeded. Each timed sample is one build plus one batched
query of all 10k points, from scratch (nothing cached); the peers run interleaved, their order
rotating each repeat, so background load hits all of them. Threads: tenext.set_num_threads(n),
cKDTree ``workers=n``, pykdtree through omp_set_num_threads(n) on its bundled libgomp.
Peers are optional (`pip install .[bench]`: scipy, pykdtree); a missing one is skipped with a reason.
Ratios are peer time / tenext time: > 1 means tenext is faster.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import tenext
from tenext import _core

REPO = Path(__file__).resolve().parents[1]
REAL_SCAN = REPO.parent / "shared" / "data" / "real" / "semantickitti" / "seq00_000000_mini-kitti" / "000000.bin"
N_QUERIES = 10_000


# --------------------------------------------------------------------------- helpers (bench_engine.py's, without torch)
SETTLE_S = 0.02
"""Pause before every timed call: pykdtree's OpenMP workers spin for a while after its queries, and
a tenext build timed right after them shared the cores with them (as `bench_engine.SETTLE_S`)."""


def fmt_ms(v: float | None) -> str:
    return "n/a" if v is None else f"{v:9.2f}"


def fmt_ratio(peer: float | None, ours: float | None) -> str:
    return "n/a" if peer is None or ours is None or ours <= 0 else f"{peer / ours:6.2f}x"


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print(f"\n## {title}")
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)] if rows else [len(h) for h in header]
    print(" | ".join(h.rjust(w) for h, w in zip(header, widths)))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(" | ".join(c.rjust(w) for c, w in zip(r, widths)))
    sys.stdout.flush()


def median_ms(samples: list[float]) -> float:
    return 1e3 * statistics.median(samples)


def check_build(info: dict) -> str | None:
    """Why this build must not be benchmarked, or None."""
    if info["profile"] != "release":
        return "refusing to benchmark a debug build: install the release wheel (pip install .)"
    if info.get("target_features_native"):
        return "refusing: this build was compiled with target-cpu=native; benchmark the portable wheel"
    return None


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


# --------------------------------------------------------------------------- peers (optional)
def try_scipy():
    try:
        import scipy
        from scipy.spatial import cKDTree

        return cKDTree, scipy.__version__
    except Exception as e:  # noqa: BLE001 - any import failure just means "not installed"
        print(f"# skipping scipy cKDTree: {type(e).__name__}: {e} (pip install scipy)")
        return None, None


class OmpThreads:
    """Sets the OpenMP thread count of pykdtree's bundled libgomp (what threadpoolctl would do)."""

    def __init__(self, module_file: str) -> None:
        self.lib = None
        site = Path(module_file).resolve().parents[1]
        candidates = sorted(glob.glob(str(site / "pykdtree.libs" / "libgomp*.so*"))) + ["libgomp.so.1"]
        for path in candidates:
            try:
                lib = ctypes.CDLL(path)
                lib.omp_set_num_threads.argtypes = [ctypes.c_int]
                lib.omp_get_max_threads.restype = ctypes.c_int
                self.lib = lib
                self.path = path
                break
            except OSError:
                continue

    def set(self, n: int) -> int | None:
        if self.lib is None:
            return None
        self.lib.omp_set_num_threads(n)
        return int(self.lib.omp_get_max_threads())


def try_pykdtree():
    try:
        import pykdtree
        from pykdtree.kdtree import KDTree

        try:
            from importlib.metadata import version

            ver = version("pykdtree")
        except Exception:  # noqa: BLE001
            ver = "?"
        omp = OmpThreads(pykdtree.__file__)
        if omp.lib is None:
            print("# pykdtree: could not load its libgomp; its thread count follows OMP_NUM_THREADS")
        return KDTree, ver, omp
    except Exception as e:  # noqa: BLE001
        print(f"# skipping pykdtree: {type(e).__name__}: {e} (pip install pykdtree)")
        return None, None, None


# --------------------------------------------------------------------------- inputs
def load_scan() -> np.ndarray:
    return np.ascontiguousarray(np.fromfile(REAL_SCAN, dtype=np.float32).reshape(-1, 4)[:, :3])


def make_queries(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = points[rng.integers(0, points.shape[0], n)].astype(np.float64) + rng.normal(0.0, 0.05, (n, 3))
    return np.ascontiguousarray(q.astype(np.float32))


# --------------------------------------------------------------------------- correctness
def agreement(points: np.ndarray, queries: np.ndarray, idx: np.ndarray, dist: np.ndarray, ref_idx: np.ndarray,
              ref_dist: np.ndarray, tol: float) -> tuple[int, int, float]:
    """(index mismatches, mismatches that are not distance ties, worst |distance - recomputed distance|).

    A mismatch is a tie when the distance of the point we returned equals the reference distance in
    that column within ``tol`` (relative): then both are correct k-th neighbours.
    """
    idx = idx.reshape(queries.shape[0], -1)
    dist = dist.reshape(idx.shape)
    ref_idx = ref_idx.reshape(idx.shape)
    ref_dist = ref_dist.reshape(idx.shape)
    p64, q64 = points.astype(np.float64), queries.astype(np.float64)
    true_d = np.linalg.norm(p64[idx] - q64[:, None, :], axis=-1)
    ref_true = np.linalg.norm(p64[ref_idx] - q64[:, None, :], axis=-1)
    diff = idx != ref_idx
    ties = diff & (np.abs(true_d - ref_true) <= tol * np.maximum(1.0, ref_true))
    return int(diff.sum()), int((diff & ~ties).sum()), float(np.abs(true_d - dist).max())


# --------------------------------------------------------------------------- benchmark
def bench_knn(points: np.ndarray, queries: np.ndarray, threads: list[int], ks: list[int], reps: int, ckd, pyk, omp) -> list[dict]:
    results = []
    for n_thr in threads:
        tenext.set_num_threads(n_thr)
        got = omp.set(n_thr) if omp is not None else None
        if omp is not None and got != n_thr:
            print(f"# warning: pykdtree's OpenMP reports {got} threads, asked {n_thr}")
        for k in ks:
            peers: dict[str, Callable[[], tuple]] = {}

            def ours() -> tuple:
                t0 = time.perf_counter()
                tree = _core.KdTree(points)
                t1 = time.perf_counter()
                out = tree.knn(queries, k)
                return t1 - t0, time.perf_counter() - t1, out

            peers["tenext"] = ours
            if ckd is not None:
                def scipy_run() -> tuple:
                    t0 = time.perf_counter()
                    tree = ckd(points)
                    t1 = time.perf_counter()
                    out = tree.query(queries, k=k, workers=n_thr)
                    return t1 - t0, time.perf_counter() - t1, out[::-1]

                peers["cKDTree"] = scipy_run
            if pyk is not None:
                def pyk_run() -> tuple:
                    t0 = time.perf_counter()
                    tree = pyk(points)
                    t1 = time.perf_counter()
                    d, i = tree.query(queries, k=k)
                    return t1 - t0, time.perf_counter() - t1, (i, d)

                peers["pykdtree"] = pyk_run
            names = list(peers)
            outs = {name: peers[name]()[2] for name in names}  # warm-up, and the outputs compared below
            for name in names:
                peers[name]()
            build: dict[str, list[float]] = {n: [] for n in names}
            query: dict[str, list[float]] = {n: [] for n in names}
            total: dict[str, list[float]] = {n: [] for n in names}
            for rep in range(reps):
                order = names[rep % len(names):] + names[:rep % len(names)]
                for name in order:
                    time.sleep(SETTLE_S)
                    tb, tq, _ = peers[name]()
                    build[name].append(tb)
                    query[name].append(tq)
                    total[name].append(tb + tq)
            checks = {}
            if "cKDTree" in outs:
                ref_i, ref_d = outs["cKDTree"]
                for name in names:
                    if name == "cKDTree":
                        continue
                    i, d = outs[name]
                    tol = 1e-9 if name == "tenext" else 1e-5  # pykdtree works in float32 on float32 input
                    checks[name] = agreement(points, queries, np.asarray(i), np.asarray(d), np.asarray(ref_i), np.asarray(ref_d), tol)
            results.append({"threads": n_thr, "k": k, "names": names, "build": {n: median_ms(v) for n, v in build.items()},
                            "query": {n: median_ms(v) for n, v in query.items()}, "total": {n: median_ms(v) for n, v in total.items()},
                            "checks": checks, "reps": reps})
    return results


def report(results: list[dict], n_points: int) -> bool:
    rows = []
    ok_all = True
    evaluated = False
    for r in results:
        t, b, q = r["total"], r["build"], r["query"]
        ours = t["tenext"]
        sp, pk = t.get("cKDTree"), t.get("pykdtree")
        target_sp = "n/a" if sp is None else ("met" if sp / ours >= 2.0 else "MISSED")
        target_pk = "n/a" if pk is None else ("met" if pk / ours >= 1.0 else "MISSED")
        ok_all &= target_sp != "MISSED" and target_pk != "MISSED"
        evaluated |= sp is not None or pk is not None
        rows.append([f"{r['threads']}", f"{r['k']}", fmt_ms(b["tenext"]), fmt_ms(q["tenext"]), fmt_ms(ours),
                     fmt_ms(b.get("cKDTree")), fmt_ms(q.get("cKDTree")), fmt_ms(sp),
                     fmt_ms(b.get("pykdtree")), fmt_ms(q.get("pykdtree")), fmt_ms(pk),
                     fmt_ratio(sp, ours), fmt_ratio(pk, ours), f">=2x: {target_sp}", f">=1x: {target_pk}"])
    reps = results[0]["reps"] if results else 0
    table(f"k-NN over the real scan ({n_points:,} points), build + {N_QUERIES:,} queries (ms, median of {reps} interleaved runs)",
          ["thr", "k", "tenext build", "tenext query", "tenext total", "cKDTree build", "cKDTree query", "cKDTree total",
           "pykdtree build", "pykdtree query", "pykdtree total", "cKDTree/tenext", "pykdtree/tenext", "target vs cKDTree",
           "target vs pykdtree"], rows)
    rows = []
    for r in results:
        for name, (mism, bad, derr) in r["checks"].items():
            rows.append([f"{r['threads']}", f"{r['k']}", name, f"{mism:,}", f"{bad:,}", f"{derr:.1e}",
                         "ok" if bad == 0 else "DIFFERS"])
    if rows:
        table("indices against scipy's cKDTree (ties: equal distance within 1e-9 rel, 1e-5 for float32 pykdtree)",
              ["thr", "k", "library", "index mismatches", "non-tie mismatches", "max |dist - recomputed|", "verdict"], rows)
    print("\n# targets: build + 10k queries >= 2x faster than cKDTree and no slower than pykdtree (k = 1 and 8): "
          + (("all met" if ok_all else "NOT all met") if evaluated else "not evaluated (no peer installed)"))
    return ok_all and evaluated


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="7 repeats instead of 15")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--k", default="1,8")
    args = parser.parse_args(argv)
    info = tenext.build_info()
    print(f"# tenext {tenext.__version__} from {Path(tenext.__file__).parent}")
    print(f"# build_info: {info}")
    why = check_build(info)
    if why:
        print(why, file=sys.stderr)
        return 2
    if not REAL_SCAN.exists():
        print(f"missing the real scan {REAL_SCAN}", file=sys.stderr)
        return 2
    ckd, sp_ver = try_scipy()
    pyk, pk_ver, omp = try_pykdtree()
    threads = [int(t) for t in args.threads.split(",")]
    ks = [int(k) for k in args.k.split(",")]
    reps = max(7, args.repeats or (7 if args.quick else 15))
    print(f"# numpy {np.__version__}; scipy {sp_ver or 'n/a'}; pykdtree {pk_ver or 'n/a'}"
          + (f" (OpenMP via {Path(omp.path).name})" if omp is not None and omp.lib is not None else ""))
    print(f"# threads {threads}; machine: {os.cpu_count()} cpus; load average at start {load_average()}")
    points = load_scan()
    queries = make_queries(points, N_QUERIES)
    print(f"# input: {REAL_SCAN.name}, {points.shape[0]:,} points (float32 x y z); {N_QUERIES:,} queries (scan points + "
          "N(0, 0.05 m) noise, seed 0)")
    results = bench_knn(points, queries, threads, ks, reps, ckd, pyk, omp)
    report(results, points.shape[0])
    print(f"# load average at end {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
