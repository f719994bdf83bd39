"""The procedural LiDAR simulator: determinism, file format, and the hazards that defeat height rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tenext.data import LidarScans, find_scans
from tenext.data.synthetic import CLASSES, TRAVERSABLE, Scene, Sensor, write_scan

SMALL = Sensor(beams=32, columns=512)


def test_same_seed_same_scan_and_different_seeds_differ() -> None:
    a_pts, a_cls = Scene(3).scan(SMALL)
    b_pts, b_cls = Scene(3).scan(SMALL)
    np.testing.assert_array_equal(a_pts, b_pts)
    np.testing.assert_array_equal(a_cls, b_cls)
    c_pts, _ = Scene(4).scan(SMALL)
    assert a_pts.shape != c_pts.shape or not np.array_equal(a_pts, c_pts)
    assert set(np.unique(a_cls).tolist()) <= set(CLASSES)


def test_written_files_read_back_through_the_dataset_layer(tmp_path: Path) -> None:
    path = write_scan(tmp_path, 5, SMALL)
    assert path.name == "000005.bin" and path.with_suffix(".label").exists()
    assert not list(tmp_path.glob("*.tmp"))
    ds = LidarScans(find_scans(tmp_path), label_map="synthetic")
    scan = ds[0]
    pts, cls = Scene(5).scan(SMALL)
    np.testing.assert_array_equal(scan.points, pts)
    np.testing.assert_array_equal(scan.labels, np.isin(cls, list(TRAVERSABLE)).astype(np.int8))


def test_scenes_mix_classes_that_height_alone_cannot_separate() -> None:
    seen: set[int] = set()
    trav = []
    for seed in range(6):
        pts, cls = Scene(seed).scan()
        seen |= set(np.unique(cls).tolist())
        trav.append(np.isin(cls, list(TRAVERSABLE)).mean())
        # grass returns sit at most 0.4 m above the ground cell beneath them
        scene = Scene(seed)
        g = cls == 3
        world_z = pts[g, 2] + scene.ground(np.array(0.0), np.array(0.0)) + Sensor().height
        above = world_z - scene.ground(pts[g, 0], pts[g, 1])
        assert np.percentile(above, 99.9) <= 0.4 + 0.05  # (a return at a cell edge may see its neighbour)
    # hazards and both kinds of low obstacles appear
    assert {11, 12, 22, 23, 21, 3}.issubset(seen), sorted(seen)
    assert 0.3 < float(np.mean(trav)) < 0.9


def test_low_steps_are_traversable_and_high_step_edges_are_not() -> None:
    """With only steps on gentle ground, a low step's edge stays traversable; steep cells need a high face.

    The gradient would call any 0.08-0.2 m step a 45-degree face; only the faces of the high (> 0.25 m)
    terraces, their edges (class 12) and sides, may be non-traversable.
    """
    from numpy.lib.stride_tricks import sliding_window_view
    from tenext.data.synthetic import SceneParams

    only_steps = SceneParams(n_hills=0, n_steps=12, n_ditches=0, n_ponds=0, n_puddles=0)
    low_edges = high_edges = 0
    for seed in range(4):
        scene = Scene(seed, only_steps)
        h = np.pad(scene.height, 2, mode="edge")
        win = sliding_window_view(h, (5, 5))
        local_range = win.max(axis=(2, 3)) - win.min(axis=(2, 3))
        steep = scene.surface == 11
        assert (local_range[steep] > 0.25).all(), "a cell near only a passable step was labelled steep slope"
        trav = np.isin(scene.surface, list(TRAVERSABLE))
        rise = np.abs(np.diff(scene.height, axis=0))
        low_edges += int(((rise > 0.07) & (rise < 0.25) & trav[1:] & trav[:-1]).sum())
        high_edges += int((scene.surface == 12).sum())
    assert low_edges > 100 and high_edges > 0


def test_footprint_points_match_what_the_rays_hit() -> None:
    """Every ray hit on an obstacle (not canopy) lies over its exact footprint, which is smaller than the bounding discs."""
    from tenext.data.synthetic import CELL

    scene = Scene(2)
    pts, cls = scene.scan(Sensor(beams=32, columns=512, max_range=30.0))
    fp = scene.footprint_points()
    obj = np.isin(cls, [20, 22, 23, 24, 25, 26, 27, 28])
    assert obj.sum() > 100
    from tenext import _core

    world = np.ascontiguousarray(pts[obj, :2], dtype=np.float64)  # taken at the origin, yaw 0: sensor xy = world xy
    d = _core.KdTree(np.ascontiguousarray(fp)).nearest_distance(world)
    assert np.percentile(d, 99) <= 1.5 * CELL  # fill spacing plus range noise
    disc_area = sum(np.pi * r * r for _, _, r in scene.obstacle_footprints())
    assert fp.shape[0] * CELL * CELL < 0.8 * disc_area


def test_near_hazard_scenes_put_obstacles_and_terrain_beside_the_sensor() -> None:
    """``clear_radius`` and ``terrain_clear`` bound how close to the origin hazards are drawn, and no closer."""
    from tenext.data.synthetic import SceneParams

    def centre_distances(scene: Scene) -> np.ndarray:
        o = scene.objects
        xy = [(c[0], c[1]) for c in o.cylinders] + [(c[0][0], c[0][1]) for c in o.ellipsoids if c[2] != 21]
        xy += [(b[0][0], b[0][1]) for b in o.boxes]
        return np.hypot(*np.asarray(xy).T)

    near = SceneParams(clear_radius=0.6, terrain_clear=(2.0, 1.0, 1.0))
    default_d = np.concatenate([centre_distances(Scene(s)) for s in range(6)])
    near_d = np.concatenate([centre_distances(Scene(s, near)) for s in range(6)])
    assert default_d.min() >= 3.0 - 1e-9 and near_d.min() >= 0.6 - 1e-9
    assert near_d.min() < 2.0  # and they do come closer
    hazard_near = [~np.isin(Scene(s, near).surface[390:411, 390:411], list(TRAVERSABLE)) for s in range(6)]
    hazard_default = [~np.isin(Scene(s).surface[390:411, 390:411], list(TRAVERSABLE)) for s in range(6)]
    assert sum(h.mean() for h in hazard_near) > sum(h.mean() for h in hazard_default)  # terrain hazards within 1 m
