"""Resource limits: big or hostile inputs either finish within measured memory or fail early and clearly.

Each case runs in its own subprocess so its peak resident memory (``ru_maxrss``) is its own:

- ``10M points``: voxelize and `tenext.infer.predict` a 10-million-point cloud (80 x 80 m, 0.2 m voxels);
- ``near the key bounds``: points whose voxels sit at the edge of the 18-bit key range, and just outside;
- ``explosive voxel size``: a 120k-point scan at a voxel size that would need more than the key range;
- ``9^3 dense block``: a submanifold 9^3 kernel map on a dense 48^3 block (110,592 voxels, 80 M pairs).

    python benches/limits.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

CASES = {
    "10M points": """
import numpy as np, tenext
from tenext.infer import predict
rng = np.random.default_rng(0)
n = {n}
pts = np.empty((n, 3), np.float32)
pts[:, :2] = rng.uniform(-40, 40, (n, 2)); pts[:, 2] = rng.normal(-1.7, 0.1, n)  # ground-like, 80 x 80 m
c, inv = tenext.ops.voxelize(pts, 0.2)
p = predict(pts, crop=None)
print(f"{{len(c):,}} voxels; {{int(np.isfinite(p).sum()):,}} points classified")
""",
    "near the key bounds": """
import numpy as np, tenext
v = 0.2
edge = np.array([[131071.4 * v, 0, 0], [-131072 * v + 1e-3, 0, 0]], np.float64)
c, _ = tenext.ops.voxelize(edge, v, batch=np.zeros(2, np.int32))
print("edge voxels", c.tolist())
try:
    tenext.ops.voxelize(np.array([[131072.5 * v, 0, 0]]), v)
    print("NOT REJECTED")
except OverflowError as e:
    print("outside:", e)
try:
    tenext.ops.kernel_map(c, c, 3)
    print("NOT REJECTED")
except OverflowError as e:
    print("kernel reach:", e)
""",
    "explosive voxel size": """
import numpy as np, tenext
from tenext.data import read_kitti_bin
pts = np.ascontiguousarray(read_kitti_bin("../shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin")[:, :3])
try:
    tenext.ops.voxelize(pts, 1e-5)
    print("NOT REJECTED")
except OverflowError as e:
    print("rejected:", e)
""",
    "9^3 dense block": """
import numpy as np, tenext
s = {side}
g = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1).reshape(-1, 3)
c = np.ascontiguousarray(np.column_stack([np.zeros(len(g)), g]).astype(np.int32))
m = tenext.ops.kernel_map(c, c, 9)
print(f"{{len(c):,}} voxels, {{len(m.in_idx):,}} pairs ({{8 * len(m.in_idx) / 1e6:.0f}} MB of pairs)")
""",
}


def run_case(name: str, code: str) -> dict[str, object]:
    """Run ``code`` in a fresh interpreter; return its output, exit status, seconds and peak RSS (MB)."""
    wrapper = code + "\nimport resource, sys\nprint('PEAK_MB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, text=True, timeout=1800)
    secs = time.perf_counter() - t0
    lines = (proc.stdout + proc.stderr).strip().splitlines()
    peak = next((float(x.split()[1]) for x in lines if x.startswith("PEAK_MB")), float("nan"))
    text = [x for x in lines if not x.startswith("PEAK_MB")]
    return {"case": name, "rc": proc.returncode, "seconds": round(secs, 1), "peak_mb": round(peak) if peak == peak else None, "output": text[-4:]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1M points and a 32^3 block")
    args = ap.parse_args(argv)
    print(f"# baseline: a bare interpreter with tenext imported uses "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB here")
    for name, code in CASES.items():
        code = code.format(n=1_000_000 if args.quick else 10_000_000, side=32 if args.quick else 48)
        r = run_case(name, code)
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
