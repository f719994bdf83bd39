"""``python -m tenext.demo``: an honest engine demo until the inference tool lands.

Generates a LiDAR-like scan, voxelizes it at 0.2 m, runs one forward pass of a small sparse U-Net
(random weights: this shows the engine, not a trained model) and prints sizes and timings per stage.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

import tenext
from tenext._scan import demo_scan


class TinyUNet(nn.Module):
    """Stem 5^3, two strided levels with 3^3 convs, transposed convs back with skips, a 1-logit head."""

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        tn = tenext.nn
        self.stem = nn.Sequential(tn.Conv3d(1, width, 5), tn.LayerNorm(width), tn.ReLU())
        self.down1 = nn.Sequential(tn.Conv3d(width, 2 * width, 2, stride=2), tn.LayerNorm(2 * width), tn.ReLU(),
                                   tn.Conv3d(2 * width, 2 * width, 3), tn.ReLU())
        self.down2 = nn.Sequential(tn.Conv3d(2 * width, 4 * width, 2, stride=2), tn.LayerNorm(4 * width), tn.ReLU(),
                                   tn.Conv3d(4 * width, 4 * width, 3), tn.ReLU())
        self.up2 = nn.Sequential(tn.ConvTranspose3d(4 * width, 2 * width, 2, stride=2), tn.ReLU())
        self.up1 = nn.Sequential(tn.ConvTranspose3d(4 * width, width, 2, stride=2), tn.ReLU())
        self.head = tn.Linear(2 * width, 1)

    def forward(self, x: tenext.SparseTensor) -> tenext.SparseTensor:
        """Encoder, decoder with concatenated skips, per-voxel logit."""
        s1 = self.stem(x)
        s2 = self.down1(s1)
        s4 = self.down2(s2)
        u2 = tenext.cat(self.up2(s4), s2)
        u1 = tenext.cat(self.up1(u2), s1)
        return self.head(u1)


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m tenext.demo", description=__doc__)
    parser.add_argument("--voxel-size", type=float, default=0.2)
    parser.add_argument("--threads", type=int, default=None, help="threads for torch and the Rust core")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
        tenext.set_num_threads(args.threads)
    torch.manual_seed(0)
    info = tenext.build_info()
    print(f"tenext {tenext.__version__} ({info['profile']} build, {info['dispatched_isa']}, "
          f"{tenext.get_num_threads()} core threads, torch {torch.__version__} with {torch.get_num_threads()} threads)")

    t0 = time.perf_counter()
    scan = demo_scan()
    t1 = time.perf_counter()
    x = tenext.SparseTensor.from_points([scan[:, :3]], args.voxel_size)
    t2 = time.perf_counter()
    net = TinyUNet().eval()
    with torch.no_grad():
        net(x)  # warm-up: builds and caches every kernel map of this scan
        t3 = time.perf_counter()
        x2 = tenext.SparseTensor.from_points([scan[:, :3]], args.voxel_size)
        t4 = time.perf_counter()
        logits = net(x2)
        t5 = time.perf_counter()
        per_point = logits.to_points()
    t6 = time.perf_counter()
    strides = {s: x2.manager.coords(s).shape[0] for s in x2.manager.strides}
    print(f"scan: {scan.shape[0]:,} points (generated in {1e3 * (t1 - t0):.1f} ms)")
    print(f"voxelize at {args.voxel_size} m: {len(x):,} voxels in {1e3 * (t2 - t1):.2f} ms")
    print("voxels per tensor stride: " + ", ".join(f"{s}: {n:,}" for s, n in strides.items()))
    print(f"first forward (maps + convs): {1e3 * (t3 - t2):.1f} ms; "
          f"second forward on a fresh tensor: {1e3 * (t5 - t4):.1f} ms")
    print(f"output: {tuple(logits.feats.shape)} voxel logits -> {tuple(per_point.shape)} point logits "
          f"({1e3 * (t6 - t5):.2f} ms to slice); parameters: {sum(p.numel() for p in net.parameters()):,}")
    print("(random weights: this demo shows the engine; trained TE-NeXt inference is `python -m tenext.infer`)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
