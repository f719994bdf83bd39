"""``python -m tenext.evaluate``: the paper's metrics on labelled scans, for the network or the geometric baseline.

    python -m tenext.evaluate --weights runs/a/best.pt DATA [DATA ...]
    python -m tenext.evaluate --model geometric DATA --per-scan --pr-curve pr.png --json out.json

DATA are files, folders (SemanticKITTI / RELLIS-3D / plain layouts) or split YAMLs. Metrics come from
ONE pooled point-level confusion matrix over all scans (traversable = positive): F1, accuracy,
precision, TPR (recall), TNR, two-class mIoU, the threshold used, and AUC-PR (average precision).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["evaluate_scans", "main"]


def _predict_fn(args: argparse.Namespace):  # noqa: ANN202 - returns (callable, threshold, name)
    from tenext.infer import predict

    if args.model == "geometric":
        from tenext.models.geometric import GeometricBaseline

        g = GeometricBaseline()
        return (lambda pts: predict(pts, g, voxel_size=args.voxel_size)), 0.5, "geometric baseline"
    from tenext.models import load_default, load_model

    model = load_model(args.weights) if args.weights else load_default()
    return (lambda pts: predict(pts, model, voxel_size=args.voxel_size)), float(model.threshold), \
        f"{args.weights or 'shipped weights'}"


def evaluate_scans(scans, predict, threshold: float | None, crop: tuple[float, float] | None):  # noqa: ANN001, ANN201
    """Pool histograms over ``scans``; return (histogram, per-scan rows)."""
    from tenext.data import crop_scan
    from tenext.training.metrics import ScoreHistogram

    pooled = ScoreHistogram()
    rows = []
    for i in range(len(scans)):
        scan = scans[i]
        if scan.labels is None:
            raise ValueError(f"{scan.record.bin_path}: no .label file to evaluate against")
        if crop is not None:
            scan = crop_scan(scan, *crop)
        t = time.perf_counter()
        prob = predict(scan.points)
        h = ScoreHistogram()
        valid = np.isfinite(prob)
        h.add(torch.from_numpy(prob[valid]), torch.from_numpy(scan.labels[valid].astype(np.int64)))
        pooled.pos += h.pos
        pooled.neg += h.neg
        m = h.at(threshold if threshold is not None else 0.5)
        rows.append({"scan": str(scan.record.bin_path), "points": int(valid.sum()), "f1": m.f1, "miou": m.miou,
                     "ms": 1e3 * (time.perf_counter() - t)})
    return pooled, rows


def _plot_pr(hist, path: Path, title: str) -> None:  # noqa: ANN001
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    precision, recall, _ = hist.pr_curve()
    fig, ax = plt.subplots(figsize=(5, 4.5), dpi=120)
    ax.plot(recall, precision, color=(127 / 255, 179 / 255, 213 / 255), lw=2)
    ax.set(xlabel="recall (TPR)", ylabel="precision", xlim=(0, 1), ylim=(0, 1.01),
           title=f"{title}\nAUC-PR {hist.average_precision():.4f}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    """Evaluate and print the metrics; return the exit code."""
    ap = argparse.ArgumentParser(prog="python -m tenext.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", nargs="+", help="scan files, folders or split YAMLs (with .label files)")
    ap.add_argument("--weights", help="a training checkpoint (default: the shipped weights)")
    ap.add_argument("--model", choices=["network", "geometric"], default="network")
    ap.add_argument("--label-map", default=None, help="shipped name or YAML path (default: per dataset)")
    ap.add_argument("--voxel-size", type=float, default=0.2)
    ap.add_argument("--crop", type=float, nargs=2, metavar=("MIN", "MAX"), default=None)
    ap.add_argument("--threshold", type=float, default=None, help="decision threshold (default: the checkpoint's)")
    ap.add_argument("--per-scan", action="store_true", help="also print a per-scan table")
    ap.add_argument("--pr-curve", type=Path, default=None, help="write the PR curve as a PNG")
    ap.add_argument("--json", type=Path, default=None, help="write the metrics as JSON")
    args = ap.parse_args(argv)

    from tenext.data import LidarScans, ScanFileError, find_scans
    from tenext.training import CheckpointError

    try:
        scans = LidarScans(find_scans(args.data), label_map=args.label_map, require_labels=True)
        predict, ckpt_threshold, name = _predict_fn(args)
        threshold = args.threshold if args.threshold is not None else ckpt_threshold
        pooled, rows = evaluate_scans(scans, predict, threshold, tuple(args.crop) if args.crop else None)
    except (ScanFileError, CheckpointError, FileNotFoundError, ValueError) as e:
        print(f"tenext.evaluate: error: {e}", file=sys.stderr)
        return 2
    m = pooled.at(threshold)
    result = {"model": name, "scans": len(rows), **m.as_dict(), "auc_pr": pooled.average_precision(),
              "best_f1_threshold": pooled.best_f1().threshold}
    print(f"{name}: {len(rows)} scans, {int(m.tp + m.fp + m.tn + m.fn):,} points (pooled)")
    for key, label in (("f1", "F1"), ("accuracy", "accuracy"), ("precision", "precision"), ("tpr", "TPR"),
                       ("tnr", "TNR"), ("miou", "mIoU"), ("auc_pr", "AUC-PR"), ("threshold", "threshold")):
        print(f"  {label:<10} {result[key]:.4f}")
    if args.per_scan:
        print(f"\n  {'F1':>7} {'mIoU':>7} {'points':>9} {'ms':>8}  scan")
        for r in rows:
            print(f"  {r['f1']:7.4f} {r['miou']:7.4f} {r['points']:9,} {r['ms']:8.1f}  {r['scan']}")
        result["per_scan"] = rows
    if args.pr_curve:
        _plot_pr(pooled, args.pr_curve, name)
        print(f"PR curve: {args.pr_curve}")
    if args.json:
        tmp = args.json.with_name(f".{args.json.name}.tmp")
        tmp.write_text(json.dumps(result, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    from tenext._allocator import tune_allocator

    tune_allocator()  # the process entry point, not main(): see tenext._allocator
    raise SystemExit(main())
