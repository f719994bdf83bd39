"""Latency of `tenext.infer.predict()` on a real SemanticKITTI scan, next to the same network in spconv 2.3.8.

predict() is array in, probabilities out: voxelize, kernel maps and conv plans, forward, slice (no
file I/O). Median of ``--runs`` (default 20) after 3 warm-ups, per stage. The peer is TE-NeXt built
from spconv layers (SubMConv3d 5^3 stem and 7^3 block convs, SparseConv3d 2^3 stride 2,
SparseInverseConv3d back onto the encoder's sites, LayerNorm / Linear on the features), timed at 1
thread because spconv's multi-threaded CPU path gives wrong results (BASELINES.md): once building
its index pairs every run, once with the pairs cached, the latter in rounds alternating with our
cached forward, each engine warm (the ratio is the median of the per-round ratios). Also prints
the network's arithmetic (GFLOP per forward, counted from the actual maps), what tenext
reaches in GFLOP/s, and this host's dense GEMM rate (torch, 2048^3) as the yardstick for it.

    python benches/bench_predict.py [--scan FILE.bin] [--runs 20] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import tenext
import torch
from tenext.data import read_kitti_bin
from tenext.infer import predict_scan
from tenext.models import load_default
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import spconv_grid, try_spconv  # noqa: E402

SCAN = Path(__file__).resolve().parents[1].parent / "shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin"


def count_flops(model: nn.Module, x: tenext.SparseTensor) -> tuple[float, float]:
    """(total, in the 7^3 convs) multiply-adds x 2 of one forward, from the maps the forward actually built."""
    from tenext.nn.conv import _SparseConvBase

    totals = [0.0, 0.0]

    def conv_hook(mod: _SparseConvBase, inputs: tuple, out: tenext.SparseTensor) -> None:
        xin = inputs[0]
        m = xin.manager._maps[(xin.stride, out.stride, mod.kernel_size, mod.dilation, mod.transposed)]
        f = 2.0 * m.n_pairs * mod.in_channels * mod.out_channels
        totals[0] += f
        totals[1] += f if mod.kernel_size == 7 else 0.0

    def linear_hook(mod: nn.Module, inputs: tuple, out: tenext.SparseTensor) -> None:
        totals[0] += 2.0 * out.feats.shape[0] * mod.in_features * mod.out_features

    hooks = []
    for mod in model.modules():
        if isinstance(mod, _SparseConvBase):
            hooks.append(mod.register_forward_hook(conv_hook))
        elif isinstance(mod, tenext.nn.Linear):
            hooks.append(mod.register_forward_hook(linear_hook))
    # Count on the module path (gradients on): the fused inference path calls the Linear kernels
    # directly, so their hooks would not fire.
    with torch.enable_grad():
        model(x)
    for h in hooks:
        h.remove()
    return totals[0] / 1e9, totals[1] / 1e9


def spconv_tenext(sp, model: nn.Module) -> nn.Module:  # noqa: ANN001
    """TE-NeXt (the shipped model's config) from spconv layers; random weights (timing only)."""
    cfg = model.cfg

    class LN(nn.Module):
        def __init__(self, c: int) -> None:
            super().__init__()
            self.ln = nn.LayerNorm(c)

        def forward(self, x):  # noqa: ANN001, ANN202
            return x.replace_feature(self.ln(x.features))

    class Feat(nn.Module):
        def __init__(self, f: nn.Module) -> None:
            super().__init__()
            self.f = f

        def forward(self, x):  # noqa: ANN001, ANN202
            return x.replace_feature(self.f(x.features))

    class Block(nn.Module):
        def __init__(self, c_in: int, c_out: int, key: str) -> None:
            super().__init__()
            d = c_out // 4
            self.reduce = nn.Sequential(Feat(nn.Linear(c_in, d, bias=False)), LN(d))
            self.conv = sp.SubMConv3d(d, d, cfg.block_kernel, padding=cfg.block_kernel // 2, bias=False, indice_key=key)
            self.expand = nn.Sequential(Feat(nn.Linear(d, c_out, bias=False)), LN(c_out), Feat(nn.GELU()))
            self.short = None if c_in == c_out else nn.Sequential(Feat(nn.Linear(c_in, c_out, bias=False)), LN(c_out))

        def forward(self, x):  # noqa: ANN001, ANN202
            h = self.expand(self.conv(self.reduce(x)))
            skip = x if self.short is None else self.short(x)
            return h.replace_feature(h.features + skip.features)

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c = cfg.stem_channels
            k = cfg.stem_kernel
            self.stem = nn.Sequential(sp.SubMConv3d(1, c, k, padding=k // 2, bias=False, indice_key="stem"), LN(c),
                                      Feat(nn.ReLU()))
            self.down, self.enc, skip_c = nn.ModuleList(), nn.ModuleList(), {1: c}
            for i in range(4):
                self.down.append(nn.Sequential(sp.SparseConv3d(c, c, 2, stride=2, bias=False, indice_key=f"down{i}"), LN(c),
                                               Feat(nn.ReLU())))
                self.enc.append(Block(c, cfg.planes[i], f"subm{i + 1}"))
                c = cfg.planes[i]
                skip_c[2 ** (i + 1)] = c
            self.up, self.dec = nn.ModuleList(), nn.ModuleList()
            for i in range(4):
                stride, c_up = 2 ** (3 - i), cfg.planes[4 + i]
                self.up.append(nn.Sequential(sp.SparseInverseConv3d(c, c_up, 2, bias=False, indice_key=f"down{3 - i}"),
                                             LN(c_up), Feat(nn.ReLU())))
                c_in = c_up + (skip_c[stride] if stride in cfg.skip_strides else 0)
                self.dec.append(Block(c_in, c_up, f"subm{3 - i}" if stride > 1 else "subm0"))
                c = c_up
            self.head = Feat(nn.Linear(c, 1))

        def forward(self, x):  # noqa: ANN001, ANN202
            h = self.stem(x)
            skips = {1: h}
            for i in range(4):
                h = self.enc[i](self.down[i](h))
                skips[2 ** (i + 1)] = h
            for i in range(4):
                stride = 2 ** (3 - i)
                h = self.up[i](h)
                if stride in cfg.skip_strides:
                    h = h.replace_feature(torch.cat([h.features, skips[stride].features], dim=1))
                h = self.dec[i](h)
            return self.head(h)

    return Net().eval()


GEMM_N = 2048


def host_gemm_gflops(threads: int, runs: int = 7) -> float:
    """The machine's dense float32 GEMM rate (torch, ``GEMM_N``^3, median of ``runs``): the yardstick
    for the forward's GFLOP/s, since the targets' milliseconds assume a machine of a given speed
    (BASELINES.md's reached 240-329 GFLOP/s at 1024^3 on 2 threads)."""
    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(GEMM_N, GEMM_N, generator=g), torch.randn(GEMM_N, GEMM_N, generator=g)
    return 2.0 * GEMM_N**3 / _median_ms(lambda: a @ b, runs, warmup=2) / 1e6


def _median_ms(fn, runs: int, warmup: int = 3) -> float:  # noqa: ANN001
    for _ in range(warmup):
        fn()
    return statistics.median(_timed_ms(fn) for _ in range(runs))


def paired_warm_rounds(ours, ours_threads: int, peer, rounds: int) -> tuple[list[float], list[float]]:  # noqa: ANN001
    """Per round, the median of two back-to-back runs of ``ours`` after one untimed, then one run of
    ``peer`` (1 torch thread) after one untimed: each engine timed warm, as a user running it
    scan after scan meets it, and the two close in time.

    This VM's speed drifts by a third within minutes, so timing all of one engine's runs and then
    the other's put the drift into the ratio (3.85-4.38x in three runs within an hour, session
    20); single runs alternating after a pause time each engine cold instead (its caches and
    idle threads after the other's run: 3.57x and 3.73x in two runs).
    """
    ours_ms, peer_ms = [], []
    for _ in range(rounds):
        torch.set_num_threads(ours_threads)
        ours()
        ours_ms.append(statistics.median(_timed_ms(ours) for _ in range(2)))
        torch.set_num_threads(1)
        peer()
        peer_ms.append(_timed_ms(peer))
    torch.set_num_threads(ours_threads)
    return ours_ms, peer_ms


def _timed_ms(fn) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scan", type=Path, default=SCAN)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-spconv", action="store_true")
    ap.add_argument("--allocator", choices=["tuned", "default"], default="tuned",
                    help="tuned: glibc malloc keeps freed blocks, as the CLIs set it (tenext.tune_allocator)")
    args = ap.parse_args(argv)
    tuned = args.allocator == "tuned" and tenext.tune_allocator()
    torch.set_num_threads(args.threads)
    tenext.set_num_threads(args.threads)
    points = read_kitti_bin(args.scan)
    model = load_default()
    info = tenext.build_info()
    print(f"# tenext {tenext.__version__} ({info['dispatched_isa']}), torch {torch.__version__}, {args.threads} threads; "
          f"scan {args.scan.name}: {points.shape[0]:,} points; allocator {'tuned' if tuned else 'default'}")

    stages: dict[str, list[float]] = {}
    totals = []
    for i in range(3 + args.runs):
        t0 = time.perf_counter()
        res = predict_scan(points, model)
        total = 1e3 * (time.perf_counter() - t0)
        if i >= 3:
            totals.append(total)
            for k, v in res.timings_ms.items():
                stages.setdefault(k, []).append(v)
    med = {k: statistics.median(v) for k, v in stages.items()}
    x = tenext.SparseTensor.from_points([points[:, :3]], 0.2)
    gflop, gflop7 = count_flops(model, x)
    with torch.inference_mode():
        cached = _median_ms(lambda: model(x), args.runs)
    gemm = host_gemm_gflops(args.threads)
    fwd_fresh = med["maps"] + med["forward"]
    print(f"voxels {res.n_voxels:,}; {gflop:.2f} GFLOP per forward ({gflop7:.2f} in the 7^3 convs)")
    print(f"predict() median {statistics.median(totals):.1f} ms = " + " + ".join(f"{k} {v:.1f}" for k, v in med.items()))
    print(f"forward incl. maps {fwd_fresh:.1f} ms; forward with cached maps {cached:.1f} ms "
          f"({gflop / cached * 1e3:.0f} GFLOP/s); targets: predict <= 100 ms, forward <= 60 ms")
    print(f"this host's dense float32 GEMM (torch, {GEMM_N}^3, {args.threads} threads): {gemm:.0f} GFLOP/s; the cached forward "
          f"runs at {gflop / cached * 1e3 / gemm:.0%} of it, and a 60 ms forward would need {gflop / 60 * 1e3:.0f} GFLOP/s "
          f"({gflop / 60 * 1e3 / gemm:.0%})")

    sp = None if args.no_spconv else try_spconv()
    if sp is not None:
        coords = x.coords.numpy()
        idx, shape = spconv_grid(coords, pad_to=16)
        net = spconv_tenext(sp, model)
        feats = torch.ones(coords.shape[0], 1)
        torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                full = _median_ms(lambda: net(sp.SparseConvTensor(feats, idx, shape, 1)), max(3, args.runs // 4), warmup=1)
                # spconv reuses only submanifold pairs from a given indice_dict ("only support reuse subm
                # indices"); the strided pairs (a small share of the index time) are rebuilt every run.
                out = net(sp.SparseConvTensor(feats, idx, shape, 1))
                pairs = {k: v for k, v in out.indice_dict.items() if k.startswith(("subm", "stem"))}
        finally:
            torch.set_num_threads(args.threads)

        def ours_cached() -> None:
            with torch.inference_mode():
                model(x)

        def spconv_cached() -> None:
            with torch.inference_mode():
                net(sp.SparseConvTensor(feats, idx, shape, 1, indice_dict=pairs))

        rounds = max(6, args.runs // 3)
        ours_ms, sp_ms = paired_warm_rounds(ours_cached, args.threads, spconv_cached, rounds)
        ratio = statistics.median(s / o for s, o in zip(sp_ms, ours_ms))
        print(f"spconv 2.3.8 TE-NeXt at 1 thread: {full:.1f} ms with index generation, {statistics.median(sp_ms):.1f} ms with "
              f"cached submanifold pairs (ours {statistics.median(ours_ms):.1f} ms in the same {rounds} rounds)")
        print(f"ratios: forward incl. maps vs spconv with index generation {full / fwd_fresh:.2f}x; "
              f"cached forward vs spconv cached pairs {ratio:.2f}x, paired by round (target >= 4x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
