r"""``python -m tenext.training.crossval``: cross-validation by sequence, fine-tuning a pre-trained model per fold.

    python -m tenext.training.crossval --config configs/kitti_finetune.yaml --init runs/sim/best.pt \
        --folds 5 --out runs/kitti-cv DATA [DATA ...] [--exclude PATTERN ...] [--zero-shot RELLIS.bin ...]

The scans of DATA are grouped by sequence (`ScanRecord.sequence`) and the sorted sequences are cut
into ``--folds`` contiguous groups. For each fold, the other sequences form the training side; ``--val``
of those sequences (drawn by ``--seed``) are held back as the validation split that picks the epoch
and the decision threshold, so the evaluated frames never influence either. The model starts from
``--init`` and is fine-tuned with the config; the held-out sequences are then scored at the
checkpoint's threshold with one pooled confusion matrix per fold. The report gives every fold, the
mean and the minimum of F1 and mIoU, the same for the pre-trained model without fine-tuning, and
optional zero-shot scans (other datasets) scored by every fold's model.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["fold_splits", "main"]


def fold_splits(sequences: list[str], folds: int, n_val: int, seed: int) -> list[dict[str, list[str]]]:
    """Per fold: ``{"test": [...], "val": [...], "train": [...]}`` sequence ids (disjoint, covering all)."""
    seqs = sorted(set(sequences))
    if not 2 <= folds <= len(seqs):
        raise ValueError(f"--folds must be between 2 and the number of sequences ({len(seqs)}), got {folds}")
    groups = [list(g) for g in np.array_split(np.array(seqs, dtype=object), folds)]
    out = []
    for k, test in enumerate(groups):
        rest = [s for s in seqs if s not in test]
        if n_val >= len(rest):
            raise ValueError(f"fold {k}: --val {n_val} leaves no training sequence (only {len(rest)} on the training side)")
        rng = np.random.default_rng([seed, k])
        val = sorted(rng.choice(rest, size=n_val, replace=False).tolist()) if n_val else []
        out.append({"test": test, "val": val, "train": [s for s in rest if s not in val]})
    return out


def _score(model: Any, records: list, threshold: float) -> dict[str, float]:
    from tenext.data import LidarScans
    from tenext.evaluate import evaluate_scans
    from tenext.infer import predict

    pooled, _ = evaluate_scans(LidarScans(records, require_labels=True), lambda pts: predict(pts, model), threshold, None)
    m = pooled.at(threshold)
    return {"f1": m.f1, "miou": m.miou, "precision": m.precision, "tpr": m.recall, "tnr": m.tnr, "threshold": threshold,
            "points": int(m.tp + m.fp + m.tn + m.fn)}


def _summary(rows: list[dict[str, float]]) -> dict[str, float]:
    f1 = [r["f1"] for r in rows]
    miou = [r["miou"] for r in rows]
    return {"f1_mean": float(np.mean(f1)), "f1_min": float(np.min(f1)), "miou_mean": float(np.mean(miou)),
            "miou_min": float(np.min(miou))}


def main(argv: list[str] | None = None) -> int:
    """Run every fold, print the table, write ``OUT/crossval.json``; return the exit code."""
    ap = argparse.ArgumentParser(prog="python -m tenext.training.crossval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", nargs="+", help="labelled scans: files, folders or split YAMLs")
    ap.add_argument("--config", required=True, help="fine-tuning config (data.train / data.val are set per fold)")
    ap.add_argument("--init", required=True, help="pre-trained checkpoint every fold starts from")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--val", type=int, default=2, help="training-side sequences held back for epoch and threshold")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exclude", action="append", default=[], help="glob on the scan path to leave out (repeatable)")
    ap.add_argument("--zero-shot", nargs="*", default=[], help="other labelled scans scored by every fold's model")
    ap.add_argument("--set", action="append", default=[], help="config override key=value (repeatable)")
    args = ap.parse_args(argv)

    from tenext.data import ScanFileError, find_scans
    from tenext.models import load_model
    from tenext.training import CheckpointError, ConfigError, load_config, train

    try:
        records = [r for r in find_scans(args.data)
                   if not any(fnmatch.fnmatch(str(r.bin_path), f"*{pat}*") for pat in args.exclude)]
        zero_shot = find_scans(args.zero_shot) if args.zero_shot else []
        splits = fold_splits([r.sequence for r in records], args.folds, args.val, args.seed)
        pre = load_model(args.init)
    except (ScanFileError, CheckpointError, ValueError) as e:
        print(f"tenext.training.crossval: error: {e}", file=sys.stderr)
        return 2
    by_seq: dict[str, list] = {}
    for r in records:
        by_seq.setdefault(r.sequence, []).append(r)
    report: dict[str, Any] = {"init": args.init, "config": args.config, "folds": []}
    for k, split in enumerate(splits):
        files = {part: [str(r.bin_path) for s in seqs for r in by_seq[s]] for part, seqs in split.items()}
        fold_dir = args.out / f"fold{k}"
        try:
            cfg = load_config(args.config, [*args.set, f"out_dir={fold_dir}", f"model.init={args.init}",
                                            f"data.train={json.dumps(files['train'])}",
                                            f"data.val={json.dumps(files['val'])}"])
        except ConfigError as e:
            print(f"tenext.training.crossval: error: {e}", file=sys.stderr)
            return 2
        print(f"fold {k}: test {split['test']}, val {split['val']}, train {split['train']}", flush=True)
        t0 = time.perf_counter()
        train(cfg, resume=True, progress=False)
        minutes = (time.perf_counter() - t0) / 60
        tuned = load_model(fold_dir / "best.pt")
        test = [r for s in split["test"] for r in by_seq[s]]
        row: dict[str, Any] = {"fold": k, **split, "train_minutes": minutes,
                               "tuned": _score(tuned, test, tuned.threshold),
                               "pretrained": _score(pre, test, pre.threshold)}
        if zero_shot:
            row["zero_shot"] = _score(tuned, zero_shot, tuned.threshold)
        report["folds"].append(row)
        print(f"fold {k}: F1 {row['tuned']['f1']:.4f} mIoU {row['tuned']['miou']:.4f} at threshold "
              f"{tuned.threshold:.3f} (pre-trained {row['pretrained']['f1']:.4f} / {row['pretrained']['miou']:.4f}), "
              f"{minutes:.1f} min", flush=True)
    for which in ("tuned", "pretrained", "zero_shot"):
        rows = [f[which] for f in report["folds"] if which in f]
        if rows:
            report[which] = _summary(rows)
            s = report[which]
            print(f"{which:>10}: F1 mean {s['f1_mean']:.4f} min {s['f1_min']:.4f}, "
                  f"mIoU mean {s['miou_mean']:.4f} min {s['miou_min']:.4f}")
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / ".crossval.json.tmp"
    tmp.write_text(json.dumps(report, indent=2))
    tmp.replace(args.out / "crossval.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
