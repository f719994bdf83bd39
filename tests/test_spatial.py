"""Navigation queries of ``tenext._core`` (DESIGN.md section 7) against numpy brute force, bad input, and ``plan_rrt``.

The brute-force references repeat the documented formulas (squared distances summed in axis order, the clamped
closest point of a segment), so that results compare exactly; near-boundary cases get a tiny tolerance.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from tenext import _core

BEAM = math.radians(26.8 / 63)


# ---- brute force -----------------------------------------------------------------------------------


def d2_matrix(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Squared distances ``(M, N)``, summed in axis order like the core."""
    q, p = q.astype(np.float64), p.astype(np.float64)
    out = np.zeros((q.shape[0], p.shape[0]))
    for a in range(q.shape[1]):
        d = q[:, None, a] - p[None, :, a]
        out = out + d * d
    return out


def seg_d2(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Squared distance from every point ``p`` ``(N, D)`` to the segment ``a -> b`` (the core's formula)."""
    a, b, p = a.astype(np.float64), b.astype(np.float64), p.astype(np.float64)
    len2, dot = 0.0, np.zeros(p.shape[0])
    for i in range(a.shape[0]):
        d = b[i] - a[i]
        len2 = len2 + d * d
        dot = dot + (p[:, i] - a[i]) * d
    t = np.clip(dot / len2, 0.0, 1.0) if len2 > 0 else np.zeros(p.shape[0])
    s = np.zeros(p.shape[0])
    for i in range(a.shape[0]):
        e = p[:, i] - (a[i] + t * (b[i] - a[i]))
        s = s + e * e
    return s


def near_boundary(d2: np.ndarray, r: float) -> bool:
    """Whether some squared distance is within rounding of ``r**2`` (the comparison may then go either way)."""
    return bool(np.any(np.abs(d2 - r * r) <= 1e-9 * max(1.0, r * r)))


def brute_support(pts: np.ndarray, xy: np.ndarray, min_radius: float = 0.5, factor: float = 0.6) -> np.ndarray:
    rng_ = np.hypot(xy[:, 0], xy[:, 1])
    rho = np.maximum(min_radius, factor * rng_**2 * BEAM / 1.73)
    d2 = d2_matrix(xy, pts[:, :2])
    return np.array([np.median(pts[d2[i] <= rho[i] ** 2, 2]) if np.any(d2[i] <= rho[i] ** 2) else np.nan for i in range(len(xy))])


def expect(exc: type[BaseException], fn: Callable[[], object], *patterns: str) -> BaseException:
    """Run ``fn``; require failure ``exc`` (never a Rust panic) whose message matches every pattern."""
    try:
        fn()
    except BaseException as e:  # noqa: BLE001 - a PanicException derives from BaseException
        assert type(e).__name__ != "PanicException", f"Rust panic crossed the boundary: {e}"
        assert isinstance(e, exc), f"expected {exc.__name__}, got {type(e).__name__}: {e}"
        for p in patterns:
            assert re.search(p, str(e), re.IGNORECASE), f"message {str(e)!r} does not match {p!r}"
        return e
    raise AssertionError(f"expected {exc.__name__}, nothing was raised")


def check_against_brute(pts: np.ndarray, qs: np.ndarray, k: int, r: float) -> None:
    tree = _core.KdTree(pts)
    n, m = len(pts), len(qs)
    assert tree.n == n and len(tree) == n and tree.dim == pts.shape[1]
    d2 = d2_matrix(qs, pts)

    idx, dist = tree.knn(qs, k)
    assert idx.shape == (m, k) and dist.shape == (m, k) and idx.dtype == np.int64 and dist.dtype == np.float64
    kk = min(k, n)
    for i in range(m):
        order = np.lexsort((np.arange(n), d2[i]))[:kk]
        np.testing.assert_array_equal(idx[i, :kk], order)
        np.testing.assert_array_equal(dist[i, :kk], np.sqrt(d2[i, order]))
        assert np.all(idx[i, kk:] == -1) and np.all(np.isinf(dist[i, kk:]))

    found = tree.radius(qs, r)
    assert len(found) == m
    for i in range(m):
        if not near_boundary(d2[i], r):
            np.testing.assert_array_equal(found[i], np.flatnonzero(d2[i] <= r * r))
        assert found[i].dtype == np.int64

    nd = tree.nearest_distance(qs)
    np.testing.assert_array_equal(nd, np.sqrt(d2.min(axis=1)) if n else np.full(m, np.inf))

    free = tree.disc_free(qs, r)
    assert free.dtype == np.bool_ and free.shape == (m,)
    for i in range(m):
        if not near_boundary(d2[i], r):
            assert free[i] == bool(np.all(d2[i] >= r * r))

    b = np.roll(qs, 1, axis=0)
    short = qs + 0.2 * (b - qs)
    for ends in (b, short):
        sf = tree.segment_free(qs, np.ascontiguousarray(ends), r)
        for i in range(m):
            sd = seg_d2(qs[i], ends[i], pts) if n else np.zeros(0)
            if not near_boundary(sd, r):
                assert sf[i] == bool(np.all(sd >= r * r)), (qs[i], ends[i], r)


# ---- brute-force equality ----------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_random_points_match_brute_force(dim, dtype, rng):
    pts = (rng.random((700, dim)) * 10 - 5).astype(dtype)
    qs = (rng.random((60, dim)) * 12 - 6).astype(dtype)
    for k in (0, 1, 8, 1000):
        check_against_brute(pts, qs, k, 0.6)


def test_duplicates_collinear_and_empty(rng):
    line = np.stack([np.arange(50) * 0.2, np.full(50, 1.0)], axis=1)
    pts = np.concatenate([line, line[:10], np.repeat([[0.5, 0.5]], 20, axis=0)])
    qs = np.concatenate([rng.random((30, 2)) * 10 - 2, line[::7] + [0.0, 0.5]])
    for r in (0.0, 0.2, 0.5, 1.5):
        check_against_brute(pts, qs, 5, r)
    idx, dist = _core.KdTree(pts).knn(np.array([[0.5, 0.5]]), 3)
    np.testing.assert_array_equal(idx, [[60, 61, 62]])  # equal distances: ascending index
    np.testing.assert_array_equal(dist, [[0.0, 0.0, 0.0]])
    empty = _core.KdTree(np.zeros((0, 2)))
    check_against_brute(np.zeros((0, 2)), qs, 3, 1.0)
    assert np.all(empty.disc_free(qs, 5.0)) and np.all(np.isinf(empty.nearest_distance(qs)))


coord = st.one_of(st.floats(-4, 4, allow_nan=False, allow_infinity=False), st.integers(-3, 3).map(float))


@settings(deadline=None, max_examples=80)
@given(
    pts=hnp.arrays(np.float64, st.tuples(st.integers(0, 120), st.sampled_from([2, 3])), elements=coord),
    nq=st.integers(1, 12),
    k=st.integers(0, 20),
    r=st.floats(0, 3),
    seed=st.integers(0, 2**32 - 1),
)
def test_property_queries_equal_brute_force(pts, nq, k, r, seed):
    q = np.random.default_rng(seed).integers(-8, 9, size=(nq, pts.shape[1])) * 0.5
    check_against_brute(pts, q, k, r)


def test_support_matches_brute_force(rng):
    pts = np.concatenate([rng.random((3000, 3)) * [30, 30, 1] - [15, 15, 0], [[20.0, 0.0, 5.0]]])
    xy = np.concatenate([rng.random((200, 2)) * 40 - 20, [[20.0, 0.0], [100.0, 100.0]]])
    s = _core.Support(pts)
    got = s.query(xy)
    want = brute_support(pts, xy)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, equal_nan=True)
    assert np.isnan(got[-1]) and got[-2] == 5.0
    np.testing.assert_allclose(s.radius_at(np.array([[1.0, 0.0], [30.0, 0.0]])), [0.5, 0.6 * 900 * BEAM / 1.73])
    s2 = _core.Support(pts.astype(np.float32), min_radius=1.0, factor=0.0)
    assert s2.n == len(pts) and np.all(s2.radius_at(xy) == 1.0)


# ---- bad input --------------------------------------------------------------------------------------

PTS3 = np.random.default_rng(1).random((20, 3))


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.float16, bool])
def test_wrong_dtype(dtype):
    expect(ValueError, lambda: _core.KdTree(PTS3.astype(dtype)), "float32 or float64", str(np.dtype(dtype)))
    tree = _core.KdTree(PTS3)
    expect(ValueError, lambda: tree.knn(PTS3.astype(dtype), 2), "queries", "float32 or float64")
    expect(ValueError, lambda: _core.Support(PTS3.astype(dtype)), "float32 or float64")


@pytest.mark.parametrize("shape", [(20, 4), (20, 1), (20,), (2, 10, 3)])
def test_wrong_shape(shape):
    expect(ValueError, lambda: _core.KdTree(np.zeros(shape)), r"\(N, 2\) or \(N, 3\)")


def test_wrong_query_width_and_non_contiguous():
    tree = _core.KdTree(PTS3)
    expect(ValueError, lambda: tree.knn(np.zeros((4, 2)), 1), r"\(M, 3\)", "got shape")
    expect(ValueError, lambda: tree.disc_free(np.zeros((4, 2)), 1.0), r"\(M, 3\)")
    wide = np.zeros((20, 6))
    expect(ValueError, lambda: _core.KdTree(wide[:, ::2]), "C-contiguous")
    expect(ValueError, lambda: _core.KdTree(np.asfortranarray(PTS3)), "C-contiguous")
    expect(ValueError, lambda: tree.nearest_distance(PTS3[::2]), "C-contiguous")
    expect(ValueError, lambda: tree.segment_free(PTS3, PTS3[:5], 1.0), "differ in number")
    expect(ValueError, lambda: _core.Support(np.zeros((5, 2))), r"\(N, 3\)")


def test_non_finite_rows_are_named():
    bad = PTS3.copy()
    bad[7, 1] = np.nan
    expect(ValueError, lambda: _core.KdTree(bad), "non-finite", "row 7")
    tree = _core.KdTree(PTS3)
    q = np.zeros((5, 3))
    q[3, 0] = np.inf
    calls = (lambda: tree.knn(q, 2), lambda: tree.radius(q, 1.0), lambda: tree.nearest_distance(q))
    calls += (lambda: tree.disc_free(q, 1.0), lambda: tree.segment_free(q, q, 1.0))
    for call in calls:
        expect(ValueError, call, "queries|points|segment starts", "row 3")
    expect(ValueError, lambda: _core.Support(bad), "row 7")
    expect(ValueError, lambda: _core.Support(PTS3).query(np.array([[0.0, np.nan]])), "row 0")


def test_bad_scalars():
    tree = _core.KdTree(PTS3)
    expect(ValueError, lambda: tree.knn(PTS3, -1), "k must be >= 0")
    expect(ValueError, lambda: tree.radius(PTS3, -0.5), "radius")
    expect(ValueError, lambda: tree.disc_free(PTS3, float("nan")), "radius")
    expect(ValueError, lambda: tree.segment_free(PTS3, PTS3, float("inf")), "radius")
    expect(ValueError, lambda: _core.Support(PTS3, min_radius=0.0), "min_radius")
    expect(ValueError, lambda: _core.Support(PTS3, sensor_height=-1.0), "sensor_height")
    expect(ValueError, lambda: _core.Support(PTS3, origin=(1.0,)), "origin")


# ---- plan_rrt ---------------------------------------------------------------------------------------


def ground(h: float = 10.0) -> np.ndarray:
    g = np.arange(-h, h + 1e-9, 0.25)
    xx, yy = np.meshgrid(g, g)
    return np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)


def circles(discs: list[tuple[float, float, float]]) -> np.ndarray:
    out = [np.zeros((0, 2))]
    for cx, cy, r in discs:
        a = np.linspace(0, 2 * np.pi, max(8, int(np.ceil(2 * np.pi * r / 0.05))), endpoint=False)
        out.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1))
    return np.concatenate(out)


def random_obstacles(seed: int, count: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    discs = []
    for _ in range(count):
        c, r = rng.uniform(-9, 9, 2), rng.uniform(0.2, 1.0)
        if np.hypot(*(c - [-8, -8])) > r + 1 and np.hypot(*(c - [8, 8])) > r + 1:
            discs.append((c[0], c[1], r))
    return circles(discs)


BOUNDS = (-10.0, 10.0, -10.0, 10.0)


def assert_collision_free(res: dict, obstacles: np.ndarray, r: float) -> None:
    path = res["path"]
    assert path.ndim == 2 and path.shape[1] == 3 and len(path) >= 2
    for a, b in zip(path[:-1, :2], path[1:, :2], strict=True):
        assert np.all(seg_d2(a, b, obstacles) >= r * r), (a, b)


def test_plan_rrt_open_space_is_collision_free():
    obstacles, trav = random_obstacles(1), ground()
    for seed in range(3):
        res = _core.plan_rrt(obstacles, trav, (-8.0, -8.0), (8.0, 8.0), bounds=BOUNDS, seed=seed)
        assert res["success"], res["reason"]
        assert_collision_free(res, obstacles, 0.3 + 0.15)
        np.testing.assert_array_equal(res["path"][0], [-8.0, -8.0, 0.0])
        np.testing.assert_array_equal(res["path"][-1], [8.0, 8.0, 0.0])
        assert res["path_length"] == pytest.approx(np.linalg.norm(np.diff(res["path"], axis=0), axis=1).sum())
        nodes, parents = res["tree_nodes"], res["tree_parents"]
        assert nodes.shape == (len(parents), 2) and parents.dtype == np.int64 and parents[0] == -1
        assert np.all((parents[1:] >= 0) & (parents[1:] < len(parents)))
        assert res["nodes_expanded"] == len(parents) - 1 and res["validity_checks"] >= 2 * res["nodes_expanded"]
        assert res["time_s"] >= 0 and res["iterations"] >= res["nodes_expanded"]


def test_plan_rrt_walled_off_goal_fails():
    res = _core.plan_rrt(circles([(5.0, 5.0, 2.0)]), ground(), (-5.0, -5.0), (5.0, 5.0), bounds=BOUNDS, max_iterations=1500)
    assert not res["success"] and "iteration cap" in res["reason"]
    assert res["path"].shape == (0, 3) and res["path_length"] == 0.0
    assert np.all(np.hypot(*(res["tree_nodes"] - [5.0, 5.0]).T) > 2.0)


def test_plan_rrt_same_seed_same_path_and_options():
    obstacles, trav = random_obstacles(2), ground()
    kw = {"bounds": BOUNDS, "seed": 7}
    a = _core.plan_rrt(obstacles, trav, (-8.0, -8.0), (8.0, 8.0), **kw)
    b = _core.plan_rrt(obstacles, trav, [-8.0, -8.0, 1.0], np.array([8.0, 8.0]), **kw)  # any sequence; z is ignored
    np.testing.assert_array_equal(a["path"], b["path"])
    np.testing.assert_array_equal(a["tree_parents"], b["tree_parents"])
    f32 = _core.plan_rrt(obstacles.astype(np.float32), trav.astype(np.float32), (-8.0, -8.0), (8.0, 8.0), **kw)
    assert f32["success"]
    assert_collision_free(f32, obstacles.astype(np.float32), 0.45)
    c = _core.plan_rrt(obstacles, trav, (-8.0, -8.0), (8.0, 8.0), **kw)
    np.testing.assert_array_equal(a["path"], c["path"])
    np.testing.assert_array_equal(a["tree_nodes"], c["tree_nodes"])
    assert a["validity_checks"] == c["validity_checks"]
    short = _core.plan_rrt(obstacles, trav, (-8.0, -8.0), (8.0, 8.0), shortcut=True, **kw)
    assert short["success"] and short["path_length"] <= a["path_length"] + 1e-9
    assert_collision_free(short, obstacles, 0.45)
    star = _core.plan_rrt(obstacles, trav, (-8.0, -8.0), (8.0, 8.0), star=True, max_iterations=1500, **kw)
    assert star["success"] and star["path_length"] <= a["path_length"]
    assert_collision_free(star, obstacles, 0.45)


def test_plan_rrt_failures_and_bad_input():
    obstacles, trav = circles([(0.0, 0.0, 1.0)]), ground(5.0)
    res = _core.plan_rrt(obstacles, trav, (1.2, 0.0), (3.0, 3.0), bounds=BOUNDS)
    assert not res["success"] and "start is in collision" in res["reason"]
    res = _core.plan_rrt(obstacles, trav, (3.0, 3.0), (8.0, 8.0), bounds=BOUNDS)
    assert not res["success"] and "goal has no support" in res["reason"]
    res = _core.plan_rrt(obstacles, trav, (-3.0, -3.0), (3.0, 3.0), max_iterations=0, max_time=0.5)
    assert res["success"], res["reason"]
    plan = _core.plan_rrt
    expect(ValueError, lambda: plan(obstacles, trav, (np.nan, 0.0), (3.0, 3.0)), "start")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (30.0, 3.0), bounds=BOUNDS), "outside the bounds")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0,), (3.0, 3.0)), "start must be a sequence of 2 or 3 floats")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), step=0.0), "step")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), robot_radius=-0.1), "robot_radius")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), max_iterations=0), "max_time")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), max_iterations=-5), "max_iterations")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), seed=-1), "seed")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), bounds=(0.0, 1.0)), "bounds")
    expect(ValueError, lambda: plan(obstacles, trav, (3.0, 3.0), (-3.0, -3.0), goal_bias=2.0), "goal_bias")
    ints = obstacles.astype(np.int64)
    expect(ValueError, lambda: plan(ints, trav, (3.0, 3.0), (-3.0, -3.0)), "obstacles_xy", "float32 or float64")
    expect(ValueError, lambda: plan(obstacles, trav[:, :2], (3.0, 3.0), (-3.0, -3.0)), "traversable_xyz", r"\(N, 3\)")
    bad = trav.copy()
    bad[4, 2] = np.inf
    expect(ValueError, lambda: plan(obstacles, bad, (3.0, 3.0), (-3.0, -3.0)), "traversable", "row 4")
    bad_obs = obstacles.copy()
    bad_obs[2, 0] = np.nan
    expect(ValueError, lambda: plan(bad_obs, trav, (3.0, 3.0), (-3.0, -3.0)), "obstacles_xy", "row 2")
