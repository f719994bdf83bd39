"""The closed-loop benchmark (``benches/bench_navigation.py``): its ground-truth classifier, its error rows, its stop."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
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


def _children(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry))
    return out


def _cmdline(pid: int) -> str:
    """The command line of ``pid``, arguments joined by spaces ("" once it is gone)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    """Whether ``pid`` is still a running bench worker (not a zombie, nor a new process that reused the PID)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            running = f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
    return running and "spawn_main" in _cmdline(pid)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads processes from /proc")
def test_terminating_the_bench_stops_its_workers() -> None:
    """`kill` on a multi-worker run stops the workers at once; they used to run their task to its end.

    A worker whose parent died exits only when it next reads the task queue (its end of the pipe is
    closed), which a worker in the middle of a task does after it, up to minutes later.
    """
    proc = subprocess.Popen([sys.executable, str(BENCH), "--workers", "2", "--tasks", "40", "--model", "truth"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = [c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)]
            if len(workers) == 2:
                break
            time.sleep(0.2)
        assert len(workers) == 2, "the bench never started its two workers"
        time.sleep(8.0)  # past the workers' start-up, into their first tasks (each takes 10 s or more)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) != 0
        deadline = time.monotonic() + 5  # a worker left running finishes its task first: 10 s or more
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            proc.kill()
