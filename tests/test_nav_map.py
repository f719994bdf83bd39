"""The navigation map: a closer look overrules a farther one, and only where it really looked."""

from __future__ import annotations

import numpy as np
import pytest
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


def test_an_inferred_hazard_gives_way_to_ground_seen_from_no_farther() -> None:
    """A hazard inferred from rays that did not come back yields to any return in its cell from as close a look.

    A returned obstacle point needs a look from within 0.7 of its range; an inferred one (no return
    stood for it) only one from no farther than the look that inferred it.
    """
    for inferred, dropped in ((True, True), (False, False)):
        world = TraversabilityMap(threshold=0.5, revise_cell=0.2)
        far = np.vstack([[[20.1, 0.1, 0.0]], _ground(10.1, 0.1)])
        inferred_mask = np.r_[inferred, np.zeros(far.shape[0] - 1, bool)]
        world.add_scan(far, np.r_[0.0, np.ones(far.shape[0] - 1)], (0.0, 0.0), inferred=inferred_mask)
        assert world.obstacle_inferred.tolist() == [inferred]
        same = _ground(20.1, 0.1)
        world.add_scan(same, np.ones(same.shape[0]), (2.1, 0.0))  # 18 m: closer, but not within 0.7 x 20 m
        assert ([20.1, 0.1] in world.obstacles_xy.tolist()) is not dropped
        assert world.obstacle_inferred.shape == world.obstacle_range.shape == (world.obstacles_xy.shape[0],)
    world = TraversabilityMap(threshold=0.5, revise_cell=0.2)
    world.add_scan(np.zeros((2, 3)), np.zeros(2), (0.0, 0.0), inferred=np.zeros(2, bool))
    with pytest.raises(ValueError, match="inferred has shape"):
        world.add_scan(np.zeros((2, 3)), np.zeros(2), (0.0, 0.0), inferred=np.zeros(3, bool))


def test_the_receding_horizon_heads_for_the_explored_node_nearest_the_goal_that_stands_clear() -> None:
    from tenext.nav.closed_loop import _toward_goal

    # a tree from (0, 0): one branch to (5, 0), pressed against an obstacle at (5.2, 0), one to (4, 2)
    nodes = np.array([[0.0, 0.0], [2.5, 0.0], [5.0, 0.0], [2.0, 1.0], [4.0, 2.0]])
    result = {"tree_nodes": nodes, "tree_parents": np.array([-1, 0, 1, 0, 3])}
    world = TraversabilityMap(threshold=0.5)
    world.add_obstacle_points(np.array([[5.2, 0.0]]))
    goal, here = np.array([10.0, 0.0]), np.array([0.0, 0.0])
    np.testing.assert_allclose(_toward_goal(result, goal, here)[:, :2], nodes[[0, 1, 2]])
    np.testing.assert_allclose(_toward_goal(result, goal, here, world, 0.6)[:, :2], nodes[[0, 3, 4]])
    assert _toward_goal(result, goal, here, world, 10.0) is None  # no node stands clear enough


def test_an_unseen_goal_right_by_the_robot_is_looked_at_from_farther_back() -> None:
    from tenext.nav.closed_loop import LoopParams, _viewpoint

    p = LoopParams()
    g = np.arange(0.0, 20.01, 0.25)
    gx, gy = np.meshgrid(g, np.arange(-3.0, 3.01, 0.25))
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    world = TraversabilityMap(threshold=0.5)
    world.add_scan(ground, np.ones(ground.shape[0]), (0.0, 0.0))
    world.add_obstacle_points(np.array([[14.0, 1.0]]))
    goal = np.array([22.0, 0.0])  # beyond the known ground
    assert _viewpoint(world, goal, np.array([10.0, 0.0]), p) is None  # far from it: drive closer first
    here = np.array([19.0, 0.0])  # 3 m away: within the blind zone of a look from here
    look = _viewpoint(world, goal, here, p)
    assert look is not None
    assert 4.5 <= np.hypot(*(look - goal)) <= 6.5 and np.hypot(*(look - here)) >= 1.0
    assert world.obstacle_tree().nearest_distance(look.reshape(1, 2))[0] >= p.robot_radius + p.margin + p.extra_margin


def test_ground_beside_an_inferred_hazard_leaves_it_in_place() -> None:
    """The crest before a dark strip lies in the strip's first cell: only a return at the point itself clears it."""
    world = TraversabilityMap(threshold=0.5, revise_cell=0.2)
    world.add_scan(np.array([[20.1, 0.1, 0.0]]), np.zeros(1), (0.0, 0.0), inferred=np.ones(1, bool))
    beside = _ground(20.1, 0.1, n=2, spread=0.08)  # four returns in the cell, 0.11 m from the point
    world.add_scan(beside, np.ones(beside.shape[0]), (10.0, 0.0))
    assert [20.1, 0.1] in world.obstacles_xy.tolist()
    world.add_scan(np.array([[20.12, 0.1, 0.0]]), np.ones(1), (10.0, 0.0))  # a return at the point
    assert world.obstacles_xy.shape[0] == 0


def _open_ground(length: float = 20.0, half_width: float = 3.0) -> TraversabilityMap:
    g = np.arange(0.0, length + 0.01, 0.25)
    gx, gy = np.meshgrid(g, np.arange(-half_width, half_width + 0.01, 0.25))
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    world = TraversabilityMap(threshold=0.5)
    world.add_scan(ground, np.ones(ground.shape[0]), (0.0, 0.0))
    return world


def test_a_goal_inside_the_margin_costs_the_margin_only_on_a_short_last_leg() -> None:
    """An obstacle by the goal no longer takes the margin off the whole plan: only the last metre goes bare."""
    from tenext.nav.closed_loop import _LEG, LoopParams, _clear_end, _plan

    p = LoopParams(max_iterations=5000)
    world = _open_ground()
    # a wall of points across y = 0.6 from x = 6 to 9: the straight line passes it 0.6 m away
    wall = np.column_stack([np.linspace(6.0, 9.0, 31), np.full(31, 0.6)])
    world.add_obstacle_points(np.vstack([wall, [[18.0, 0.4]]]))  # and one 0.4 m from the goal
    start, goal = np.array([1.0, 0.0]), np.array([18.0, 0.0])
    tree = world.obstacle_tree()
    assert tree.nearest_distance(goal.reshape(1, 2))[0] < p.robot_radius + p.margin  # the goal is in the margin
    res = _plan(world, start, goal, p, seed=3)
    assert res["success"]
    path = np.asarray(res["path"])[:, :2]
    np.testing.assert_allclose(path[-1], goal)
    # every segment but the last keeps the margin; the last is short and keeps the bare radius
    assert tree.segment_free(np.ascontiguousarray(path[:-2]), np.ascontiguousarray(path[1:-1]), p.robot_radius + p.margin).all()
    assert np.hypot(*(path[-1] - path[-2])) <= _LEG + 1e-9
    assert tree.segment_free(path[-2:-1].copy(), path[-1:].copy(), p.robot_radius).all()
    assert res["path_length"] == pytest.approx(float(np.sum(np.hypot(*np.diff(path, axis=0).T))))
    # no point within a leg of a goal ringed by obstacles has the margin's clearance: no leg (the bare radius)
    ang = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    ring = np.vstack([goal + rr * np.column_stack([np.cos(ang), np.sin(ang)]) for rr in np.arange(0.4, 1.61, 0.05)])
    boxed = _open_ground()
    boxed.add_obstacle_points(ring)
    assert _clear_end(boxed, goal, p, p.margin) is None
    assert _clear_end(boxed, start, p, p.margin) is start  # a clear end needs no leg


def test_a_corner_the_controller_cuts_too_close_is_driven_with_the_tight_look_ahead() -> None:
    """The same path, predicted with half the look-ahead, keeps clear where the default look-ahead cuts in."""
    from tenext.nav.closed_loop import LoopParams, _predict, _tight_controllers, _trajectory_slack
    from tenext.nav.controller import Pose

    p = LoopParams()
    world = _open_ground(12.0, 6.0)
    # a path with a right-angle corner at (6, 0) and an obstacle inside it, 0.5 m from both legs
    path = np.array([[1.0, 0.0], [6.0, 0.0], [6.0, 5.0]])
    world.add_obstacle_points(np.array([[5.5, 0.5]]))
    state = Pose(1.0, 0.0, 0.0)
    default = _predict(state, path, path[-1], p.controller, partial=False)
    ctrls = _tight_controllers(p)
    assert [c.lookahead for c in ctrls] == list(p.tight_lookaheads) and all(c.lookahead < p.controller.lookahead for c in ctrls)
    tight = _predict(state, path, path[-1], ctrls[0], partial=False)
    assert _trajectory_slack(world, default, p, path[-1]) < 0 <= _trajectory_slack(world, tight, p, path[-1])
    assert _tight_controllers(LoopParams(tight_lookaheads=())) == []
    # values not below the default look-ahead (or not positive) are no retry
    assert [c.lookahead for c in _tight_controllers(LoopParams(tight_lookaheads=(0.0, 0.4, 1.0, 2.0)))] == [0.4]


def test_near_a_tight_end_the_trajectory_is_held_to_the_ends_clearance_over_the_whole_end_zone() -> None:
    """Where the controller turns onto the last leg (up to `_END_ZONE` from the end) it need not keep the margin.

    The end stands 0.36 m from an obstacle (inside r + check_margin = 0.45 m). A trajectory point 1.2 m
    from the end, past the leg's metre, passing another obstacle at 0.36 m is accepted; the same pass
    farther from the end is not, and nowhere is a pass closer than r.
    """
    from tenext.nav.closed_loop import _END_ZONE, _LEG, LoopParams, _trajectory_slack

    p = LoopParams()
    world = _open_ground()
    end = np.array([15.0, 0.0])
    world.add_obstacle_points(np.array([[15.0, 0.36], [13.8, 0.36], [10.0, 0.36], [13.8, -0.25]]))
    assert _LEG < 1.2 <= _END_ZONE

    def line(x0: float, x1: float) -> np.ndarray:
        return np.column_stack([np.linspace(x0, x1, 50), np.zeros(50)])

    assert _trajectory_slack(world, line(12.5, 15.0), p, end) < 0  # (13.8, -0.25): closer than r
    world = _open_ground()
    world.add_obstacle_points(np.array([[15.0, 0.36], [13.8, 0.36], [10.0, 0.36]]))
    assert _trajectory_slack(world, line(12.5, 15.0), p, end) >= 0  # the 0.36 m pass 1.2 m from the end
    assert _trajectory_slack(world, line(8.5, 15.0), p, end) < 0  # the 0.36 m pass 5 m from the end


def _known_square(half: float = 5.0, spacing: float = 0.25) -> TraversabilityMap:
    """A map whose known ground is the square |x|, |y| <= ``half`` (flat), sensed from the origin."""
    g = np.arange(-half, half + 1e-9, spacing)
    gx, gy = np.meshgrid(g, g)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    world = TraversabilityMap(threshold=0.5)
    world.add_scan(ground, np.ones(ground.shape[0]), (0.0, 0.0))
    return world


def test_with_no_node_closer_to_the_goal_exploration_heads_for_the_cheapest_unvisited_frontier() -> None:
    from tenext.nav.closed_loop import _frontier_node, _toward_goal

    world = _known_square()
    # root at the origin; three nodes on the square's edges, one inside it
    nodes = np.array([[0.0, 0.0], [4.5, 0.0], [0.0, 4.5], [-4.5, 0.0], [1.0, 1.0]])
    parents = np.array([-1, 0, 0, 0, 0])
    goal = np.array([20.0, 0.0])
    to_goal = np.hypot(nodes[:, 0] - goal[0], nodes[:, 1] - goal[1])
    assert _frontier_node(nodes, parents, to_goal, world, None, 1.5) == 1  # 4.5 + 15.5 m: the cheapest
    visited = np.array([[4.0, 0.0]])
    assert _frontier_node(nodes, parents, to_goal, world, visited, 1.5) == 2  # looked from there: the next cheapest
    blocked = to_goal.copy()
    blocked[[1, 2, 3]] = np.inf  # no edge node stands clear
    assert _frontier_node(nodes, parents, blocked, world, None, 1.5) is None

    # the robot stands at (4.5, 0), nearer the goal than every node: greedy finds nothing, the frontier does
    result = {"tree_nodes": nodes, "tree_parents": parents}
    here = np.array([4.5, 0.0])
    assert _toward_goal(result, goal, here, world) is None
    path = _toward_goal(result, goal, here, world, visited=np.array([here]), frontier_probe=1.5)
    np.testing.assert_allclose(path[:, :2], nodes[[0, 2]])


def _floor(rise: float, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Returns every 0.05 m over x, y + 2 in [0, 4): ``rise`` m higher beyond x = 2, plus uniform ``noise``."""
    g = np.arange(0.0, 4.0, 0.05)
    gx, gy = np.meshgrid(g, g - 2.0)
    z = np.where(gx >= 2.0, rise, 0.0) + np.random.default_rng(seed).uniform(0.0, noise, gx.shape)
    return np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])


def test_a_step_too_high_to_climb_is_an_obstacle_on_both_sides_and_a_low_one_is_not() -> None:
    for rise, expect in ((0.35, True), (0.12, False)):
        world = TraversabilityMap(threshold=0.5, step_height=0.28)
        pts = _floor(rise)
        world.add_scan(pts, np.ones(pts.shape[0]), (0.0, 0.0))
        steps = world.step_points()
        assert steps.shape[0] > 0 if expect else steps.shape[0] == 0
        if expect:
            assert np.all(np.abs(steps[:, 0] - 2.0) < 0.25)  # the cells either side of the edge, nothing else
            assert steps[:, 0].min() < 2.0 < steps[:, 0].max()
            assert world.planning_obstacles().shape[0] == steps.shape[0]  # the returns themselves are traversable


def test_grass_tips_are_no_step_and_the_floor_is_the_lowest_return_over_every_scan() -> None:
    world = TraversabilityMap(threshold=0.5, step_height=0.28)
    grass = _floor(0.0, noise=0.25)  # blade tips 0-0.25 m over flat ground
    world.add_scan(grass, np.ones(grass.shape[0]), (0.0, 0.0))
    assert world.step_points().shape[0] == 0
    high = _floor(0.0) + np.array([0.0, 0.0, 0.5])  # a later scan sees only a bank 0.5 m up at the same place
    world.add_scan(high[high[:, 0] > 2.0], np.ones(int((high[:, 0] > 2.0).sum())), (0.0, 0.0))
    assert world.step_points().shape[0] == 0  # the lower returns seen before stay the floor
    world.add_blind_zone((1.0, 0.0))  # flat fill at the returns' median height: not part of the floor
    assert world.step_points().shape[0] == 0
    off = TraversabilityMap(threshold=0.5)
    pts = _floor(0.5)
    off.add_scan(pts, np.ones(pts.shape[0]), (0.0, 0.0))
    assert off.step_points().shape[0] == 0  # step_height 0: off


def test_with_step_flat_only_a_solid_top_makes_a_step() -> None:
    """A terrace's top is solid; grass tips standing 0.25-0.45 m over bare ground and a lone high return are not."""
    def steps(pts: np.ndarray, **kw: float) -> np.ndarray:
        world = TraversabilityMap(threshold=0.5, step_height=0.22, **kw)
        world.add_scan(pts, np.ones(pts.shape[0]), (0.0, 0.0))
        return world.step_points()

    gate = {"step_flat": 0.04, "step_returns": 3}
    terrace = _floor(0.35)
    assert steps(terrace, **gate).shape[0] == steps(terrace).shape[0] > 0
    grass = _floor(0.0)
    tall = grass[:, 0] >= 2.0
    grass[tall, 2] = np.random.default_rng(1).uniform(0.25, 0.45, int(tall.sum()))  # no ray reaches the ground there
    assert steps(grass).shape[0] > 0  # the lowest tips stand more than 0.22 m over the bare ground beside them
    assert steps(grass, **gate).shape[0] == 0
    bare = _floor(0.0)
    lone = np.vstack([bare[bare[:, 0] < 2.0], [[2.1, 0.0, 0.4]]])  # one return 0.4 m up past the bare ground
    assert steps(lone).shape[0] > 0
    assert steps(lone, **gate).shape[0] == 0


def _near_map(**kw: float) -> TraversabilityMap:
    """One obstacle point at (5.5, 0.1), sensed from the origin: 5.5 m, inside 4 m / 0.7."""
    world = TraversabilityMap(threshold=0.5, revise_cell=0.2, **kw)
    world.add_scan(np.array([[5.5, 0.1, 0.0]]), np.array([0.1]), (0.0, 0.0))
    return world


def test_a_look_within_the_floor_range_counts_as_closer() -> None:
    ground = _ground(5.5, 0.1)
    for floor, kept in ((0.0, True), (5.0, False)):
        world = _near_map(revise_floor=floor)
        world.add_scan(ground, np.ones(ground.shape[0]), (1.5, 0.0))  # 4.0 m: not within 0.7 x 5.5 m
        assert ([5.5, 0.1] in world.obstacles_xy.tolist()) is kept, floor
    world = _near_map(revise_floor=5.0)
    world.add_scan(ground, np.ones(ground.shape[0]), (-0.5, 0.0))  # 6.0 m: farther than the point's own look
    assert [5.5, 0.1] in world.obstacles_xy.tolist()


def test_a_closer_return_near_the_point_overrules_it_across_a_cell_boundary() -> None:
    beside = _ground(5.7, 0.1, n=3, spread=0.05)  # the next cell along x, 0.15-0.25 m from the point
    for reach, kept in ((0.0, True), (0.3, False), (0.1, True)):
        world = _near_map(revise_reach=reach)
        world.add_scan(beside, np.ones(beside.shape[0]), (2.0, 0.0))  # 3.5 m away: closer
        assert ([5.5, 0.1] in world.obstacles_xy.tolist()) is kept, reach
    world = _near_map(revise_reach=0.3)
    both = np.vstack([beside, [[5.52, 0.12, 0.3]]])  # the new scan also sees an obstacle in the point's cell
    world.add_scan(both, np.r_[np.ones(beside.shape[0]), 0.2], (2.0, 0.0))
    assert [5.5, 0.1] in world.obstacles_xy.tolist()


def test_a_clear_end_outside_the_sampling_box_is_not_planned_to() -> None:
    """A goal within the margin of an obstacle is reached by a leg from a clear point near it; when that
    point lies outside the planner's box the plan goes without legs instead of failing with an error."""
    from tenext.nav.closed_loop import LoopParams, _plan

    world = TraversabilityMap(threshold=0.5)
    gx, gy = np.meshgrid(np.arange(0.0, 10.01, 0.1), np.arange(0.0, 3.01, 0.1))
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    pts = np.vstack([ground, [[9.22, 2.22, 0.3]]])  # 0.4 m from the goal, on the box's side of it
    world.add_scan(pts, np.r_[np.ones(ground.shape[0]), 0.1], (1.0, 1.0))
    start, goal = np.array([1.0, 1.0]), np.array([9.5, 2.5])
    p = LoopParams(threshold=0.5, seed=0)
    free = _plan(world, start, goal, p, 0)
    assert free["success"]  # without a box the clear point up and right of the goal is used
    assert np.hypot(*(np.asarray(free["path"])[-2, :2] - [9.57, 2.57])) < 0.05  # its leg starts there
    # the same point is outside this box: the plan is made with the bare radius (before: a ValueError)
    boxed = _plan(world, start, goal, p, 0, bounds=(0.0, 9.55, 0.0, 2.55))
    assert boxed["success"] and np.allclose(np.asarray(boxed["path"])[-1, :2], goal)
    assert np.all(np.asarray(boxed["path"])[:, :2] <= [9.55, 2.55])
