"""The path-following controller (tenext.nav.controller): the Lyapunov property and its building blocks."""

from __future__ import annotations

import ast
import doctest
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tenext.nav
import tenext.nav.controller as ctl
from tenext.nav import (
    Command,
    ControllerParams,
    Pose,
    control,
    follow_path,
    lookahead_target,
    tracking_errors,
    unicycle_step,
    wrap_angle,
)

NAV_DIR = Path(tenext.nav.__file__).resolve().parent
GOAL = (2.0, -1.0)
V_RISE_TOL = 1e-12


# ---------------------------------------------------------------- Lyapunov: V = e^2/2 + theta_e^2/2 never rises


def lyapunov_starts() -> list[Pose]:
    """Start poses 1-10 m from GOAL: a grid over distance x bearing x heading error, plus 100 seeded random ones.

    The grid sets theta_e directly so the whole circle is covered, including the target exactly behind
    (theta_e = pi), just either side of it, and the |theta_e| > pi/2 region where v is clipped to 0.
    """
    errors = [
        *np.linspace(-math.pi, math.pi, 12, endpoint=False),
        math.pi,
        math.pi - 1e-9,
        -math.pi + 1e-9,
        math.pi / 2,
        -math.pi / 2,
        1e-3,
    ]
    starts = []
    for dist in (1.0, 3.0, 6.0, 10.0):
        for bearing in np.linspace(-math.pi, math.pi, 4, endpoint=False):
            x, y = GOAL[0] - dist * math.cos(bearing), GOAL[1] - dist * math.sin(bearing)
            starts += [Pose(x, y, wrap_angle(bearing - th)) for th in errors]
    rng = np.random.default_rng(20241214)
    for _ in range(100):
        dist, ang, psi = rng.uniform(1.0, 10.0), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
        starts.append(Pose(GOAL[0] + dist * math.cos(ang), GOAL[1] + dist * math.sin(ang), psi))
    return starts


STARTS = lyapunov_starts()


def lyapunov(state: Pose) -> float:
    e, theta_e = tracking_errors(state, GOAL)
    return 0.5 * e * e + 0.5 * theta_e * theta_e


def drive_to_goal(start: Pose, params: ControllerParams, tolerance: float, cap: int) -> tuple[float, bool, int]:
    """Drive straight at GOAL (no path); return (largest one-step rise of V, reached, steps)."""
    state, v_now, worst = start, lyapunov(start), -math.inf
    for step in range(cap):
        if math.dist(state[:2], GOAL) <= tolerance:
            return worst, True, step
        cmd = control(state, GOAL, params)
        state = unicycle_step(state, cmd.v, cmd.w, params.dt)
        v_next = lyapunov(state)
        worst = max(worst, v_next - v_now)
        v_now = v_next
    return worst, math.dist(state[:2], GOAL) <= tolerance, cap


def max_rise(params: ControllerParams, tolerance: float | None = None, cap: int = 1000) -> tuple[float, bool, int]:
    runs = [drive_to_goal(s, params, params.goal_tolerance if tolerance is None else tolerance, cap) for s in STARTS]
    return max(r[0] for r in runs), all(r[1] for r in runs), max(r[2] for r in runs)


def test_start_set_covers_the_circle():
    assert len(STARTS) >= 100
    dists, errors = zip(*(tracking_errors(s, GOAL) for s in STARTS), strict=True)
    assert 1.0 - 1e-9 <= min(dists) and max(dists) <= 10.0 + 1e-9
    errors = np.array(errors)
    assert errors.min() < -3.1 and errors.max() == pytest.approx(math.pi)
    assert (np.abs(errors) > math.pi / 2).sum() >= 50
    hist, _ = np.histogram(errors, bins=8, range=(-math.pi, math.pi))
    assert (hist > 0).all()


def test_lyapunov_never_rises_with_the_defaults():
    rise, reached, steps = max_rise(ControllerParams())
    assert rise <= V_RISE_TOL, f"V rose by {rise:.3e} in one step"
    assert reached and steps <= 300  # 10 m at 1 m/s plus a half turn: ~235 steps


def test_lyapunov_never_rises_near_the_goal():
    # Far inside the tolerance the exact-step discretisation still contracts V (the law is scale-free in e).
    rise, reached, _ = max_rise(ControllerParams(), tolerance=1e-6)
    assert rise <= V_RISE_TOL and reached


def test_lyapunov_rises_when_k_w_below_k_v_over_2():
    # Near theta_e = 0, dV/dt ~ -k_v e^2 + (k_v - 2 k_w) theta_e^2: the heading error grows when the robot is close.
    rise, _, _ = max_rise(ControllerParams(k_w=0.3, allow_unstable=True))
    assert rise > 1e-4


def test_lyapunov_rises_with_omega_only_clipping():
    # Omega-only clipping can only raise V when w_max < k_v / 2 (see ControllerParams); with the same small
    # w_max the design's common factor keeps V falling, so the saturation rule is what makes the difference.
    rise_common, reached, _ = max_rise(ControllerParams(w_max=0.3), cap=2000)
    assert rise_common <= V_RISE_TOL and reached
    rise_omega, _, _ = max_rise(ControllerParams(w_max=0.3, saturation="omega_only", allow_unstable=True), cap=2000)
    assert rise_omega > 1e-4


# ---------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    ("kwargs", "condition"),
    [
        ({"k_w": 0.4}, "k_w > k_v / 2"),
        ({"k_w": 0.5}, "k_w > k_v / 2"),
        ({"dt": 0.5}, "dt * max(k_v, 2 k_w) <= 1"),
        ({"k_v": 4.0, "k_w": 3.0, "dt": 0.2}, "dt * max(k_v, 2 k_w) <= 1"),
        ({"w_max": 0.3, "saturation": "omega_only"}, "w_max >= k_v / 2"),
    ],
)
def test_params_stability_conditions(kwargs, condition):
    with pytest.raises(ValueError, match=r"stability condition") as info:
        ControllerParams(**kwargs)
    assert condition in str(info.value)
    assert ControllerParams(**kwargs, allow_unstable=True).allow_unstable


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k_v": 0.0},
        {"dt": -0.05},
        {"w_max": math.inf},
        {"lookahead": math.nan},
        {"goal_tolerance": "0.3"},
        {"saturation": "clip"},
    ],
)
def test_params_rejects_bad_values_even_when_unstable_allowed(kwargs):
    with pytest.raises(ValueError, match="ControllerParams"):
        ControllerParams(**kwargs, allow_unstable=True)


def test_params_defaults_are_the_designs_and_frozen():
    p = ControllerParams()
    assert (p.k_v, p.k_w, p.dt, p.v_max, p.w_max, p.lookahead, p.goal_tolerance) == (1.0, 1.5, 0.05, 1.0, 1.5, 1.0, 0.3)
    assert p.saturation == "common" and not p.allow_unstable
    with pytest.raises(AttributeError):
        p.k_v = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ControllerParams(1.0, 1.5)  # type: ignore[misc]  # keyword-only


# ---------------------------------------------------------------- wrap and the law


def test_wrap_angle_half_open_interval():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25, abs=1e-15)
    assert wrap_angle(-math.pi - 0.25) == pytest.approx(math.pi - 0.25, abs=1e-15)
    assert wrap_angle(-math.pi + 1e-12) == pytest.approx(-math.pi + 1e-12, abs=1e-15)
    rng = np.random.default_rng(3)
    for a in rng.uniform(-50.0, 50.0, 1000):
        w = wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-12) and math.sin(w) == pytest.approx(math.sin(a), abs=1e-12)


def test_control_matches_the_law_when_unsaturated():
    p = ControllerParams()
    state, target = Pose(0.3, -0.2, 0.4), (0.8, 0.1)
    e, th = tracking_errors(state, target)
    v, w = control(state, target, p)
    assert v == pytest.approx(p.k_v * e * math.cos(th)) and w == pytest.approx(p.k_w * (math.cos(th) * math.sin(th) + th))
    assert abs(w) < p.w_max and 0 < v < p.v_max


def test_common_saturation_keeps_the_v_over_w_ratio():
    p = ControllerParams()
    unlimited = ControllerParams(v_max=1e9, w_max=1e9)
    for theta_e in (0.7, 1.0, 1.3, -0.9, -1.4):
        state, target = Pose(0.0, 0.0, -theta_e), (0.6, 0.0)  # close enough that v is not clipped by v_max
        raw, sat = control(state, target, unlimited), control(state, target, p)
        assert abs(raw.w) > p.w_max and raw.v < p.v_max
        assert abs(sat.w) == pytest.approx(p.w_max)
        assert sat.v / sat.w == pytest.approx(raw.v / raw.w, rel=1e-12)
        omega = control(state, target, ControllerParams(saturation="omega_only"))
        assert omega.w == math.copysign(p.w_max, raw.w) and omega.v == raw.v


def test_v_is_clipped_to_zero_and_v_max_before_scaling():
    p = ControllerParams()
    far = control(Pose(0.0, 0.0, 0.0), (50.0, 0.1), p)
    assert far.v == p.v_max and abs(far.w) < p.w_max
    behind = control(Pose(0.0, 0.0, 0.0), (-3.0, 0.5), p)
    assert behind.v == 0.0 and behind.w == p.w_max  # turn left toward a target behind-left
    exactly_behind = control(Pose(0.0, 0.0, 0.0), (-3.0, 0.0), p)
    assert exactly_behind == Command(0.0, p.w_max)  # theta_e = +pi: the half-open wrap picks left
    # Far and 60 degrees off: v clipped to v_max, then w > w_max scales the clipped v.
    cmd = control(Pose(0.0, 0.0, 0.0), (5.0 * math.cos(1.0), 5.0 * math.sin(1.0)), p)
    raw_w = p.k_w * (math.cos(1.0) * math.sin(1.0) + 1.0)
    assert cmd.w == pytest.approx(p.w_max) and cmd.v == pytest.approx(p.v_max * p.w_max / raw_w)


def test_control_on_the_target_and_bad_input():
    assert control(Pose(1.0, 2.0, 0.3), (1.0, 2.0)) == Command(0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        control(Pose(math.nan, 0.0, 0.0), (1.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        control(Pose(0.0, 0.0, 0.0), (math.inf, 0.0))


# ---------------------------------------------------------------- unicycle integration


def euler(state: Pose, v: float, w: float, dt: float, n: int = 1_000_000) -> np.ndarray:
    h = dt / n
    psi = state.psi + w * h * np.arange(n)
    return np.array([state.x + v * h * np.cos(psi).sum(), state.y + v * h * np.sin(psi).sum(), state.psi + w * dt])


@pytest.mark.parametrize(
    ("v", "w", "dt"),
    [(1.0, 0.0, 1.0), (1.0, 1e-9, 1.0), (0.7, 1.5, 1.0), (0.4, -2.0, 2.0), (0.0, 1.5, 0.05), (1.0, 1.5, 0.05), (2.0, 4e-4, 0.5)],
)
def test_unicycle_step_matches_fine_euler(v, w, dt):
    start = Pose(0.5, -1.0, 2.8)
    exact, ref = unicycle_step(start, v, w, dt), euler(start, v, w, dt)
    assert exact[0] == pytest.approx(ref[0], abs=1e-5 * max(v * dt, 1e-3))
    assert exact[1] == pytest.approx(ref[1], abs=1e-5 * max(v * dt, 1e-3))
    assert wrap_angle(exact.psi - ref[2]) == pytest.approx(0.0, abs=1e-12)
    assert -math.pi < exact.psi <= math.pi


def test_unicycle_step_arc_and_straight_limit():
    quarter = unicycle_step(Pose(0.0, 0.0, 0.0), 1.0, math.pi / 2, 1.0)
    r = 2 / math.pi
    assert quarter == pytest.approx((r, r, math.pi / 2), abs=1e-15)
    straight = unicycle_step(Pose(1.0, 1.0, math.pi / 4), 2.0, 0.0, 0.5)
    assert straight == pytest.approx((1.0 + math.sqrt(0.5), 1.0 + math.sqrt(0.5), math.pi / 4), abs=1e-15)
    # Continuous across the switch to the sinc series (half-angle 1e-4).
    below, above = (unicycle_step(Pose(0.0, 0.0, 0.3), 1.0, w, 1.0) for w in (2e-4 * (1 - 1e-9), 2e-4 * (1 + 1e-9)))
    assert np.allclose(below, above, rtol=0, atol=1e-12)  # w differs by 4e-13
    with pytest.raises(ValueError, match="dt"):
        unicycle_step(Pose(0.0, 0.0, 0.0), 1.0, 0.0, -0.1)


# ---------------------------------------------------------------- look-ahead target

STRAIGHT = [[0.0, 0.0], [10.0, 0.0]]
L_PATH = [[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]]


def test_lookahead_on_a_straight_path():
    assert lookahead_target(STRAIGHT, (3.0, 0.5), 1.0) == ((4.0, 0.0), 3.0, False)
    assert lookahead_target(STRAIGHT, (-2.0, 1.0), 1.0) == ((1.0, 0.0), 0.0, False)
    near_end = lookahead_target(STRAIGHT, (9.5, 0.0), 1.0)
    assert near_end.target == (10.0, 0.0) and near_end.is_goal and near_end.progress == 9.5
    assert lookahead_target(STRAIGHT, (12.0, 0.0), 1.0).is_goal


def test_lookahead_progress_is_monotone():
    # The robot is back at x = 2, but it already reached s = 5: the target stays ahead of s = 5.
    assert lookahead_target(STRAIGHT, (2.0, 0.0), 1.0, progress=5.0) == ((6.0, 0.0), 5.0, False)
    # max_advance caps how far the closest point may jump in one call.
    assert lookahead_target(STRAIGHT, (8.0, 0.0), 1.0, progress=2.0, max_advance=1.0) == ((4.0, 0.0), 3.0, False)


def test_lookahead_on_an_l_shaped_path():
    before_corner = lookahead_target(L_PATH, (4.5, 0.2), 1.0)
    assert before_corner.progress == pytest.approx(4.5)
    assert before_corner.target == pytest.approx((5.0, 0.5)) and not before_corner.is_goal
    after_corner = lookahead_target(L_PATH, (4.8, 0.8), 1.0)  # closer to the second leg
    assert after_corner.progress == pytest.approx(5.8) and after_corner.target == pytest.approx((5.0, 1.8))
    end = lookahead_target(L_PATH, (5.0, 4.2), 1.0)
    assert end.is_goal and end.target == (5.0, 5.0)
    # Within 1 m of the goal as the crow flies but not along the path: keep following the path.
    hook = [[0.0, 0.0], [0.0, 3.0], [0.8, 3.0], [0.8, 0.0]]
    assert not lookahead_target(hook, (0.1, 0.5), 1.0).is_goal


def test_lookahead_does_not_skip_to_a_later_stretch_nearby():
    u_turn = [[0.0, 0.0], [5.0, 0.0], [5.0, 1.0], [0.0, 1.0]]
    robot = (1.0, 0.6)  # 0.6 m from the first leg, 0.4 m from the return leg
    windowed = lookahead_target(u_turn, robot, 1.0, progress=1.0, max_advance=1.0)
    assert windowed.progress == pytest.approx(1.0) and windowed.target == pytest.approx((2.0, 0.0))
    assert lookahead_target(u_turn, robot, 1.0, progress=1.0).progress == pytest.approx(10.0)  # unbounded search jumps


def test_lookahead_degenerate_and_bad_paths():
    assert lookahead_target([[1.0, 2.0]], (0.0, 0.0), 1.0) == ((1.0, 2.0), 0.0, True)
    repeated = [[0.0, 0.0], [0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 4.0]]
    assert lookahead_target(repeated, (2.5, -0.1), 1.0).target == pytest.approx((3.0, 0.5))
    for bad in ([1.0, 2.0], np.zeros((0, 2)), [[0.0, 0.0, 0.0]], [[0.0, math.nan]]):
        with pytest.raises(ValueError, match="path_xy"):
            lookahead_target(bad, (0.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="lookahead"):
        lookahead_target(STRAIGHT, (0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="position"):
        lookahead_target(STRAIGHT, (math.nan, 0.0), 1.0)
    with pytest.raises(ValueError, match="max_advance"):
        lookahead_target(STRAIGHT, (0.0, 0.0), 1.0, max_advance=-1.0)
    assert lookahead_target(STRAIGHT, (0.0, 0.0), 1.0, progress=20.0) == ((10.0, 0.0), 10.0, True)


# ---------------------------------------------------------------- closed loop


def distance_to_polyline(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.clip(((points[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def test_follow_path_reaches_the_end_of_an_l_shaped_path():
    params = ControllerParams()
    res = follow_path(L_PATH, (0.0, 0.0, 0.0), params, 1000)
    assert res.success and res.reason == "goal"
    assert res.final_distance <= params.goal_tolerance
    assert 200 <= res.steps < 400  # 10 m at <= 1 m/s: at least 200 steps of 0.05 s
    assert res.states.shape == (res.steps + 1, 3) and res.controls.shape == (res.steps, 2)
    assert res.targets.shape == (res.steps, 2)
    assert tuple(res.states[0]) == (0.0, 0.0, 0.0)
    assert (res.controls[:, 0] >= 0).all() and (res.controls[:, 0] <= params.v_max + 1e-12).all()
    assert (np.abs(res.controls[:, 1]) <= params.w_max + 1e-12).all()
    # The corner is cut, but by less than the look-ahead distance.
    assert distance_to_polyline(res.states[:, :2], np.array(L_PATH)).max() < 0.5
    # The target never moves back along the path (arc length: x on the first leg, 5 + y on the second).
    s = np.where(res.targets[:, 1] == 0.0, res.targets[:, 0], 5.0 + res.targets[:, 1])
    assert (np.diff(s) >= -1e-12).all()
    # Exact integration: each pose follows from the previous one and its command.
    for k in (0, 57, res.steps - 1):
        assert np.allclose(unicycle_step(tuple(res.states[k]), *res.controls[k], params.dt), res.states[k + 1], atol=1e-15)


def test_follow_path_starting_away_from_the_path_and_facing_backwards():
    res = follow_path(L_PATH, (-1.0, 1.5, math.pi), ControllerParams(), 1000)
    assert res.success


def test_follow_path_stops_at_a_collision():
    obstacle, radius = np.array([5.0, 2.0]), 0.3

    def hits(p0: np.ndarray, p1: np.ndarray) -> bool:
        assert p0.shape == (2,) and p1.shape == (2,)
        return bool(distance_to_polyline(obstacle[None], np.stack([p0, p1 + 1e-12]))[0] < radius)

    res = follow_path(L_PATH, (0.0, 0.0, 0.0), ControllerParams(), 1000, collision_check=hits)
    assert not res.success and res.reason == "collision"
    assert np.linalg.norm(res.states[-2, :2] - obstacle) >= radius > distance_to_polyline(obstacle[None], res.states[-2:, :2])[0]


def test_follow_path_step_cap_and_trivial_cases():
    capped = follow_path(L_PATH, (0.0, 0.0, 0.0), ControllerParams(), 5)
    assert capped.reason == "max_steps" and not capped.success and capped.steps == 5 and capped.states.shape == (6, 3)
    at_goal = follow_path(L_PATH, (5.0, 4.9, 0.0), ControllerParams(), 0)
    assert at_goal.success and at_goal.steps == 0 and at_goal.controls.shape == (0, 2)
    single = follow_path([[3.0, 4.0]], (0.0, 0.0, -2.0), ControllerParams(), 1000)  # a one-point path is a fixed goal
    assert single.success
    with pytest.raises(ValueError, match="max_steps"):
        follow_path(L_PATH, (0.0, 0.0, 0.0), ControllerParams(), -1)
    with pytest.raises(ValueError, match="start_state"):
        follow_path(L_PATH, (0.0, 0.0), ControllerParams(), 10)


# ---------------------------------------------------------------- no torch in navigation


def _imports_only_core(node: ast.AST) -> bool:
    return isinstance(node, ast.ImportFrom) and all(alias.name == "_core" for alias in node.names)


def test_nav_sources_import_only_numpy_and_the_standard_library():
    # Nothing under tenext.nav asks for torch: besides numpy it may use the compiled core and the
    # torch-free data modules (the simulator and label maps, which tests/test_imports.py loads with torch blocked).
    allowed = set(sys.stdlib_module_names) | {"numpy"}
    allowed_tenext = ("tenext.nav", "tenext._core", "tenext._atomic", "tenext.data.synthetic", "tenext.data.labels")
    sources = sorted(NAV_DIR.glob("*.py"))
    assert {p.name for p in sources} >= {"__init__.py", "controller.py"}
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [] if node.level else [node.module or ""]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                ok = top in allowed or name.startswith(allowed_tenext) or (name == "tenext" and _imports_only_core(node))
                assert ok, f"{path.name} imports {name}"


def test_nav_imports_with_torch_blocked():
    # A stub parent package skips tenext/__init__.py (which needs torch and the compiled core).
    code = (
        "import sys, types\n"
        "sys.modules['torch'] = None\n"
        f"pkg = types.ModuleType('tenext'); pkg.__path__ = [{str(NAV_DIR.parent)!r}]; sys.modules['tenext'] = pkg\n"
        "import tenext.nav, tenext.nav.controller as c\n"
        "assert c.follow_path([[0, 0], [2, 0]], (0, 0, 0)).success\n"
        "bad = sorted(m for m in sys.modules if m.startswith('tenext.') and not m.startswith('tenext.nav'))\n"
        "assert not bad, bad\n"
        "assert sys.modules['torch'] is None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_docstring_examples():
    assert doctest.testmod(ctl, raise_on_error=False).failed == 0
    assert set(tenext.nav.__all__) == set(ctl.__all__)
