"""Training: strict configs, the schedule, pooled metrics, weights_only checkpoints and exact resume."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tenext.training import (
    CheckpointError,
    ConfigError,
    ScoreHistogram,
    WarmRestarts,
    load_checkpoint,
    load_config,
    save_checkpoint,
    train,
)
from tenext.training.config import config_to_yaml


def test_config_is_strict_and_overridable(tmp_path: Path) -> None:
    good = tmp_path / "c.yaml"
    good.write_text("data:\n  synthetic_train: 3\noptim:\n  lr: 0.001\n")
    cfg = load_config(good, ["optim.batch_size=2", "model.overrides.block_kernel=3", "data.train=[a, b]"])
    assert (cfg.optim.lr, cfg.optim.batch_size, cfg.model.overrides, cfg.data.train) == (0.001, 2, {"block_kernel": 3},
                                                                                          ("a", "b"))
    assert load_config(None, ["data.synthetic_train=1"]) == load_config(None, ["data.synthetic_train=1"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("optim:\n  lrr: 0.1\ndata:\n  synthetic_train: 1\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.optim: unknown key\(s\) lrr"):
        load_config(bad)
    with pytest.raises(ConfigError, match="expected float"):
        load_config(None, ["data.synthetic_train=1", "optim.lr=fast"])
    with pytest.raises(ConfigError, match="optim.lr must be > 0"):
        load_config(None, ["data.synthetic_train=1", "optim.lr=-1"])
    with pytest.raises(ConfigError, match="no training data"):
        load_config(None)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")
    # the saved YAML round-trips to the same config
    saved = tmp_path / "saved.yaml"
    saved.write_text(config_to_yaml(cfg))
    assert load_config(saved) == cfg


def test_synthetic_scene_overrides_are_checked() -> None:
    from tenext.data.synthetic import SceneParams
    from tenext.training.config import scene_params

    cfg = load_config(None, ["data.synthetic_train=1", "data.synthetic_scene={clear_radius: 0.6, terrain_clear: [2, 1, 1]}"])
    assert scene_params(cfg.data.synthetic_scene) == SceneParams(clear_radius=0.6, terrain_clear=(2.0, 1.0, 1.0))
    with pytest.raises(ConfigError, match="synthetic_scene: unknown key 'clear'"):
        load_config(None, ["data.synthetic_train=1", "data.synthetic_scene={clear: 1}"])
    with pytest.raises(ConfigError, match="terrain_clear needs 3 values, got 2"):
        load_config(None, ["data.synthetic_train=1", "data.synthetic_scene={terrain_clear: [1, 2]}"])
    with pytest.raises(ConfigError, match="n_logs must be a number >= 0"):
        load_config(None, ["data.synthetic_train=1", "data.synthetic_scene={n_logs: many}"])


def test_synthetic_scene_overrides_key_their_own_cache(tmp_path: Path) -> None:
    from tenext.training.loop import _synthetic_records

    base = ["data.synthetic_train=1", f"data.synthetic_dir={tmp_path}", "data.synthetic_columns=64"]
    plain = _synthetic_records(load_config(None, base), "train", lambda _msg: None)
    near = _synthetic_records(load_config(None, [*base, "data.synthetic_scene={clear_radius: 0.5}"]), "train",
                              lambda _msg: None)
    assert plain[0].bin_path.parent != near[0].bin_path.parent  # another folder: cached scans never mix
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v2-c64", near[0].bin_path.parent.parent.name]
    assert near[0].bin_path.parent.parent.name.startswith("v2-c64-s")


def test_schedule_is_cosine_with_restarts_and_warmup() -> None:
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=1.0)
    s = WarmRestarts(opt, t0_epochs=4, warmup_epochs=2)
    expect = {0.0: 0.0, 1.0: 0.5, 2.0: 1.0, 4.0: 0.5, 6.0 - 1e-9: 0.0, 6.0: 1.0}
    for e, lr in expect.items():
        s.step(e)
        assert opt.param_groups[0]["lr"] == pytest.approx(lr, abs=1e-6), e


def test_histogram_metrics_match_a_brute_force_confusion_matrix() -> None:
    rng = np.random.default_rng(0)
    labels = rng.choice([1, 0, -1], size=20_000, p=[0.6, 0.35, 0.05])
    prob = np.clip(np.where(labels == 1, rng.normal(0.7, 0.2, labels.size), rng.normal(0.3, 0.2, labels.size)), 0, 1)
    h = ScoreHistogram()
    h.add(torch.from_numpy(prob), torch.from_numpy(labels))
    best = h.best_f1()
    thr = best.threshold
    pred = np.floor(prob * 4096).clip(0, 4095) >= round(thr * 4096)
    tp = int(((labels == 1) & pred).sum())
    fp = int(((labels == 0) & pred).sum())
    fn = int(((labels == 1) & ~pred).sum())
    tn = int(((labels == 0) & ~pred).sum())
    assert (best.tp, best.fp, best.tn, best.fn) == (tp, fp, tn, fn)
    assert best.f1 == pytest.approx(2 * tp / (2 * tp + fp + fn))
    assert best.miou == pytest.approx(0.5 * (tp / (tp + fp + fn) + tn / (tn + fn + fp)))
    # the chosen threshold is F1-optimal among all bins
    for t in np.linspace(0.05, 0.95, 19):
        assert h.at(float(t)).f1 <= best.f1 + 1e-12
    # average precision against sklearn-style step integration over sorted scores
    valid = labels >= 0
    order = np.argsort(-prob[valid], kind="stable")
    y = labels[valid][order] == 1
    precision = np.cumsum(y) / np.arange(1, y.size + 1)
    ap_exact = float(np.sum(precision[y]) / y.sum())
    assert h.average_precision() == pytest.approx(ap_exact, abs=2e-3)


def test_checkpoints_are_atomic_and_corruption_is_reported(tmp_path: Path) -> None:
    path = save_checkpoint({"model": {"w": torch.ones(2)}, "config": "x: 1\n", "threshold": 0.5}, tmp_path / "a.pt")
    assert load_checkpoint(path)["threshold"] == 0.5
    assert not list(tmp_path.glob(".*.tmp"))
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(CheckpointError, match="a.pt: corrupted"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")


def tiny_config(tmp_path: Path, synth_dir: Path, name: str, epochs: int = 2) -> list[str]:
    return [
        f"out_dir={tmp_path / name}",
        f"data.synthetic_dir={synth_dir}",
        "data.synthetic_train=3",
        "data.synthetic_val=1",
        "data.synthetic_columns=128",
        "data.augment_yaw=true",
        "data.augment_jitter=0.01",
        "model.overrides.block_kernel=3",
        "model.overrides.drop_path_rate=0.2",
        "optim.batch_size=1",
        f"optim.epochs={epochs}",
        "optim.t0_epochs=2",
        "checkpoint_every=1",
        "threads=1",
    ]


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("synthetic")


def test_every_checkpoint_kind_loads_with_weights_only(tmp_path: Path, synth_dir: Path) -> None:
    cfg = load_config(None, tiny_config(tmp_path, synth_dir, "run", epochs=1))
    result = train(cfg, progress=False, log=lambda *_: None)
    for name in ("last.pt", "best.pt"):
        state = torch.load(result.out_dir / name, map_location="cpu", weights_only=True)
        assert isinstance(state["threshold"], float) and 0 <= state["threshold"] <= 1
        saved = tmp_path / f"{name}.yaml"
        saved.write_text(state["config"])
        assert load_config(saved) == cfg
    rows = (result.out_dir / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,train_loss") and len(rows) == 2
    # the simulated-scan cache is keyed by generator version and sensor columns (no stale scans)
    from tenext.data.synthetic import GENERATOR_VERSION

    assert sorted(p.name for p in (synth_dir / f"v{GENERATOR_VERSION}-c128" / "train").glob("*.bin")) == \
        ["000000.bin", "000001.bin", "000002.bin"]


def test_killed_mid_epoch_and_resumed_gives_the_same_weights(tmp_path: Path, synth_dir: Path) -> None:
    straight = train(load_config(None, tiny_config(tmp_path, synth_dir, "straight")), progress=False, log=lambda *_: None)
    args = tiny_config(tmp_path, synth_dir, "killed")
    env = dict(os.environ, TENEXT_FAULT_KILL_AFTER_ITER="4")  # epoch 1, iteration 1 of 3: mid-epoch
    cmd = [sys.executable, "-m", "tenext.train", "--no-progress"] + [a for s in args for a in ("--set", s)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == -9, proc.stderr[-2000:]
    state = load_checkpoint(tmp_path / "killed" / "last.pt")
    assert (state["epoch"], state["next_iter"]) == (1, 1)
    resumed = train(load_config(None, args), resume=True, progress=False, log=lambda *_: None)
    a = load_checkpoint(straight.out_dir / "last.pt")["model"]
    b = load_checkpoint(resumed.out_dir / "last.pt")["model"]
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, different[:5]


def test_cli_reports_bad_config_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tenext.train import main

    assert main(["--set", "optim.nope=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown key(s) nope" in err[0]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_torchrun_two_ranks_on_gloo(tmp_path: Path, synth_dir: Path) -> None:
    args = tiny_config(tmp_path, synth_dir, "ddp", epochs=1)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
                "--master-port", str(free_port())]
    cmd = torchrun + ["-m", "tenext.train", "--no-progress"] + [a for s in args for a in ("--set", s)]
    env = dict(os.environ, OMP_NUM_THREADS="1", TENEXT_NUM_THREADS="1")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-3000:])
    rows = (tmp_path / "ddp" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 2  # only rank 0 writes
    assert proc.stdout.count("best validation F1") == 1
    state = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert state["epoch"] == 1 and 0 <= state["threshold"] <= 1


def test_resuming_an_early_stopped_run_trains_no_further(tmp_path: Path, synth_dir: Path) -> None:
    # Found by benches/fault_harness.py: a run SIGKILLed right after writing its early-stopping
    # checkpoint resumed and trained one more epoch, so its weights differed from an uninterrupted run.
    args = tiny_config(tmp_path, synth_dir, "stop", epochs=6) + ["optim.patience=1", "checkpoint_every=0", "optim.lr=1.0e-12"]
    first = train(load_config(None, args), progress=False, log=lambda *_: None)
    assert first.stopped_early
    before = load_checkpoint(first.out_dir / "last.pt")
    again = train(load_config(None, args), resume=True, progress=False, log=lambda *_: None)
    after = load_checkpoint(first.out_dir / "last.pt")
    assert again.stopped_early and (after["epoch"], after["next_iter"]) == (before["epoch"], before["next_iter"])
    assert all(torch.equal(before["model"][k], after["model"][k]) for k in before["model"])
