"""Side-by-side benchmark of the tenext engine against its peers, all measured in ONE run.

    python benches/bench_engine.py            # everything (about 10-20 minutes on 2 cores)
    python benches/bench_engine.py --quick    # fewer repeats, no 0.05 m conv grid
    python benches/bench_engine.py --parts voxelize,kmap

Peers, each optional (reported as n/a when not installed): numpy baselines (packed int64 keys with
np.unique / np.searchsorted), spconv 2.3.8 (`pip install spconv==2.3.8`, CPU build; its convs are
timed at 1 thread because its multi-threaded CPU path is wrong), Open3D (`pip install open3d-cpu`,
needs Debian's libusb-1.0-0) and the fixed torch peer (per offset index_select -> mm -> index_add_
on the same map, float32). Kernel-map timings start from a shuffled int32 (N, 4) numpy array and
end with the outputs the conv consumes; nothing is cached between timed calls. Every table prints
ratios (peer time / tenext time: > 1 means tenext is faster). Each row's candidates run
interleaved, round-robin; a ratio is the median, over the rounds in which both ran, of the two
times of one round, so that the VM's drift between minutes does not enter it. Times are medians.
The allocator is tuned as the command-line tools tune it (`--allocator default` to compare).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tenext
import torch
from tenext.data.synthetic import Sensor, generate_scan
from tenext.sparse import ops as sparse_ops
from tenext.sparse.conv import MapTensors, fused_by_default, sparse_conv

REPO = Path(__file__).resolve().parents[1]
REAL_SCAN = REPO.parent / "shared" / "data" / "real" / "semantickitti" / "seq00_000000_mini-kitti" / "000000.bin"
THREADS = 2


SETTLE_S = 0.02
"""Pause before every timed call. Each engine's idle threads spin for a while after its own call
(torch's OpenMP workers, tenext's lingering workers); a call timed right after another engine's
would share the cores with them. 3-30 ms of pause all give the same time for a 7^3 conv after a
torch matmul (11.2-11.6 ms), none gives 14.4 ms. spconv's `PointToVoxel` leaves them spinning
longer: a 0.2 m voxelize of the real scan timed 5 ms after it took 2.90 ms, 20 ms after it 2.65 ms,
after numpy's `np.unique` 2.54 ms either way (medians of 40 alternating rounds, AMD EPYC host)."""


@dataclass
class Timed:
    """One candidate of `interleaved`: the call, how many timed runs, and the torch thread count it
    runs at (set before each call, outside the timed region; spconv's CPU path needs 1)."""

    fn: Callable[[], object]
    repeats: int
    torch_threads: int = THREADS


@dataclass
class Timings:
    """What `interleaved` measured: each candidate's wall times (ms) by round."""

    samples: dict[str, dict[int, float]]

    def __getitem__(self, name: str) -> float:
        """Median time of ``name`` in ms."""
        return statistics.median(self.samples[name].values())

    def get(self, name: str) -> float | None:
        """Median time of ``name``, or None when it was not timed."""
        return self[name] if name in self.samples else None

    def ratio(self, peer: str, ours: str) -> float | None:
        """Median over the rounds both ran of ``peer``'s time / ``ours``: a paired ratio, so a slow
        minute of the VM slows both sides of each pair instead of one side's median. None when
        ``peer`` was not timed."""
        if peer not in self.samples:
            return None
        pairs = [t / self.samples[ours][r] for r, t in self.samples[peer].items() if r in self.samples[ours]]
        return statistics.median(pairs) if pairs else None


def interleaved(candidates: dict[str, Timed], warmup: int = 2) -> Timings:
    """Wall times of each candidate, their runs interleaved round-robin.

    The shared VM's speed drifts by tens of percent between minutes, so timing one engine's runs
    and then the other's puts the drift into the ratio. Interleaved, each ratio compares runs of
    the same moments. A candidate with fewer repeats runs in evenly spread rounds. The caller's
    torch thread count is restored afterwards.
    """
    threads = torch.get_num_threads()
    for c in candidates.values():
        torch.set_num_threads(c.torch_threads)
        for _ in range(warmup):
            c.fn()
    rounds = max(c.repeats for c in candidates.values())
    samples: dict[str, dict[int, float]] = {name: {} for name in candidates}
    for r in range(rounds):
        for name, c in candidates.items():
            if (r + 1) * c.repeats // rounds == r * c.repeats // rounds:
                continue  # not this candidate's round
            torch.set_num_threads(c.torch_threads)
            time.sleep(SETTLE_S)
            t = time.perf_counter()
            c.fn()
            samples[name][r] = 1e3 * (time.perf_counter() - t)
    torch.set_num_threads(threads)
    return Timings(samples)


def fmt_ms(v: float | None) -> str:
    return "n/a" if v is None else f"{v:9.2f}"


def fmt_ratio(ratio: float | None) -> str:
    return "n/a" if ratio is None else f"{ratio:6.1f}x"


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print(f"\n## {title}")
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)] if rows else [len(h) for h in header]
    print(" | ".join(h.rjust(w) for h, w in zip(header, widths)))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(" | ".join(c.rjust(w) for c, w in zip(r, widths)))
    sys.stdout.flush()


# --------------------------------------------------------------------------- inputs
def load_inputs() -> dict[str, np.ndarray]:
    scans = {"simulated 64-beam": generate_scan(0, Sensor(columns=2048))[0][:, :3].copy()}
    if REAL_SCAN.exists():
        scans["real KITTI seq00"] = np.fromfile(REAL_SCAN, dtype=np.float32).reshape(-1, 4)[:, :3].copy()
    return scans


def shuffled_coords(points: np.ndarray, voxel: float, seed: int = 0) -> np.ndarray:
    coords, _ = tenext.ops.voxelize(points, voxel, batch=np.zeros(points.shape[0], np.int32))
    rng = np.random.default_rng(seed)
    return np.ascontiguousarray(coords[rng.permutation(coords.shape[0])])


# --------------------------------------------------------------------------- numpy baselines
BIAS = 1 << 19  # 20-bit fields: coordinates within +-2^19 voxels


def pack_np(c: np.ndarray) -> np.ndarray:
    c = c.astype(np.int64)
    return (c[:, 0] << 60) | ((c[:, 1] + BIAS) << 40) | ((c[:, 2] + BIAS) << 20) | (c[:, 3] + BIAS)


def numpy_voxelize(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    q = np.floor(points.astype(np.float64) / voxel).astype(np.int64) + BIAS
    keys = (q[:, 0] << 40) | (q[:, 1] << 20) | q[:, 2]
    uniq, inverse = np.unique(keys, return_inverse=True)
    return uniq, inverse


def numpy_kernel_map(in_coords: np.ndarray, out_coords: np.ndarray, k: int, step: int = 1) -> tuple:
    """Packed int64 keys, both sides sorted, one ``np.searchsorted`` per offset (sorted probes stay
    cache-friendly), then each offset's pairs put in output-row order: the strong numpy baseline."""
    keys_in = pack_np(in_coords)
    in_order = np.argsort(keys_in, kind="stable")
    sorted_in = keys_in[in_order]
    keys_out = pack_np(out_coords)
    out_order = np.argsort(keys_out, kind="stable")
    sorted_out = keys_out[out_order]
    lo = -(k - 1) // 2 if k % 2 else 0
    rng = range(lo, lo + k)
    ins, outs, ptr = [], [], [0]
    for dx in rng:
        for dy in rng:
            for dz in rng:
                probe = sorted_out + (((dx * step) << 40) + ((dy * step) << 20) + dz * step)
                pos = np.searchsorted(sorted_in, probe)
                pos[pos == sorted_in.shape[0]] = 0
                hit = np.flatnonzero(sorted_in[pos] == probe)
                out_rows = out_order[hit]
                by_out = np.argsort(out_rows, kind="stable")
                ins.append(in_order[pos[hit]][by_out])
                outs.append(out_rows[by_out])
                ptr.append(ptr[-1] + hit.shape[0])
    return np.concatenate(ins).astype(np.int32), np.concatenate(outs).astype(np.int32), np.asarray(ptr)


# --------------------------------------------------------------------------- peers (optional)
def try_spconv():
    try:
        import spconv.pytorch as spconv  # noqa: F401
        from spconv.core import ConvAlgo  # noqa: F401
        from spconv.pytorch import ops as spops
        from spconv.pytorch.utils import PointToVoxel  # noqa: F401

        # spconv's CPU backward asks for a CUDA stream on CPU-only torch (BASELINES.md).
        spops.get_current_stream = lambda: 0  # type: ignore[attr-defined]
        import spconv.pytorch.conv as spconv_conv

        if hasattr(spconv_conv, "get_current_stream"):
            spconv_conv.get_current_stream = lambda: 0
        return sys.modules["spconv.pytorch"]
    except Exception as e:  # noqa: BLE001 - any import failure just means "not installed"
        print(f"# spconv not available: {type(e).__name__}: {e}")
        return None


def try_open3d():
    try:
        import open3d as o3d

        return o3d
    except Exception as e:  # noqa: BLE001
        print(f"# open3d not available: {type(e).__name__}: {e}")
        return None


def spconv_grid(coords: np.ndarray, pad_to: int = 8) -> tuple[torch.Tensor, list[int]]:
    """Shift coordinates to be non-negative; pad the spatial shape (spconv drops odd last planes)."""
    c = coords.astype(np.int64).copy()
    c[:, 1:] -= c[:, 1:].min(axis=0)
    c[:, 1:] -= c[:, 1:].min(axis=0) % 2  # keep the origin at a multiple of the stride
    shape = [int(-(-(m + 1) // pad_to) * pad_to) for m in c[:, 1:].max(axis=0)]
    return torch.from_numpy(c.astype(np.int32)), shape


# --------------------------------------------------------------------------- sections
def bench_voxelize(scans: dict[str, np.ndarray], reps: int, sp, o3d) -> None:
    rows = []
    for name, pts in scans.items():
        pts64 = pts.astype(np.float64)
        for v in (0.05, 0.2):
            n_vox = tenext.ops.voxelize(pts, v)[0].shape[0]
            cands = {"ours": Timed(lambda: tenext.ops.voxelize(pts, v), reps), "numpy": Timed(lambda: numpy_voxelize(pts, v), reps)}
            if sp is not None:
                from spconv.pytorch.utils import PointToVoxel

                lo, hi = pts.min(axis=0) - v, pts.max(axis=0) + v
                gen = PointToVoxel(vsize_xyz=[v] * 3, coors_range_xyz=[*lo.tolist(), *hi.tolist()], num_point_features=3,
                                   max_num_voxels=pts.shape[0], max_num_points_per_voxel=1)
                pc = torch.from_numpy(pts)
                try:
                    gen.generate_voxel_with_id(pc)
                    cands["spconv"] = Timed(lambda: gen.generate_voxel_with_id(pc), reps)
                except Exception as e:  # noqa: BLE001
                    print(f"# spconv PointToVoxel failed at {v} m: {e}")
            if o3d is not None:
                pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts64))
                lo, hi = pcd.get_min_bound() - v, pcd.get_max_bound() + v
                cands["open3d"] = Timed(lambda: pcd.voxel_down_sample_and_trace(v, lo, hi, False), max(3, reps // 3))
            times = interleaved(cands)
            ours, npy, spc, o3t = times["ours"], times["numpy"], times.get("spconv"), times.get("open3d")
            rows.append([name, f"{v}", f"{pts.shape[0]:,}", f"{n_vox:,}", fmt_ms(ours), fmt_ms(npy), fmt_ms(spc), fmt_ms(o3t),
                         fmt_ratio(times.ratio("numpy", "ours")), fmt_ratio(times.ratio("spconv", "ours")),
                         fmt_ratio(times.ratio("open3d", "ours"))])
    table("voxelize with inverse map (ms, median)",
          ["input", "voxel m", "points", "voxels", "tenext", "numpy unique", "spconv P2V", "open3d", "vs numpy", "vs spconv",
           "vs open3d"], rows)


def tenext_map_for_conv(in_c: np.ndarray, out_c: np.ndarray, k: int) -> MapTensors:
    """Everything the conv consumes, from coordinates: the map, its torch conversion and, when the
    fused kernels are in use, their plan (so the map time includes every transformation)."""
    if fused_by_default():  # as `CoordinateManager` builds a map for the fused kernels
        return MapTensors.from_plan(*sparse_ops.kernel_map_plan(in_c, out_c, k), n_out=out_c.shape[0])
    km = tenext.ops.kernel_map(in_c, out_c, k)
    return MapTensors.from_map(km, n_out=out_c.shape[0], n_in=in_c.shape[0])


def bench_kernel_maps(scans: dict[str, np.ndarray], reps: int, sp) -> None:
    rows = []
    for name, pts in scans.items():
        for v in (0.05, 0.2):
            c = shuffled_coords(pts, v)
            coarse, _ = tenext.ops.downsample(c, 2)
            cases = [("subm k=3", c, c, 3), ("subm k=7", c, c, 7), ("k=2 s=2", c, coarse, 2)]
            for label, a, b, k in cases:
                ref = tenext.ops.kernel_map(a, b, k)
                pairs = len(ref)
                ni, no, nptr = numpy_kernel_map(a, b, k)
                same = np.array_equal(ni, ref.in_idx) and np.array_equal(no, ref.out_idx) and np.array_equal(nptr, ref.offset_ptr)
                if not same:
                    print(f"# WARNING: the numpy map differs from tenext's ({name}, {v} m, {label})")
                slow = k == 7 and c.shape[0] > 60_000
                peer_reps = max(3, reps // 3) if slow else reps
                cands = {"ours": Timed(lambda: tenext_map_for_conv(a, b, k), reps),
                         "ours caller": Timed(lambda: tenext.ops.kernel_map(a, b, k), reps),
                         "numpy": Timed(lambda: numpy_kernel_map(a, b, k), peer_reps)}
                if sp is not None:
                    from spconv.core import ConvAlgo
                    from spconv.pytorch import ops as spops

                    idx, shape = spconv_grid(a)
                    subm = label.startswith("subm")
                    stride, pad = ([1] * 3, [k // 2] * 3) if subm else ([2] * 3, [0] * 3)

                    def spconv_map(idx=idx, shape=shape, subm=subm, stride=stride, pad=pad, k=k) -> object:
                        return spops.get_indice_pairs(idx, 1, shape, ConvAlgo.Native, [k] * 3, stride, pad, [1] * 3, [0] * 3, subm=subm)

                    torch.set_num_threads(1)
                    try:
                        spconv_map()
                        cands["spconv"] = Timed(spconv_map, peer_reps, torch_threads=1)
                    except Exception as e:  # noqa: BLE001
                        print(f"# spconv get_indice_pairs failed ({label}): {e}")
                    torch.set_num_threads(THREADS)
                times = interleaved(cands, warmup=1)
                ours, npy, spc = times["ours"], times["numpy"], times.get("spconv")
                rows.append([name, f"{v}", label, f"{a.shape[0]:,}", f"{pairs:,}", fmt_ms(ours), fmt_ms(times["ours caller"]), fmt_ms(npy),
                             fmt_ms(spc), fmt_ratio(times.ratio("numpy", "ours")), fmt_ratio(times.ratio("spconv", "ours"))])
    table("kernel maps from shuffled int32 coords (ms, median; 'tenext' is everything the fused conv consumes: the map "
          "with its plan, which keeps a dense map in sorted order; 'caller order' is ops.kernel_map's numpy arrays)",
          ["input", "voxel m", "map", "voxels", "pairs", "tenext", "caller order", "numpy", "spconv 1thr", "vs numpy", "vs spconv"],
          rows)


def bench_size_sweep(scans: dict[str, np.ndarray], reps: int) -> None:
    """tenext vs the numpy baseline from 10^3 to 10^6 voxels (the scan tiled with shifted copies)."""
    base = shuffled_coords(next(iter(scans.values())), 0.05)
    rows = []
    for n in (1_000, 10_000, 100_000, 1_000_000):
        copies = -(-n // base.shape[0])
        tiles = [base + np.array([0, 4000 * t, 0, 0], np.int32) for t in range(copies)]
        c = np.ascontiguousarray(np.concatenate(tiles)[np.random.default_rng(n).permutation(copies * base.shape[0])[:n]])
        for k in (3, 7):
            r = 3 if n >= 1_000_000 else reps
            npy_reps = 1 if n >= 1_000_000 and k == 7 else min(r, 3)
            times = interleaved({"ours": Timed(lambda: tenext_map_for_conv(c, c, k), r),
                                 "numpy": Timed(lambda: numpy_kernel_map(c, c, k), npy_reps)}, warmup=0)
            ours, npy = times["ours"], times["numpy"]
            rows.append([f"{n:,}", f"{k}", fmt_ms(ours), fmt_ms(npy), fmt_ratio(times.ratio("numpy", "ours"))])
    table("submanifold kernel map vs numpy by size (ms, median)", ["voxels", "k", "tenext", "numpy", "vs numpy"], rows)


def torch_peer_conv(feats: torch.Tensor, weight: torch.Tensor, per_offset: list[tuple[int, torch.Tensor, torch.Tensor]],
                    n_out: int) -> torch.Tensor:
    out = feats.new_zeros((n_out, weight.shape[2]))
    for k, in_k, out_k in per_offset:
        out = out.index_add(0, out_k, feats.index_select(0, in_k) @ weight[k])
    return out


def bench_conv(scans: dict[str, np.ndarray], reps: int, sp, quick: bool) -> None:
    rows = []
    inputs = []
    for name, pts in scans.items():
        for v in ((0.2,) if quick else (0.05, 0.2)):
            inputs.append((name, v, shuffled_coords(pts, v)))
    for name, v, c in inputs:
        for k in (3, 7):
            m = tenext_map_for_conv(c, c, k)
            per_offset = [(kk, m.in_idx[lo:hi], m.out_idx[lo:hi]) for kk, lo, hi in m.active]
            n = c.shape[0]
            for ch in (8, 16, 24, 32, 64):
                torch.manual_seed(0)
                x = torch.randn(n, ch)
                w = torch.randn(k**3, ch, ch) / (ch * k**3) ** 0.5
                r = max(3, reps // 3) if (v == 0.05 and k == 7 and ch >= 32) else reps
                y_ours = sparse_conv(x, w, m)
                y_peer = torch_peer_conv(x, w, per_offset, n)
                err = float((y_ours - y_peer).abs().max() / y_peer.abs().max().clamp_min(1e-30))

                # Every engine's backward starts from this one upstream gradient. A `.sum().backward()`
                # would time a torch reduction too, and at 2 threads its OpenMP workers then spin for
                # milliseconds on the core our next kernel needs (spconv's, at 1 thread, never wake).
                upstream = torch.ones(n, ch)

                def fb_ours() -> None:
                    xr, wr = x.detach().requires_grad_(), w.detach().requires_grad_()
                    sparse_conv(xr, wr, m).backward(upstream)

                def fb_peer() -> None:
                    xr, wr = x.detach().requires_grad_(), w.detach().requires_grad_()
                    torch_peer_conv(xr, wr, per_offset, n).backward(upstream)

                cands = {"fwd ours": Timed(lambda: sparse_conv(x, w, m), r),
                         "fwd peer": Timed(lambda: torch_peer_conv(x, w, per_offset, n), r),
                         "fb ours": Timed(fb_ours, r), "fb peer": Timed(fb_peer, r)}
                if sp is not None:
                    cands.update(spconv_conv_candidates(sp, c, ch, k, r, upstream))
                times = interleaved(cands)
                t_ours, t_peer, tb_ours, tb_peer = times["fwd ours"], times["fwd peer"], times["fb ours"], times["fb peer"]
                t_sp, tb_sp = times.get("fwd spconv"), times.get("fb spconv")
                # the fastest correct peer by median, then the paired ratio against it
                best_f = min(("fwd peer", "fwd spconv"), key=lambda name: times.get(name) or float("inf"))
                best_fb = min(("fb peer", "fb spconv"), key=lambda name: times.get(name) or float("inf"))
                flops = 2.0 * m.n_pairs * ch * ch
                rows.append([f"{name} {v}", f"{k}", f"{ch}", f"{m.n_pairs:,}", fmt_ms(t_ours), fmt_ms(t_peer), fmt_ms(t_sp),
                             fmt_ratio(times.ratio(best_f, "fwd ours")), f"{flops / t_ours / 1e6:6.1f}", fmt_ms(tb_ours), fmt_ms(tb_peer),
                             fmt_ms(tb_sp), fmt_ratio(times.ratio(best_fb, "fb ours")), f"{err:.1e}"])
    table(f"submanifold Conv3d with a cached map (ms, median; torch peer at {THREADS} threads, spconv at 1 thread; "
          "'vs best' = fastest correct peer / tenext; f+b = forward, then backward from one fixed upstream gradient)",
          ["input m", "k", "C", "pairs", "fwd tenext", "fwd torch", "fwd spconv", "fwd vs best", "GFLOP/s", "f+b tenext",
           "f+b torch", "f+b spconv", "f+b vs best", "rel err"], rows)


def spconv_conv_candidates(sp, coords: np.ndarray, ch: int, k: int, reps: int, upstream: torch.Tensor) -> dict[str, Timed]:
    """spconv's SubMConv3d forward and forward+backward with cached pairs, at 1 thread (empty when
    it fails); the backward starts from ``upstream``, the gradient every engine of the row gets."""
    from spconv.core import ConvAlgo

    idx, shape = spconv_grid(coords)
    torch.set_num_threads(1)
    try:
        conv = sp.SubMConv3d(ch, ch, k, padding=k // 2, bias=False, indice_key="bench", algo=ConvAlgo.Native)
        feats = torch.randn(coords.shape[0], ch)
        # The pairs are cached in the *output's* indice_dict; a tensor built with that dict reuses them.
        pairs = conv(sp.SparseConvTensor(feats, idx, shape, 1)).indice_dict
        x = sp.SparseConvTensor(feats, idx, shape, 1, indice_dict=pairs)

        def fb() -> None:
            xr = sp.SparseConvTensor(feats.detach().requires_grad_(), idx, shape, 1, indice_dict=pairs)
            conv(xr).features.backward(upstream)

        fb()
        return {"fwd spconv": Timed(lambda: conv(x), reps, torch_threads=1), "fb spconv": Timed(fb, reps, torch_threads=1)}
    except Exception as e:  # noqa: BLE001
        print(f"# spconv conv failed (C={ch}, k={k}): {type(e).__name__}: {e}")
        return {}
    finally:
        torch.set_num_threads(THREADS)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats; conv grid at 0.2 m only")
    parser.add_argument("--parts", default="voxelize,kmap,sweep,conv")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--allocator", choices=["tuned", "default"], default="tuned",
                        help="tuned: glibc malloc keeps freed blocks, as the CLIs set it (tenext.tune_allocator); "
                             "every engine in the process shares the setting")
    args = parser.parse_args(argv)
    tuned = args.allocator == "tuned" and tenext.tune_allocator()
    info = tenext.build_info()
    print(f"# tenext {tenext.__version__} from {Path(tenext.__file__).parent}")
    print(f"# build_info: {info}")
    if info["profile"] != "release":
        print("refusing to benchmark a debug build: install the release wheel (pip install .)", file=sys.stderr)
        return 2
    if info.get("target_features_native"):
        print("refusing: this build was compiled with target-cpu=native; benchmark the portable wheel", file=sys.stderr)
        return 2
    torch.set_num_threads(THREADS)
    tenext.set_num_threads(THREADS)
    print(f"# torch {torch.__version__}, {THREADS} threads; machine: {os.cpu_count()} cpus; "
          f"allocator {'tuned' if tuned else 'default'}")
    reps = args.repeats or (5 if args.quick else 15)
    scans = load_inputs()
    for name, pts in scans.items():
        print(f"# input {name}: {pts.shape[0]:,} points")
    sp, o3d = try_spconv(), try_open3d()
    parts = set(args.parts.split(","))
    if "voxelize" in parts:
        bench_voxelize(scans, reps, sp, o3d)
    if "kmap" in parts:
        bench_kernel_maps(scans, reps, sp)
    if "sweep" in parts:
        bench_size_sweep(scans, reps)
    if "conv" in parts:
        bench_conv(scans, max(3, reps // 2), sp, args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
