"""``python -m tenext.navigate`` on a real classified scan, its bad input, and the closed loop's bookkeeping."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tenext.navigate import main

KEYS = {"success", "path", "trajectory", "path_length_m", "plan_time_s", "nodes_expanded", "control_steps",
        "min_clearance_m", "replans"}


@pytest.fixture(scope="module")
def kitti(shared_data: Path) -> tuple[Path, Path]:
    d = shared_data / "semantickitti" / "seq00_000000_mini-kitti"
    return d / "000000.bin", d / "000000.label"


def test_plans_and_drives_on_a_real_scan_with_ground_truth(kitti: tuple[Path, Path], tmp_path: Path) -> None:
    scan, labels = kitti
    rc = main([str(scan), "--goal", "20", "2", "--labels", str(labels), "--out", str(tmp_path), "--robot-radius", "0.3"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert KEYS <= set(summary)
    assert rc == 0 and summary["success"], summary["reason"]
    traj = np.asarray(summary["trajectory"])
    assert np.hypot(*(traj[-1, :2] - [20, 2])) <= 0.3 + 1e-9
    assert summary["min_clearance_m"] >= 0.3 and summary["path_length_m"] >= np.hypot(20, 2) - 0.3
    assert summary["control_steps"] == len(traj) - 1 and summary["nodes_expanded"] > 0
    assert (tmp_path / "navigation.png").stat().st_size > 20_000


def test_same_seed_same_path(kitti: tuple[Path, Path], tmp_path: Path) -> None:
    scan, labels = kitti
    paths = []
    for k in range(2):
        main([str(scan), "--goal", "12", "1", "--labels", str(labels), "--out", str(tmp_path / str(k)), "--seed", "7"])
        paths.append(json.loads((tmp_path / str(k) / "summary.json").read_text())["path"])
    assert paths[0] == paths[1] and len(paths[0]) >= 2


def test_bad_input(kitti: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    scan, labels = kitti
    base = [str(scan), "--labels", str(labels), "--out", str(tmp_path)]
    assert main([*base, "--goal", "500", "0"]) == 2
    assert "outside the scan" in capsys.readouterr().err
    assert main([*base, "--goal", "nan", "0"]) == 2
    assert "finite" in capsys.readouterr().err
    assert main([*base, "--goal", "5", "0", "--start", "1"]) == 2
    assert "--start" in capsys.readouterr().err
    assert main([*base, "--goal", "5", "0", "--k-w", "0.2"]) == 2
    assert "k_w" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.bin"), "--goal", "5", "0", "--out", str(tmp_path)]) == 2
    assert "missing.bin" in capsys.readouterr().err
    assert main([str(scan), "--goal", "5", "0", "--threshold", "1.5", "--out", str(tmp_path)]) == 2
    assert "--threshold" in capsys.readouterr().err


def test_a_higher_threshold_turns_more_points_into_obstacles(kitti: tuple[Path, Path], tmp_path: Path) -> None:
    scan, _ = kitti
    counts = []
    for t in ("0.3", "0.9"):
        out = tmp_path / t
        main([str(scan), "--goal", "12", "1", "--model", "geometric", "--threshold", t, "--out", str(out)])
        summary = json.loads((out / "summary.json").read_text())
        counts.append(summary["obstacle_points"])
    assert counts[0] < counts[1]


def test_closed_loop_reports_every_key(tmp_path: Path) -> None:
    from tenext.data.synthetic import Scene, Sensor
    from tenext.models import GeometricBaseline
    from tenext.nav.closed_loop import LoopParams, run_task

    g = GeometricBaseline()
    res = run_task(Scene(1), (0.0, 0.0, 0.0), (6.0, 0.0), lambda pts: g.predict(pts), LoopParams(max_replans=3),
                   sensor=Sensor(beams=32, columns=512, max_range=30.0))
    s = res.summary()
    assert KEYS <= set(s) and s["trajectory"][0][:2] == [0.0, 0.0]
    assert s["replans"] <= 3 and np.isfinite(s["min_clearance_m"])
    if s["success"]:
        assert s["min_clearance_m"] >= 0.3


def test_closed_loop_reaches_a_bench_goal_without_collision() -> None:
    """Task 0 of ``benches/bench_navigation.py --seed 0`` (its sampler drew scene, start, yaw and goal), with the
    shipped network, re-sensing every 2 m and a rock dropped onto the path: the goal 17.6 m away is reached and
    no driven point comes closer than r to a ground-truth obstacle or to the rock."""
    from tenext.data.synthetic import Scene, Sensor
    from tenext.infer import predict
    from tenext.models import load_default
    from tenext.nav.closed_loop import LoopParams, run_task

    model = load_default()
    start = (-27.725632760639765, -9.916434994817212, 2.077813350269552)
    goal = (-10.108511687702215, -10.942073682293929)
    res = run_task(Scene(8506), start, goal, lambda pts: predict(pts, model),
                   LoopParams(threshold=float(model.threshold), seed=0, height_band=(-10.0, 1.3)),
                   sensor=Sensor(max_range=30.0), drop_obstacle=True)
    assert res.success, res.reason
    traj = np.asarray(res.trajectory)
    assert np.hypot(*(traj[-1, :2] - goal)) <= 0.3 + 1e-9
    assert res.min_clearance_m >= 0.3 and res.collision_class is None
    assert res.dropped_obstacle is not None
    rock = res.dropped_obstacle
    assert np.min(np.hypot(traj[:, 0] - rock[0], traj[:, 1] - rock[1])) - rock[2] >= 0.3


def test_a_network_drives_with_at_least_the_driving_threshold(kitti: tuple[Path, Path], tmp_path: Path) -> None:
    """The checkpoint's F1 threshold (0.51 for the shipped weights) is raised to the cautious driving one;
    an explicit --threshold still wins."""
    from tenext.models import load_default
    from tenext.nav.world import DRIVING_THRESHOLD, driving_threshold

    assert float(load_default().threshold) < DRIVING_THRESHOLD  # else the default below would not be raised
    scan, _ = kitti
    thresholds = []
    for extra in ([], ["--threshold", "0.6"]):
        out = tmp_path / str(len(extra))
        assert main([str(scan), "--goal", "12", "1", "--out", str(out), *extra]) == 0
        thresholds.append(json.loads((out / "summary.json").read_text())["threshold"])
    assert thresholds == [DRIVING_THRESHOLD, 0.6]
    assert driving_threshold(0.9) == 0.9
