"""``python -m tenext.infer``: label every point of LiDAR scans traversable / not with the shipped TE-NeXt.

    python -m tenext.infer cloud.bin                      # one scan -> tenext-out/
    python -m tenext.infer seq/velodyne/ --out preds/     # a drive, with a progress bar
    python -m tenext.infer drive.bag --topic /points      # ROS 1 bag, or a ROS 2 bag folder
    python -m tenext.infer --demo                         # a simulated scan, no file needed

Inputs: files, folders and globs of .bin (KITTI), .npy/.npz, .pcd, .ply, .las/.laz and ROS bags.
Per scan, OUT gets NAME.npy (float32 probability per point, NaN = not classified), NAME.label
(SemanticKITTI layout: 1 traversable, 0 not, 0xFFFF not classified), NAME.ply (coloured cloud) and
NAME.png (bird's-eye view). Ground truth (--labels, or .label files in a SemanticKITTI / RELLIS-3D /
plain layout) turns the colours into TP / TN / FP / FN and adds pooled metrics. Every file is
written under a temporary name and renamed, so an interrupted run leaves no partial output.
Exit status: 0 all scans done, 1 some scans failed (each reported, the rest done), 2 nothing done.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main"]

_PROG = "tenext.infer"


@dataclass
class _Row:
    name: str
    points: int
    voxels: int
    traversable_pct: float
    ms: dict[str, float] = field(default_factory=dict)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tenext.infer", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("inputs", nargs="*", help="scan files, folders, globs or ROS bags")
    ap.add_argument("--demo", action="store_true", help="classify a scan made by the package's simulator (with its ground truth)")
    ap.add_argument("--out", type=Path, default=Path("tenext-out"), help="output folder (default: tenext-out)")
    ap.add_argument("--weights", help="a training checkpoint or exported weights (default: the shipped weights)")
    ap.add_argument("--model", choices=["tenext", "tenext-sim", "geometric"], default="tenext",
                    help="tenext: shipped weights; tenext-sim: the simulator-only weights; geometric: the non-learned baseline")
    ap.add_argument("--voxel-size", type=float, default=0.2, help="metres (0.2 as trained)")
    crop = ap.add_mutually_exclusive_group()
    crop.add_argument("--crop", type=float, nargs=2, metavar=("MIN", "MAX"), default=None,
                      help="classify points at horizontal range MIN..MAX m (default 1 45 without labels, off with labels)")
    crop.add_argument("--no-crop", action="store_true", help="classify at every range")
    ap.add_argument("--threshold", type=float, default=None, help="decision threshold (default: the checkpoint's)")
    ap.add_argument("--transform", type=float, nargs="+", metavar="V",
                    help="applied first: 16 numbers (row-major 4x4) or 6 (x y z roll pitch yaw; m, rad)")
    ap.add_argument("--topic", help="PointCloud2 topic of a bag (default: its only one)")
    ap.add_argument("--target-frame", help="move bag clouds into this frame through /tf_static")
    ap.add_argument("--labels", type=Path, help="ground truth: a .label file (one input) or a folder of NAME.label")
    ap.add_argument("--label-map", default=None, help="semantickitti, rellis, binary, synthetic or a YAML (default: per dataset)")
    ap.add_argument("--threads", type=int, default=None, help="threads for torch and the Rust core")
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    ap.add_argument("--no-viz", action="store_true", help="skip the PLY and PNG pictures")
    ap.add_argument("--fail-fast", action="store_true", help="stop at the first bad scan instead of skipping it")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or per-scan table")
    return ap


def _load_model(args: argparse.Namespace) -> Any:
    from tenext.models import load_default, load_model

    if args.weights:
        return load_model(args.weights)
    if args.model == "geometric":
        from tenext.models.geometric import GeometricBaseline

        return GeometricBaseline()
    return load_default("sim" if args.model == "tenext-sim" else None)


def _truth_for(path: Path, n: int, args: argparse.Namespace, single: bool) -> np.ndarray | None:
    """Binary ground truth (1 / 0 / -1) of a scan, from --labels or its dataset layout; None when there is none."""
    from tenext.data import load_label_map, read_label
    from tenext.data.datasets import _layout_of, _record_for_bin

    label_path, dataset = None, "semantickitti"
    if args.labels is not None:
        label_path = args.labels if (single and args.labels.is_file()) else args.labels / f"{path.stem}.label"
        if not label_path.is_file():
            raise ValueError(f"{label_path}: no such label file (from --labels)")
    elif path.suffix == ".bin":
        rec = _record_for_bin(path, _layout_of(path))
        label_path, dataset = rec.label_path, rec.dataset
    if label_path is None:
        return None
    raw = read_label(label_path, n)
    return load_label_map(args.label_map or dataset).binarize(raw)


def _output_stem(path: Path, name: str, root: Path) -> str:
    try:
        rel = path.parent.resolve().relative_to(root)
    except ValueError:
        rel = Path()
    return str(rel / name) if str(rel) != "." else name


def _write_scan_outputs(stem: Path, result: Any, points: np.ndarray, truth: np.ndarray | None, title: str,
                        viz: bool, ms: dict[str, float]) -> None:
    from tenext._atomic import atomic_path
    from tenext.viz import point_classes, write_bev_png, write_colored_ply

    t0 = time.perf_counter()
    with atomic_path(stem.with_suffix(".npy"), suffix=".npy") as tmp:
        np.save(tmp, result.probabilities)
    with atomic_path(stem.with_suffix(".label")) as tmp:
        result.labels.astype("<u4").tofile(tmp)
    t1 = time.perf_counter()
    ms["write"] = 1e3 * (t1 - t0)
    if viz:
        classes = point_classes(result.probabilities, result.threshold, truth)
        write_colored_ply(stem.with_suffix(".ply"), points, classes, result.probabilities)
        write_bev_png(stem.with_suffix(".png"), points, classes, title, with_truth=truth is not None)
        ms["viz"] = 1e3 * (time.perf_counter() - t1)


def _sources(args: argparse.Namespace) -> tuple[list[Path], Path]:
    from tenext.data.formats import expand_inputs

    paths = expand_inputs(args.inputs)
    parents = [p.resolve() if p.is_dir() else p.resolve().parent for p in paths]
    root = Path(os.path.commonpath(parents)) if parents else Path.cwd()
    return paths, root


def _demo_cloud() -> tuple[np.ndarray, np.ndarray]:
    from tenext.data import load_label_map
    from tenext.data.synthetic import generate_scan

    points, classes = generate_scan(2026)
    return points, load_label_map("synthetic").binarize(classes)


def _print_table(rows: list[_Row], pooled: Any, threshold: float, out: Path, rate: float) -> None:
    stages = ["read", "prepare", "voxelize", "maps", "forward", "slice", "write", "viz", "total"]
    used = [s for s in stages if any(s in r.ms for r in rows)]
    head = f"{'scan':<28} {'points':>9} {'voxels':>8} {'trav %':>7} " + " ".join(f"{s:>8}" for s in used)
    print(head)
    for r in rows:
        print(f"{r.name[-28:]:<28} {r.points:>9,} {r.voxels:>8,} {r.traversable_pct:>7.1f} "
              + " ".join(f"{r.ms.get(s, float('nan')):>8.1f}" for s in used))
    if len(rows) > 1:
        med = {s: float(np.median([r.ms.get(s, np.nan) for r in rows])) for s in used}
        print(f"{'median':<28} {'':>9} {'':>8} {'':>7} " + " ".join(f"{med[s]:>8.1f}" for s in used))
    print(f"(ms per stage; {len(rows)} scans at {rate:.2f} scans/s; outputs in {out})")
    if pooled is not None:
        m = pooled.at(threshold)
        print(f"ground truth, pooled over {len(rows)} scans at threshold {threshold:.3f}: F1 {m.f1:.4f}  "
              f"mIoU {m.miou:.4f}  accuracy {m.accuracy:.4f}  precision {m.precision:.4f}  TPR {m.recall:.4f}  "
              f"TNR {m.tnr:.4f}  AUC-PR {pooled.average_precision():.4f}")


def main(argv: list[str] | None = None) -> int:
    """Run the tool; return the exit status (0 all done, 1 some scans failed, 2 nothing done)."""
    args = _parser().parse_args(argv)

    def fail(msg: str) -> int:
        print(f"{_PROG}: error: {msg}", file=sys.stderr)
        return 2

    if not args.inputs and not args.demo:
        return fail("give scan files / folders / bags, or --demo")
    if args.voxel_size <= 0:
        return fail(f"--voxel-size must be > 0, got {args.voxel_size}")
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            return fail(f"--device {args.device}: this torch build has no CUDA device (torch {torch.__version__})")

    import torch

    import tenext
    from tenext._progress import ProgressBar
    from tenext.data import ScanFileError
    from tenext.data.formats import read_clouds
    from tenext.infer.predict import NoPointsError, as_transform, predict_scan
    from tenext.training import CheckpointError
    from tenext.training.metrics import ScoreHistogram

    if args.threads:
        if args.threads < 1:
            return fail(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
        tenext.set_num_threads(args.threads)
    try:
        transform = as_transform(np.reshape(args.transform, (4, 4)) if args.transform and len(args.transform) == 16
                                 else args.transform) if args.transform else None
    except ValueError as e:
        return fail(f"--transform: {e}")
    try:
        model = _load_model(args)
        paths, root = _sources(args) if args.inputs else ([], Path.cwd())
    except (CheckpointError, ScanFileError, FileNotFoundError) as e:
        return fail(str(e))
    if isinstance(model, torch.nn.Module):
        model = model.to(args.device)
    threshold = args.threshold if args.threshold is not None else float(getattr(model, "threshold", 0.5))

    rows: list[_Row] = []
    failures: list[str] = []
    pooled = ScoreHistogram()
    any_truth = False
    bar = ProgressBar(len(paths) + int(args.demo), label="scans ", enabled=not args.quiet)

    def process(points: np.ndarray, name: str, source: str, truth: np.ndarray | None, read_ms: float) -> None:
        nonlocal any_truth
        crop = None if args.no_crop else (tuple(args.crop) if args.crop else (None if truth is not None else (1.0, 45.0)))
        t0 = time.perf_counter()
        result = predict_scan(points, model, crop=crop, threshold=threshold, transform=transform,
                              voxel_size=args.voxel_size, device=args.device)
        ms = {"read": read_ms, **result.timings_ms}
        if result.n_nonfinite:
            print(f"{_PROG}: warning: {source}: {result.n_nonfinite:,} of {points.shape[0]:,} points have NaN/Inf "
                  "coordinates; they are left unclassified", file=sys.stderr)
        classified = result.classified
        title = f"{source}\n{int(classified.sum()):,} points classified, threshold {result.threshold:.3f}"
        stem = args.out / name
        _write_scan_outputs(stem, result, points, truth, title, not args.no_viz, ms)
        ms["total"] = read_ms + 1e3 * (time.perf_counter() - t0)
        trav = float((result.probabilities[classified] >= result.threshold).mean() * 100) if classified.any() else 0.0
        rows.append(_Row(name, int(points.shape[0]), result.n_voxels, trav, ms))
        if truth is not None:
            any_truth = True
            ok = classified & (truth >= 0)
            pooled.add(torch.from_numpy(result.probabilities[ok]), torch.from_numpy(truth[ok].astype(np.int64)))

    bad = (ScanFileError, NoPointsError, OverflowError, ValueError, OSError)
    if args.demo:
        points, truth = _demo_cloud()
        process(points, "demo", "simulated demo scan (seed 2026)", truth, 0.0)
        bar.advance()
    for path in paths:
        try:
            t_read = time.perf_counter()
            for cloud in read_clouds(path, topic=args.topic, target_frame=args.target_frame):
                read_ms = 1e3 * (time.perf_counter() - t_read)
                truth = _truth_for(path, cloud.points.shape[0], args, single=len(paths) == 1)
                process(cloud.points, _output_stem(path, cloud.name, root), str(cloud.path), truth, read_ms)
                t_read = time.perf_counter()
        except bad as e:
            msg = str(e) if str(e).startswith(str(path)) else f"{path}: {e}"
            failures.append(msg)
            print(f"\n{_PROG}: error: {msg}" + ("" if args.fail_fast else " (skipped)"), file=sys.stderr)
            if args.fail_fast:
                break
        bar.advance(note=path.name)
    bar.close()
    if rows:
        if not args.quiet:
            _print_table(rows, pooled if any_truth else None, threshold, args.out, bar.rate)
        summary = {"scans": [r.__dict__ for r in rows], "failures": failures, "threshold": threshold,
                   "scans_per_s": bar.rate}
        if any_truth:
            m = pooled.at(threshold)
            summary["metrics"] = {**m.as_dict(), "auc_pr": pooled.average_precision()}
        from tenext._atomic import atomic_path

        try:
            with atomic_path(args.out / "summary.json") as tmp:
                tmp.write_text(json.dumps(summary, indent=2))
        except OSError as e:
            return fail(str(e))
    if not rows:
        return fail(f"no scan could be classified ({len(failures)} failed)") if failures else fail("no scans found")
    return 1 if failures else 0
