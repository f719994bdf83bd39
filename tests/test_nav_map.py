"""The navigation map: a closer look overrules a farther one, and only where it really looked."""

from __future__ import annotations

import numpy as np
from tenext.nav.world import TraversabilityMap


def _ground(cx: float, cy: float, n: int = 5, spread: float = 0.08) -> np.ndarray:
    """A few ground points around (cx, cy), inside one 0.2 m cell when (cx, cy) is a cell centre."""
    g = np.linspace(-spread, spread, n)
    gx, gy = np.meshgrid(g, g)
    return np.column_stack([cx + gx.ravel(), cy + gy.ravel(), np.zeros(gx.size)])


def _map(revise: float = 0.2) -> TraversabilityMap:
    """A map with one obstacle point at (20.1, 0.1), sensed from the origin (20 m away), and one added by hand."""
    world = TraversabilityMap(threshold=0.5, revise_cell=revise)
    far = np.vstack([[[20.1, 0.1, 0.0]], _ground(10.1, 0.1)])
    world.add_scan(far, np.r_[0.1, np.ones(far.shape[0] - 1)], (0.0, 0.0))
    world.add_obstacle_points(np.array([[30.1, 0.1]]))
    return world


def test_a_closer_look_that_finds_only_ground_drops_the_obstacle() -> None:
    world = _map()
    near = _ground(20.1, 0.1)
    world.add_scan(near, np.ones(near.shape[0]), (15.0, 0.0))  # 5 m away now
    np.testing.assert_array_equal(world.obstacles_xy, [[30.1, 0.1]])
    assert world.obstacle_tree().nearest_distance(np.array([[20.1, 0.1]]))[0] > 9.0  # the tree was rebuilt


def test_the_obstacle_stays_when_the_closer_look_still_sees_it_or_does_not_look() -> None:
    world = _map()
    near = np.vstack([_ground(20.1, 0.1), [[20.12, 0.12, 0.3]]])
    world.add_scan(near, np.r_[np.ones(near.shape[0] - 1), 0.2], (15.0, 0.0))  # ground and an obstacle in the cell
    assert [20.1, 0.1] in world.obstacles_xy.tolist()
    world = _map()
    elsewhere = _ground(20.5, 0.5)  # a neighbouring cell only
    world.add_scan(elsewhere, np.ones(elsewhere.shape[0]), (15.0, 0.0))
    assert [20.1, 0.1] in world.obstacles_xy.tolist()


def test_a_look_from_as_far_or_off_never_drops_anything() -> None:
    world = _map()
    same = _ground(20.1, 0.1)
    world.add_scan(same, np.ones(same.shape[0]), (20.1, 18.0))  # 18 m: not closer than 0.7 x 20 m
    assert [20.1, 0.1] in world.obstacles_xy.tolist()
    world = _map(revise=0.0)
    world.add_scan(same, np.ones(same.shape[0]), (15.0, 0.0))
    assert [20.1, 0.1] in world.obstacles_xy.tolist()


def test_points_added_by_hand_are_never_overruled() -> None:
    world = _map()
    near = _ground(30.1, 0.1)
    world.add_scan(near, np.ones(near.shape[0]), (29.0, 0.0))
    assert [30.1, 0.1] in world.obstacles_xy.tolist()
    assert world.obstacle_range.shape == (world.obstacles_xy.shape[0],)


def test_a_blocked_goal_is_looked_at_again_from_the_nearest_clear_ground() -> None:
    from tenext.nav.closed_loop import LoopParams, _approach_point

    p = LoopParams()
    g = np.arange(0.0, 20.01, 0.25)
    gx, gy = np.meshgrid(g, np.arange(-3.0, 3.01, 0.25))
    world = TraversabilityMap(threshold=0.5)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    world.add_scan(ground, np.ones(ground.shape[0]), (0.0, 0.0))
    goal, here = np.array([18.0, 0.0]), np.array([2.0, 0.0])
    assert _approach_point(world, goal, here, p) is None  # clear: plan to the goal itself
    world.add_obstacle_points(np.array([[18.1, 0.0]]))
    look = _approach_point(world, goal, here, p)
    assert look is not None
    clearance = world.obstacle_tree().nearest_distance(look.reshape(1, 2))[0]
    assert clearance >= p.robot_radius + p.margin + p.extra_margin and np.hypot(*(look - goal)) < 1.0
    assert _approach_point(world, goal, look + 0.3, p) is None  # standing there already: the goal stays blocked
