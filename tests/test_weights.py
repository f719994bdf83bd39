"""Shipped weights, fp16 export, fine-tuning from a checkpoint (model.init) and the cross-validation splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tenext.data.synthetic import Sensor, generate_scan
from tenext.infer import predict
from tenext.models import load_default, load_model
from tenext.models.pretrained import WEIGHTS_DIR
from tenext.training import CheckpointError, load_checkpoint, load_config, train
from tenext.training.crossval import fold_splits
from tenext.training.export import export_weights
from test_train import synth_dir, tiny_config  # noqa: F401  (the fixture is used by name)


def test_shipped_sim_weights_are_small_fp16_eval_models() -> None:
    path = WEIGHTS_DIR / "tenext_sim.pt"
    assert path.stat().st_size <= 12e6
    state = load_checkpoint(path)
    assert all(v.dtype == torch.float16 for v in state["model"].values() if v.is_floating_point())
    model = load_default("sim")
    assert not model.training and 0.0 < model.threshold < 1.0
    assert sum(p.numel() for p in model.parameters()) == 5_425_105
    with pytest.raises(ValueError, match="kind"):
        load_default("nope")


def test_shipped_weights_beat_chance_on_a_simulated_scan() -> None:
    from tenext.data import load_label_map

    pts, cls = generate_scan(4242, Sensor(beams=32, columns=512))
    truth = load_label_map("synthetic").binarize(cls)
    prob = predict(pts, load_default("sim"))
    ok = truth >= 0
    acc = ((prob[ok] >= 0.5) == (truth[ok] == 1)).mean()
    assert acc > 0.85, acc


def test_export_roundtrip_and_init(tmp_path: Path, synth_dir: Path) -> None:  # noqa: F811
    run = train(load_config(None, tiny_config(tmp_path, synth_dir, "base", epochs=1)), progress=False, log=lambda *_: None)
    info = export_weights(run.out_dir / "best.pt", tmp_path / "w.pt", note="test")
    assert info["fp16_max_abs_error"] < 0.02 and info["note"] == "test"
    full, half = load_model(run.out_dir / "best.pt"), load_model(tmp_path / "w.pt")
    assert half.threshold == pytest.approx(full.threshold)
    # fine-tuning starts from the exported weights exactly (fp16 widened), with a fresh optimizer
    args = tiny_config(tmp_path, synth_dir, "tuned", epochs=1) + [f"model.init={tmp_path / 'w.pt'}", "optim.lr=1.0e-12"]
    tuned = train(load_config(None, args), progress=False, log=lambda *_: None)
    a = load_checkpoint(tmp_path / "w.pt")["model"]
    b = load_checkpoint(tuned.out_dir / "last.pt")["model"]
    for k in a:
        if a[k].is_floating_point():
            torch.testing.assert_close(b[k].float(), a[k].float(), atol=1e-3, rtol=0)
    bad = tiny_config(tmp_path, synth_dir, "bad", epochs=1) + [f"model.init={tmp_path / 'missing.pt'}"]
    with pytest.raises(CheckpointError, match="missing.pt"):
        train(load_config(None, bad), progress=False, log=lambda *_: None)


def test_fold_splits_are_disjoint_and_cover_every_sequence() -> None:
    seqs = [f"{i:02d}" for i in (0, 1, 2, 3, 4, 5, 6, 7, 9, 10)]
    splits = fold_splits(seqs * 2, folds=5, n_val=2, seed=0)
    assert len(splits) == 5
    tested = [s for f in splits for s in f["test"]]
    assert sorted(tested) == sorted(seqs)
    for f in splits:
        parts = [set(f["test"]), set(f["val"]), set(f["train"])]
        assert set.union(*parts) == set(seqs) and sum(map(len, parts)) == len(seqs)
        assert len(f["val"]) == 2 and len(f["test"]) == 2
    assert splits == fold_splits(seqs, folds=5, n_val=2, seed=0)
    with pytest.raises(ValueError, match="folds"):
        fold_splits(seqs, folds=11, n_val=1, seed=0)
    with pytest.raises(ValueError, match="no training sequence"):
        fold_splits(seqs, folds=5, n_val=8, seed=0)


def test_export_reports_a_corrupt_checkpoint(tmp_path: Path) -> None:
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="x.pt"):
        export_weights(tmp_path / "x.pt", tmp_path / "y.pt")
    assert not (tmp_path / "y.pt").exists()
    np.testing.assert_equal(sorted(p.name for p in tmp_path.iterdir()), ["x.pt"])
