"""TE-NeXt training and inference throughput on CPU, in scans per second.

Inference: predict() per scan (voxelize, fresh kernel maps, forward, slice), as a user's stream of
scans would run it. Training: one AdamW step on a batch (collate, forward, point-level BCE,
backward, step), as `python -m tenext.train` runs it; scans/s = batch / step time. Both on real
SemanticKITTI frames (when ../shared is beside the checkout) and on simulated scans. Medians.

    python benches/bench_throughput.py [--threads 2] [--batch 4] [--steps 6]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import tenext
import torch
from tenext.data import LidarScans, Scan, find_scans, load_label_map
from tenext.data.synthetic import generate_scan
from tenext.infer import predict
from tenext.models import create_model, load_default
from tenext.training.loop import masked_bce, point_logits

REAL = Path(__file__).resolve().parents[1].parent / "shared/data/real/semantickitti"


def _scans(which: str, n: int) -> list[Scan]:
    if which == "real":
        recs = [r for r in find_scans(REAL) if "crop50" not in str(r.bin_path)][:n]
        ds = LidarScans(recs, require_labels=True)
        return [ds[i] for i in range(len(ds))]
    lm = load_label_map("synthetic")
    out = []
    for seed in range(n):
        pts, cls = generate_scan(500 + seed)
        out.append(Scan(pts, lm.binarize(cls), None))  # type: ignore[arg-type]
    return out


def bench(scans: list[Scan], batch: int, steps: int) -> tuple[float, float, float]:
    """(mean points per scan, inference scans/s, training scans/s)."""
    model = load_default()
    for s in scans[:2]:
        predict(s.points, model)
    t = []
    for s in scans:
        t0 = time.perf_counter()
        predict(s.points, model)
        t.append(time.perf_counter() - t0)
    infer = 1.0 / statistics.median(t)

    net = create_model("tenext").train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    times = []
    for step in range(steps + 1):
        chunk = [scans[(step * batch + j) % len(scans)] for j in range(batch)]
        t0 = time.perf_counter()
        logits, labels = point_logits(net, chunk, 0.2)
        loss, _ = masked_bce(logits, labels)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step:  # the first step warms up allocators and thread pools
            times.append(time.perf_counter() - t0)
    train = batch / statistics.median(times)
    return float(np.mean([s.points.shape[0] for s in scans])), infer, train


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    tenext.set_num_threads(args.threads)
    tuned = tenext.tune_allocator()  # as the CLIs do
    print(f"# TE-NeXt throughput, {args.threads} threads, training batch {args.batch}, torch {torch.__version__}, "
          f"allocator {'tuned' if tuned else 'default'}")
    print(f"{'scans':<26} {'points/scan':>12} {'inference scans/s':>18} {'training scans/s':>17}")
    sets = ["simulated"] + (["real"] if REAL.is_dir() else [])
    for which in sets:
        scans = _scans(which, 8)
        pts, infer, train = bench(scans, args.batch, args.steps)
        label = "real SemanticKITTI" if which == "real" else "simulated (64 x 1024)"
        print(f"{label:<26} {pts:>12,.0f} {infer:>18.2f} {train:>17.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
