"""The closed-loop benchmark's ground-truth classifier (``benches/bench_navigation.py --model truth``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from tenext.data.labels import load_label_map
from tenext.data.synthetic import Scene, SceneParams, Sensor

BENCH = Path(__file__).resolve().parents[1] / "benches" / "bench_navigation.py"
SMALL = SceneParams(half_size=12.0)


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_navigation", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_truth_classifier_reads_the_classes_of_the_scan_just_taken() -> None:
    bench = _bench()
    scene = Scene(3, SMALL)
    sensor = Sensor(beams=16, columns=256, max_range=30.0)
    labelled = bench.LabelledScene(scene)
    points, classes = labelled.scan(sensor, pose=(1.0, -2.0, 0.5))
    expected_points, expected_classes = scene.scan(sensor, pose=(1.0, -2.0, 0.5))
    np.testing.assert_array_equal(points, expected_points)
    scores = labelled.classify(points)
    binary = load_label_map("synthetic").binarize(expected_classes)
    assert set(np.unique(binary)) >= {0, 1}  # both kinds present, so the check below can fail
    np.testing.assert_array_equal(scores, (binary == 1).astype(np.float64))
    origin = np.array(0.0)
    assert labelled.params is scene.params and labelled.ground(origin, origin) == scene.ground(origin, origin)


def test_truth_classifier_refuses_points_it_has_no_classes_for() -> None:
    labelled = _bench().LabelledScene(Scene(3, SMALL))
    with pytest.raises(RuntimeError, match="must follow scan"):
        labelled.classify(np.zeros((5, 4), np.float32))


def test_a_task_that_raises_is_reported_and_counted_not_fatal(monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture) -> None:
    bench = _bench()

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("goal is outside the bounds")

    monkeypatch.setattr(bench, "run_task", broken)
    task = (7, 3, Scene(3, SMALL), np.zeros(2), np.array([15.0, 0.0]), 0.0, 16.0)
    row, line = bench._run_one((task, {}))
    assert row[:3] == (True, False, False) and row[-1] is True
    assert "ERROR ValueError: goal is outside the bounds" in line
    assert "Traceback" in capsys.readouterr().err
