"""Quick timing of the fused Rust sparse convolution vs torch gather-GEMM-scatter (cached map).

Coordinates: a real SemanticKITTI scan voxelized at 0.05 m and 0.2 m (with a batch column);
submanifold maps for k in {3, 7}. Both paths run at 2 threads (torch and tenext); medians of
repeated runs, interleaved so that machine noise hits both alike. Prints ms and ratios.

Usage: python benches/bench_conv_quick.py [--voxel 0.05 0.2] [--channels 8 16 24 32 64] [--kernels 3 7] [--reps 7]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import tenext
import torch
from tenext import ops
from tenext.sparse.conv import MapTensors, set_conv_backend, sparse_conv

SCAN = Path(__file__).resolve().parents[1].parent / "shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin"


def _time(fn, reps: int) -> list[float]:  # noqa: ANN001
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scan", type=Path, default=SCAN)
    p.add_argument("--voxel", type=float, nargs="+", default=[0.05, 0.2])
    p.add_argument("--channels", type=int, nargs="+", default=[8, 16, 24, 32, 64])
    p.add_argument("--kernels", type=int, nargs="+", default=[3, 7])
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    tenext.set_num_threads(a.threads)
    pts = np.ascontiguousarray(np.fromfile(a.scan, dtype=np.float32).reshape(-1, 4)[:, :3])
    print(f"scan {a.scan.name}: {len(pts)} points; threads {a.threads}; isa {tenext.build_info()['dispatched_isa']}")
    print(f"{'voxel':>5} {'k':>2} {'C':>3} {'pairs':>8} | {'fwd torch':>9} {'fused':>7} {'x':>5} {'GF/s':>5} | {'f+b torch':>9} {'fused':>7} {'x':>5} | plan ms")
    rng = torch.Generator().manual_seed(0)
    for v in a.voxel:
        coords, _ = ops.voxelize(pts, v, batch=np.zeros(len(pts), np.int32))
        n = len(coords)
        for k in a.kernels:
            km = ops.kernel_map(coords, coords, k)
            m = MapTensors.from_map(km, n_out=n, n_in=n)
            t0 = time.perf_counter()
            m.plan(n)
            plan_ms = (time.perf_counter() - t0) * 1e3
            for c in a.channels:
                x = torch.randn(n, c, generator=rng)
                w = torch.randn(k**3, c, c, generator=rng) / (c * 30) ** 0.5
                xg, wg = x.clone().requires_grad_(), w.clone().requires_grad_()
                gy = torch.randn(n, c, generator=rng)

                def fwd() -> None:
                    with torch.no_grad():
                        sparse_conv(x, w, m)

                def fwdbwd() -> None:
                    xg.grad = wg.grad = None
                    sparse_conv(xg, wg, m).backward(gy)

                res: dict[tuple[str, str], list[float]] = {}
                for backend in ("torch", "fused", "torch", "fused"):  # interleaved
                    set_conv_backend(backend)
                    fwd(), fwdbwd()  # warm-up
                    res.setdefault((backend, "f"), []).extend(_time(fwd, a.reps))
                    res.setdefault((backend, "fb"), []).extend(_time(fwdbwd, a.reps))
                set_conv_backend(None)
                md = {key: statistics.median(val) for key, val in res.items()}
                gf = 2 * len(km) * c * c / (md[("fused", "f")] * 1e6)
                print(
                    f"{v:>5} {k:>2} {c:>3} {len(km):>8} | {md[('torch', 'f')]:>9.2f} {md[('fused', 'f')]:>7.2f} "
                    f"{md[('torch', 'f')] / md[('fused', 'f')]:>5.2f} {gf:>5.0f} | {md[('torch', 'fb')]:>9.2f} "
                    f"{md[('fused', 'fb')]:>7.2f} {md[('torch', 'fb')] / md[('fused', 'fb')]:>5.2f} | {plan_ms:.1f}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
