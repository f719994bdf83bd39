"""Path-following controller for a unicycle robot (DESIGN.md section 7).

The robot drives toward a target point with the Lyapunov-based law of the TE-NeXt paper,

    v = k_v ||e|| cos(theta_e),    w = k_w cos(theta_e) sin(theta_e) + k_w theta_e,

where ``e`` is the vector from the robot to the target and ``theta_e`` the bearing of the target seen from
the robot's heading, wrapped to (-pi, pi]. With ``V = ||e||^2 / 2 + theta_e^2 / 2`` the closed loop has

    dV/dt = -v ||e|| cos(theta_e) + theta_e (v sin(theta_e) / ||e|| - w),

which is linear in ``(v, w)``. That is why saturation must scale both inputs by one common factor: a
positive factor keeps the sign of ``dV/dt``, whereas clipping ``w`` alone changes the mix of the two terms
and makes ``V`` rise near the target when ``w_max < k_v / 2`` (see `ControllerParams`). Clipping ``v`` to
``[0, v_max]`` is safe on its own: write ``dV/dt = v a - theta_e w``; ``theta_e w >= 0`` always, so if ``a <= 0``
both terms stay <= 0 for any ``v >= 0``, and if ``a > 0`` lowering ``v`` only lowers ``dV/dt``.

Along a path the target is a look-ahead point (`lookahead_target`); `follow_path` runs the whole closed
loop with the exact unicycle integration of `unicycle_step`.

This module uses only numpy and the standard library: navigation never imports torch.

Examples
--------
>>> from tenext.nav.controller import ControllerParams, follow_path
>>> result = follow_path([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]], (0.0, 0.0, 0.0), ControllerParams(), 2000)
>>> result.success, result.reason
(True, 'goal')
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

__all__ = [
    "Command",
    "ControllerParams",
    "FollowResult",
    "Lookahead",
    "Pose",
    "control",
    "follow_path",
    "lookahead_target",
    "tracking_errors",
    "unicycle_step",
    "wrap_angle",
]

_TAU = 2.0 * math.pi
_SINC_SERIES_BELOW = 1e-4
"""Below this half-angle ``sin(h) / h`` is evaluated as ``1 - h^2 / 6`` (error < 1e-17, no cancellation)."""

Saturation = Literal["common", "omega_only"]


class Pose(NamedTuple):
    """A planar robot pose: position ``(x, y)`` in metres and heading ``psi`` in radians."""

    x: float
    y: float
    psi: float


class Command(NamedTuple):
    """A unicycle command: forward speed ``v`` (m/s) and turn rate ``w`` (rad/s)."""

    v: float
    w: float


@dataclass(frozen=True, kw_only=True)
class ControllerParams:
    """Gains, limits and step of the path-following controller.

    The defaults are DESIGN.md's. Construction checks the two conditions under which the closed loop's
    Lyapunov function ``V = ||e||^2 / 2 + theta_e^2 / 2`` cannot rise:

    - ``k_w > k_v / 2``: near ``theta_e = 0``, ``dV/dt ~ -k_v ||e||^2 - (2 k_w - k_v) theta_e^2``, so a smaller
      ``k_w`` lets the heading error grow whenever the robot is close to its target.
    - ``dt * max(k_v, 2 k_w) <= 1``: the inputs are held for ``dt``; the linearised per-step contraction factors
      of ``||e||`` and ``theta_e`` are ``1 - k_v dt`` and ``1 - (2 k_w - k_v) dt``, and a larger step overshoots.
    - only with ``saturation="omega_only"``: ``w_max >= k_v / 2``. With ``w`` clipped alone,
      ``dV/dt <= |theta_e| (k_v |sin(2 theta_e)| / 2 - w_max)`` once ``|w|`` hits the limit, and the bound is
      reached near the target at ``|theta_e| ~ pi / 4``; so omega-only clipping only lets ``V`` rise when
      ``w_max < k_v / 2``. (With the common factor any ``w_max`` is safe.)

    Parameters
    ----------
    k_v : float
        Speed gain (1/s): ``v = k_v ||e|| cos(theta_e)`` before saturation.
    k_w : float
        Turn gain (1/s): ``w = k_w (cos(theta_e) sin(theta_e) + theta_e)`` before saturation.
    dt : float
        Control period (s); the command is held constant over it.
    v_max : float
        Forward speed limit (m/s); ``v`` is clipped to ``[0, v_max]`` (the robot never reverses).
    w_max : float
        Turn-rate limit (rad/s).
    lookahead : float
        Distance (m) along the path from the robot's closest path point to its target point.
    goal_tolerance : float
        The run succeeds once the robot is this close (m) to the final path point.
    saturation : {"common", "omega_only"}
        ``"common"`` (the design's rule) scales ``v`` and ``w`` by one factor when ``|w| > w_max``;
        ``"omega_only"`` clips ``w`` alone, which makes ``V`` rise when ``w_max < k_v / 2`` and exists only to
        demonstrate that.
    allow_unstable : bool
        Skip the two stability checks (the positivity checks still apply). For tests that show what
        breaks when the conditions are violated.

    Raises
    ------
    ValueError
        If a value is not finite and positive, ``saturation`` is unknown, or (unless ``allow_unstable``)
        a stability condition is violated; the message names the condition.
    """

    k_v: float = 1.0
    k_w: float = 1.5
    dt: float = 0.05
    v_max: float = 1.0
    w_max: float = 1.5
    lookahead: float = 1.0
    goal_tolerance: float = 0.3
    saturation: Saturation = "common"
    allow_unstable: bool = False

    def __post_init__(self) -> None:
        for name in ("k_v", "k_w", "dt", "v_max", "w_max", "lookahead", "goal_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ControllerParams.{name} must be a finite number > 0, got {value!r}")
        if self.saturation not in ("common", "omega_only"):
            raise ValueError(f"ControllerParams.saturation must be 'common' or 'omega_only', got {self.saturation!r}")
        if self.allow_unstable:
            return
        if not self.k_w > self.k_v / 2:
            raise ValueError(
                f"stability condition k_w > k_v / 2 violated: k_w = {self.k_w}, k_v / 2 = {self.k_v / 2} "
                "(pass allow_unstable=True to build it anyway)"
            )
        if not self.dt * max(self.k_v, 2 * self.k_w) <= 1:
            raise ValueError(
                f"stability condition dt * max(k_v, 2 k_w) <= 1 violated: {self.dt} * {max(self.k_v, 2 * self.k_w)} "
                f"= {self.dt * max(self.k_v, 2 * self.k_w)} (pass allow_unstable=True to build it anyway)"
            )
        if self.saturation == "omega_only" and not self.w_max >= self.k_v / 2:
            raise ValueError(
                f"stability condition w_max >= k_v / 2 (needed by omega-only clipping) violated: w_max = {self.w_max}, "
                f"k_v / 2 = {self.k_v / 2} (pass allow_unstable=True to build it anyway)"
            )


_DEFAULT_PARAMS = ControllerParams()


def wrap_angle(angle: float) -> float:
    """Wrap an angle to ``(-pi, pi]``.

    The half-open interval makes the wrap a function: a target exactly behind the robot has
    ``theta_e = +pi`` (turn left), never ``-pi``, so the command is deterministic.

    Parameters
    ----------
    angle : float
        Any finite angle in radians.

    Returns
    -------
    float
        ``angle`` plus a multiple of ``2 pi``, in ``(-pi, pi]``.

    Examples
    --------
    >>> wrap_angle(-math.pi), wrap_angle(3 * math.pi / 2)
    (3.141592653589793, -1.5707963267948966)
    """
    wrapped = math.remainder(angle, _TAU)
    return math.pi if wrapped <= -math.pi else wrapped


def tracking_errors(state: Sequence[float], target: Sequence[float]) -> tuple[float, float]:
    """Distance and wrapped bearing error from a pose to a target point.

    Parameters
    ----------
    state : sequence of float
        ``(x, y, psi)``.
    target : sequence of float
        ``(x_t, y_t)``.

    Returns
    -------
    tuple of float
        ``(||e||, theta_e)`` with ``theta_e = wrap(atan2(y_t - y, x_t - x) - psi)``; ``theta_e`` is
        ``wrap(-psi)`` when the robot is exactly on the target (the bearing is undefined there).
    """
    x, y, psi = state
    dx = float(target[0]) - x
    dy = float(target[1]) - y
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - psi)


def control(state: Sequence[float], target: Sequence[float], params: ControllerParams | None = None) -> Command:
    """The saturated control law for driving a unicycle to a target point.

    Parameters
    ----------
    state : sequence of float
        The robot pose ``(x, y, psi)``.
    target : sequence of float
        The target point ``(x_t, y_t)``.
    params : ControllerParams, optional
        Gains and limits; DESIGN.md's defaults when omitted.

    Returns
    -------
    Command
        ``(v, w)`` with ``0 <= v <= v_max`` and ``|w| <= w_max``. ``(0, 0)`` when the robot is exactly on
        the target, where the bearing and so the law are undefined.

    Raises
    ------
    ValueError
        If the pose or target is not finite.

    Notes
    -----
    ``v`` is clipped to ``[0, v_max]`` first. Then, if ``|w| > w_max``, the "common" rule multiplies both
    ``v`` and ``w`` by ``w_max / |w|``: ``dV/dt`` is linear in ``(v, w)``, so this keeps its sign, and the
    path the robot drives is the unsaturated one, only slower. "omega_only" clips ``w`` alone.

    Examples
    --------
    >>> control((0.0, 0.0, 0.0), (2.0, 0.0))
    Command(v=1.0, w=0.0)
    >>> v, w = control((0.0, 0.0, 0.0), (0.0, 2.0))  # target 90 degrees left: turn in place, as fast as allowed
    >>> round(v, 12), round(w, 12)
    (0.0, 1.5)
    """
    p = _DEFAULT_PARAMS if params is None else params
    x, y, psi = (float(c) for c in state)
    xt, yt = float(target[0]), float(target[1])
    if not all(math.isfinite(c) for c in (x, y, psi, xt, yt)):
        raise ValueError(f"control() needs a finite pose and target, got state={tuple(state)}, target={tuple(target)}")
    dx, dy = xt - x, yt - y
    dist = math.hypot(dx, dy)
    if dist == 0.0:
        return Command(0.0, 0.0)
    theta_e = wrap_angle(math.atan2(dy, dx) - psi)
    cos_t = math.cos(theta_e)
    v = p.k_v * dist * cos_t
    w = p.k_w * (cos_t * math.sin(theta_e) + theta_e)
    v = min(max(v, 0.0), p.v_max)
    if abs(w) > p.w_max:
        if p.saturation == "common":
            factor = p.w_max / abs(w)
            v *= factor
            w *= factor
        else:
            w = math.copysign(p.w_max, w)
    return Command(v, w)


def unicycle_step(state: Sequence[float], v: float, w: float, dt: float) -> Pose:
    """Integrate the unicycle exactly over ``dt`` with constant ``(v, w)``.

    With a constant turn rate the robot drives a circular arc; the chord of that arc has length
    ``v dt sinc(w dt / 2)`` and the direction of the mid-arc heading ``psi + w dt / 2``. Writing the step
    this way is exact for every ``w`` and has no ``v / w`` term, so the straight-line limit ``w -> 0`` needs
    no special branch beyond evaluating ``sinc`` by its series near 0.

    Parameters
    ----------
    state : sequence of float
        ``(x, y, psi)``.
    v : float
        Forward speed (m/s).
    w : float
        Turn rate (rad/s).
    dt : float
        Duration (s), >= 0.

    Returns
    -------
    Pose
        The pose after ``dt``, heading wrapped to ``(-pi, pi]``.

    Raises
    ------
    ValueError
        If ``dt`` is negative or not a number.

    Examples
    --------
    >>> p = unicycle_step((0.0, 0.0, 0.0), 1.0, math.pi / 2, 1.0)  # a quarter circle of radius 2 / pi
    >>> round(p.x, 6), round(p.y, 6), round(p.psi, 6)
    (0.63662, 0.63662, 1.570796)
    """
    if not dt >= 0:
        raise ValueError(f"dt must be >= 0, got {dt}")
    x, y, psi = state
    half = 0.5 * w * dt
    sinc = math.sin(half) / half if abs(half) > _SINC_SERIES_BELOW else 1.0 - half * half / 6.0
    chord = v * dt * sinc
    mid = psi + half
    return Pose(x + chord * math.cos(mid), y + chord * math.sin(mid), wrap_angle(psi + w * dt))


class Lookahead(NamedTuple):
    """The result of `lookahead_target`.

    Attributes
    ----------
    target : tuple of float
        The point ``(x, y)`` to steer at.
    progress : float
        Arc length (m) along the path of the closest admissible path point; pass it back as ``progress``
        on the next call so the target never moves backwards.
    is_goal : bool
        Whether ``target`` is the final path point.
    """

    target: tuple[float, float]
    progress: float
    is_goal: bool


class _Polyline:
    """A path with its segment geometry precomputed, so each look-ahead query is a few vector operations."""

    def __init__(self, path_xy: np.ndarray | Sequence[Sequence[float]]) -> None:
        pts = np.asarray(path_xy, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
            raise ValueError(f"path_xy must have shape (N, 2) with N >= 1, got {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("path_xy must be finite")
        seg = np.diff(pts, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        keep = length > 0  # repeated vertices carry no direction
        self.start = pts[:-1][keep]
        self.seg = seg[keep]
        self.length = length[keep]
        self.s0 = np.concatenate([[0.0], np.cumsum(self.length)])[:-1] if keep.any() else np.zeros(0)
        self.total = float(self.length.sum())
        self.goal = (float(pts[-1, 0]), float(pts[-1, 1]))

    def point_at(self, s: float) -> tuple[float, float]:
        """The path point at arc length ``s`` (clamped to the path)."""
        if s >= self.total or self.length.size == 0:
            return self.goal
        i = max(int(np.searchsorted(self.s0, s, side="right")) - 1, 0)
        t = (s - self.s0[i]) / self.length[i]
        return float(self.start[i, 0] + t * self.seg[i, 0]), float(self.start[i, 1] + t * self.seg[i, 1])

    def lookahead(self, position: Sequence[float], lookahead: float, progress: float, max_advance: float | None) -> Lookahead:
        """See `lookahead_target`."""
        px, py = float(position[0]), float(position[1])
        if self.length.size == 0:  # a single point (or repeats of one)
            return Lookahead(self.goal, 0.0, True)
        lo = max(progress, 0.0)
        hi = self.total if max_advance is None else min(self.total, lo + max_advance)
        # The admissible arc-length interval on each segment, and the projection clamped into it.
        s_lo = np.maximum(self.s0, lo)
        s_hi = np.minimum(self.s0 + self.length, hi)
        ok = s_lo <= s_hi
        rel = np.array([px, py]) - self.start
        s_proj = self.s0 + (rel[:, 0] * self.seg[:, 0] + rel[:, 1] * self.seg[:, 1]) / self.length
        s_clamped = np.clip(s_proj, s_lo, np.maximum(s_lo, s_hi))
        t = (s_clamped - self.s0) / self.length
        cx = self.start[:, 0] + t * self.seg[:, 0]
        cy = self.start[:, 1] + t * self.seg[:, 1]
        d2 = np.where(ok, (cx - px) ** 2 + (cy - py) ** 2, np.inf)
        if not np.isfinite(d2).any():  # progress already at the end of the path
            return Lookahead(self.goal, self.total, True)
        closest = float(s_clamped[int(np.argmin(d2))])
        s_target = closest + lookahead
        if s_target >= self.total:
            return Lookahead(self.goal, closest, True)
        return Lookahead(self.point_at(s_target), closest, False)


def lookahead_target(
    path_xy: np.ndarray | Sequence[Sequence[float]],
    position: Sequence[float],
    lookahead: float,
    *,
    progress: float = 0.0,
    max_advance: float | None = None,
) -> Lookahead:
    """The point ``lookahead`` metres along the path ahead of the closest path point to ``position``.

    The controller steers at a point ahead of the robot rather than at the nearest vertex: it keeps the
    commanded speed near ``k_v * lookahead`` and smooths the corners of an RRT path. Progress is monotone:
    the closest point is searched only at arc length >= ``progress`` (and, with ``max_advance``, no more
    than that beyond it), so the robot never steers back to a point it has passed and cannot skip ahead to
    a later stretch of path that happens to pass nearby (which could cut through an obstacle the path
    goes around). Once the robot is within ``lookahead`` of the final point along the path (the look-ahead
    point would fall beyond it), the target is the final point itself. "Within" is measured along the path,
    not as the crow flies: a goal 0.8 m away behind a wall the path goes around is still 3 m of path away.

    Parameters
    ----------
    path_xy : array_like, shape (N, 2)
        Path vertices in order, N >= 1; repeated vertices are allowed.
    position : sequence of float
        The robot position ``(x, y)``.
    lookahead : float
        Look-ahead distance (m), > 0.
    progress : float, optional
        Arc length reached so far (the ``progress`` of the previous call); 0 searches the whole path.
    max_advance : float, optional
        The most the closest point may advance past ``progress`` in this call; ``None`` = no limit.

    Returns
    -------
    Lookahead
        ``(target, progress, is_goal)``.

    Raises
    ------
    ValueError
        If the path is not finite with shape (N, 2), N >= 1, ``lookahead`` is not > 0, ``max_advance`` is
        negative, or ``position`` or ``progress`` is not finite.

    Examples
    --------
    >>> lookahead_target([[0.0, 0.0], [10.0, 0.0]], (3.0, 0.5), 1.0)
    Lookahead(target=(4.0, 0.0), progress=3.0, is_goal=False)
    """
    if not (math.isfinite(lookahead) and lookahead > 0):
        raise ValueError(f"lookahead must be a finite number > 0, got {lookahead}")
    if not math.isfinite(progress) or (max_advance is not None and not max_advance >= 0):
        raise ValueError(f"progress must be finite and max_advance >= 0 or None, got {progress}, {max_advance}")
    if len(position) < 2 or not (math.isfinite(position[0]) and math.isfinite(position[1])):
        raise ValueError(f"position must be a finite (x, y), got {tuple(position)}")
    return _Polyline(path_xy).lookahead(position, lookahead, progress, max_advance)


@dataclass(frozen=True)
class FollowResult:
    """The outcome of `follow_path`.

    Attributes
    ----------
    states : numpy.ndarray, shape (steps + 1, 3)
        The driven poses ``(x, y, psi)``, starting with the start pose.
    controls : numpy.ndarray, shape (steps, 2)
        The command ``(v, w)`` held over each step.
    targets : numpy.ndarray, shape (steps, 2)
        The point steered at in each step.
    success : bool
        The robot ended within ``goal_tolerance`` of the final path point without a collision.
    steps : int
        Control steps taken.
    reason : {"goal", "collision", "max_steps"}
        Why the loop stopped.
    final_distance : float
        Distance (m) from the last pose to the final path point.
    """

    states: np.ndarray
    controls: np.ndarray
    targets: np.ndarray
    success: bool
    steps: int
    reason: Literal["goal", "collision", "max_steps"]
    final_distance: float


def follow_path(
    path_xy: np.ndarray | Sequence[Sequence[float]],
    start_state: Sequence[float],
    params: ControllerParams | None = None,
    max_steps: int = 10_000,
    collision_check: Callable[[np.ndarray, np.ndarray], bool] | None = None,
) -> FollowResult:
    """Drive a simulated unicycle along a path with the look-ahead controller.

    Each step picks the look-ahead target (monotone progress, advancing at most ``lookahead`` per step),
    computes the saturated command, and integrates the unicycle exactly over ``dt``. Once the target is
    the final point it stays the final point, so the last approach is the fixed-goal case that the
    Lyapunov argument covers.

    Parameters
    ----------
    path_xy : array_like, shape (N, 2)
        Path vertices, N >= 1; the last one is the goal.
    start_state : sequence of float
        Start pose ``(x, y, psi)``.
    params : ControllerParams, optional
        Controller parameters; DESIGN.md's defaults when omitted.
    max_steps : int, optional
        Step cap; the loop always ends by then.
    collision_check : callable, optional
        ``collision_check(p0, p1) -> bool``: whether the straight segment from ``p0`` to ``p1`` (each a
        float64 ``(2,)`` array) comes too close to an obstacle. It is called once per step on the chord
        of the driven arc (the arc deviates from its chord by at most ``v dt * w dt / 8``, under 1 cm at
        the defaults). A hit ends the run; the colliding pose is the last one in ``states``. The start
        pose itself is not checked.

    Returns
    -------
    FollowResult
        Trajectory, commands, targets, success flag, step count and why it stopped.

    Raises
    ------
    ValueError
        If the path or start pose is malformed or ``max_steps`` is negative.
    """
    p = _DEFAULT_PARAMS if params is None else params
    if int(max_steps) != max_steps or max_steps < 0:
        raise ValueError(f"max_steps must be an integer >= 0, got {max_steps}")
    path = _Polyline(path_xy)
    if len(start_state) != 3:
        raise ValueError(f"start_state must be (x, y, psi), got {tuple(start_state)}")
    pose = Pose(*(float(c) for c in start_state))
    if not all(math.isfinite(c) for c in pose):
        raise ValueError(f"start_state must be finite, got {tuple(start_state)}")
    gx, gy = path.goal
    states = [pose]
    controls: list[Command] = []
    targets: list[tuple[float, float]] = []
    progress = 0.0
    final = False
    reason: Literal["goal", "collision", "max_steps"] = "max_steps"
    while True:
        if math.hypot(gx - pose.x, gy - pose.y) <= p.goal_tolerance:
            reason = "goal"
            break
        if len(controls) >= max_steps:
            break
        if final:
            target = path.goal
        else:
            look = path.lookahead((pose.x, pose.y), p.lookahead, progress, p.lookahead)
            target, progress, final = look
        cmd = control(pose, target, p)
        nxt = unicycle_step(pose, cmd.v, cmd.w, p.dt)
        states.append(nxt)
        controls.append(cmd)
        targets.append(target)
        hit = collision_check is not None and bool(collision_check(np.array([pose.x, pose.y]), np.array([nxt.x, nxt.y])))
        pose = nxt
        if hit:
            reason = "collision"
            break
    return FollowResult(
        states=np.array(states, dtype=np.float64).reshape(-1, 3),
        controls=np.array(controls, dtype=np.float64).reshape(-1, 2),
        targets=np.array(targets, dtype=np.float64).reshape(-1, 2),
        success=reason == "goal",
        steps=len(controls),
        reason=reason,
        final_distance=math.hypot(gx - pose.x, gy - pose.y),
    )
