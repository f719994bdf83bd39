"""The training loop: data, AdamW + warm restarts, point-level BCE, validation, early stopping, checkpoints.

Determinism is by construction: the scan order of epoch ``e`` is a permutation drawn from
``(seed, e)``, augmentation draws from ``(seed, e, iteration)``, and the torch RNG (DropPath) is
saved in every checkpoint, so a run resumed from any checkpoint, even one written mid-epoch,
continues exactly as the uninterrupted run would have. Under ``torchrun`` each rank takes every
world-size-th batch slot, gradients are averaged by DDP (gloo on CPU) and metrics all-reduced;
rank 0 writes.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
import yaml

import tenext
from tenext.data import Augment, LidarScans, Scan, collate, crop_scan, find_scans
from tenext.data.synthetic import GENERATOR_VERSION, Sensor, write_scan
from tenext.models import create_model
from tenext.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tenext.training.config import TrainConfig, config_to_yaml, scene_params
from tenext.training.metrics import ScoreHistogram
from tenext.training.schedule import WarmRestarts

__all__ = ["TrainResult", "point_logits", "train"]


@dataclass
class TrainResult:
    """What a finished run reports."""

    best_f1: float
    best_threshold: float
    epochs_run: int
    stopped_early: bool
    out_dir: Path


class _Dist:
    """Rank / world size from torchrun's environment; initialises gloo (CPU) when world > 1."""

    def __init__(self) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        if self.world > 1 and not torch.distributed.is_initialized():
            backend = "nccl" if torch.cuda.is_available() else "gloo"
            torch.distributed.init_process_group(backend)

    @property
    def main(self) -> bool:
        return self.rank == 0

    def all_reduce_sum(self, values: list[float]) -> list[float]:
        if self.world == 1:
            return values
        t = torch.tensor(values, dtype=torch.float64)
        torch.distributed.all_reduce(t)
        return t.tolist()

    def barrier(self) -> None:
        if self.world > 1:
            torch.distributed.barrier()


class _Progress:
    """A one-line progress bar on stderr: iteration, loss, scans/s (throttled)."""

    def __init__(self, enabled: bool, epoch: int, total: int) -> None:
        self.enabled, self.epoch, self.total = enabled, epoch, total
        self.t0 = self.last = time.perf_counter()
        self.scans = 0

    def update(self, i: int, loss: float, scans: int) -> None:
        self.scans += scans
        now = time.perf_counter()
        if self.enabled and (now - self.last > 0.5 or i == self.total):
            rate = self.scans / max(1e-9, now - self.t0)
            bar = "#" * int(20 * i / max(1, self.total))
            sys.stderr.write(f"\repoch {self.epoch:3d} [{bar:<20}] {i}/{self.total} loss {loss:.4f} {rate:.2f} scans/s")
            sys.stderr.flush()
            self.last = now

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def point_logits(model: torch.nn.Module, scans: list[Scan], voxel_size: float) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Per-point logits (N,) of a batch of scans and their labels (N,) (1 / 0 / -1)."""
    batch = collate(scans, voxel_size)
    out = model(batch.input)
    logits = out.feats[:, 0].index_select(0, torch.from_numpy(batch.input.point_inverse))
    return logits, batch.labels


def masked_bce(logits: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Mean BCE over points that are not ignored (label -1), and how many there were."""
    valid = labels >= 0
    n = int(valid.sum())
    if n == 0:
        return logits.sum() * 0.0, 0
    return F.binary_cross_entropy_with_logits(logits[valid], labels[valid].to(logits.dtype)), n


def _synthetic_records(cfg: TrainConfig, which: str, log: Any) -> list:
    d = cfg.data
    count = d.synthetic_train if which == "train" else d.synthetic_val
    if count == 0:
        return []
    first = d.synthetic_seed + (0 if which == "train" else d.synthetic_train)
    # Keyed by generator version and sensor columns: the same seed gives other scans under either.
    # Keyed also by the scene overrides (a digest of their YAML), which change every scan.
    key = f"v{GENERATOR_VERSION}-c{d.synthetic_columns}"
    if d.synthetic_scene:
        digest = hashlib.sha1(yaml.safe_dump(dict(sorted(d.synthetic_scene.items()))).encode()).hexdigest()[:10]
        key += f"-s{digest}"
    folder = Path(d.synthetic_dir or Path(cfg.out_dir) / "synthetic") / key / which
    sensor = Sensor(columns=d.synthetic_columns)
    params = scene_params(d.synthetic_scene) if d.synthetic_scene else None
    paths = []
    for k, seed in enumerate(range(first, first + count)):
        path = folder / f"{seed:06d}.bin"
        if not (path.exists() and path.with_suffix(".label").exists()):
            write_scan(folder, seed, sensor, params)
            log(f"simulated {which} scan {k + 1}/{count} (seed {seed}) -> {path}")
        paths.append(path)
    return find_scans(paths)


class _Scans:
    """Training or validation scans (files + simulated), with the right label map per source."""

    def __init__(self, cfg: TrainConfig, which: str, log: Any) -> None:
        files = cfg.data.train if which == "train" else cfg.data.val
        fixed = cfg.data.label_map or None
        self.sets = []
        if files:
            self.sets.append(LidarScans(find_scans(list(files)), label_map=fixed, require_labels=True))
        synth = _synthetic_records(cfg, which, log)
        if synth:
            self.sets.append(LidarScans(synth, label_map=fixed or "synthetic", require_labels=True))
        self.index = [(s, i) for s in self.sets for i in range(len(s))]
        self._cache: dict[int, Scan] = {}
        self.crop = (cfg.data.crop_min, cfg.data.crop_max)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> Scan:
        scan = self._cache.get(k)
        if scan is None:
            s, i = self.index[k]
            scan = self._cache[k] = crop_scan(s[i], *self.crop)
        return scan


def _augmented(scan: Scan, aug: Augment, seed: int, epoch: int, it: int, slot: int) -> Scan:
    if not aug.enabled:
        return scan
    rng = np.random.default_rng([seed, epoch, it, slot])
    return Scan(aug(scan.points, rng), scan.labels, scan.record)


def _state(model: torch.nn.Module, opt: torch.optim.Optimizer, sched: WarmRestarts, cfg: TrainConfig, *,
           epoch: int, next_iter: int, best_f1: float, best_threshold: float, bad_epochs: int,
           threshold: float) -> dict[str, Any]:
    core = model.module if hasattr(model, "module") else model
    return {
        "format": "tenext-train-v1",
        "model": core.state_dict(),
        "model_name": cfg.model.name,
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "epoch": epoch,
        "next_iter": next_iter,
        "best_f1": float(best_f1),
        "best_threshold": float(best_threshold),
        "bad_epochs": int(bad_epochs),
        "threshold": float(threshold),
        "rng_torch": torch.get_rng_state(),
        "config": config_to_yaml(cfg),
        "tenext_version": tenext.__version__,
    }


def validate(model: torch.nn.Module, scans: _Scans, cfg: TrainConfig, dist: _Dist) -> ScoreHistogram:
    """Pooled score histograms over this rank's share of the validation scans, all-reduced."""
    hist = ScoreHistogram()
    model.eval()
    with torch.no_grad():
        for k in range(dist.rank, len(scans), dist.world):
            logits, labels = point_logits(model, [scans[k]], cfg.data.voxel_size)
            assert labels is not None
            hist.add(torch.sigmoid(logits), labels)
    hist.all_reduce()
    model.train()
    return hist


def train(cfg: TrainConfig, *, resume: bool = False, log: Any = print, progress: bool = True) -> TrainResult:
    """Run (or resume) training as configured; return the best validation F1 and its threshold."""
    dist = _Dist()
    say = log if dist.main else (lambda *_: None)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
        tenext.set_num_threads(cfg.threads)
    out = Path(cfg.out_dir)
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.yaml").write_text(config_to_yaml(cfg))
    dist.barrier()
    train_scans = _Scans(cfg, "train", say)
    val_scans = _Scans(cfg, "val", say)
    if len(train_scans) == 0:
        raise ValueError("no training scans found")
    dist.barrier()

    torch.manual_seed(cfg.seed)
    model = create_model(cfg.model.name, **cfg.model.overrides)
    if cfg.model.init:
        _load_init_weights(model, cfg.model.init)
        say(f"initialised from {cfg.model.init}")
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    sched = WarmRestarts(opt, cfg.optim.t0_epochs, cfg.optim.warmup_epochs)
    start_epoch, start_iter = 0, 0
    best_f1, best_threshold, bad_epochs, threshold = -1.0, 0.5, 0, 0.5
    last_path = out / "last.pt"
    if resume and last_path.exists():
        st = load_checkpoint(last_path)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        torch.set_rng_state(st["rng_torch"])
        start_epoch, start_iter = int(st["epoch"]), int(st["next_iter"])
        best_f1, best_threshold = float(st["best_f1"]), float(st["best_threshold"])
        bad_epochs, threshold = int(st["bad_epochs"]), float(st["threshold"])
        say(f"resumed from {last_path} at epoch {start_epoch}, iteration {start_iter}")
    elif resume:
        say(f"no checkpoint at {last_path}: starting fresh")
    net: torch.nn.Module = model
    if dist.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)

    aug = Augment(cfg.data.augment_yaw, cfg.data.augment_flip, cfg.data.augment_scale, cfg.data.augment_jitter)
    bs = cfg.optim.batch_size
    global_bs = bs * dist.world
    iters = math.ceil(len(train_scans) / global_bs)
    if cfg.max_iters_per_epoch:
        iters = min(iters, cfg.max_iters_per_epoch)
    metrics_path = out / "metrics.csv"
    stopped_early = False
    epoch = start_epoch
    for epoch in range(start_epoch, cfg.optim.epochs):
        if bad_epochs >= cfg.optim.patience:
            # a run killed after its early-stopping checkpoint was written resumes here: it is already done
            stopped_early = True
            say(f"early stop: validation F1 did not improve for {bad_epochs} epochs")
            epoch -= 1
            break
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(train_scans))
        bar = _Progress(progress and dist.main, epoch, iters)
        loss_sum, loss_n = 0.0, 0
        t_epoch = time.perf_counter()
        for it in range(start_iter if epoch == start_epoch else 0, iters):
            sched.step(epoch + it / iters)
            slots = [(s, order[(it * global_bs + dist.rank * bs + s) % len(order)]) for s in range(bs)]
            scans = [_augmented(train_scans[int(k)], aug, cfg.seed, epoch, it, s) for s, k in slots]
            logits, labels = point_logits(net, scans, cfg.data.voxel_size)
            assert labels is not None
            loss, n_valid = masked_bce(logits, labels)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.optim.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
            opt.step()
            loss_sum += float(loss.detach()) * n_valid
            loss_n += n_valid
            bar.update(it + 1, loss_sum / max(1, loss_n), len(scans) * dist.world)
            if cfg.checkpoint_every and (it + 1) % cfg.checkpoint_every == 0 and it + 1 < iters and dist.main:
                save_checkpoint(_state(model, opt, sched, cfg, epoch=epoch, next_iter=it + 1, best_f1=best_f1,
                                       best_threshold=best_threshold, bad_epochs=bad_epochs, threshold=threshold),
                                last_path)
            _maybe_inject_kill(epoch * iters + it + 1)
        bar.close()
        loss_sum, loss_n = dist.all_reduce_sum([loss_sum, float(loss_n)])
        train_loss = loss_sum / max(1.0, loss_n)
        row: dict[str, Any] = {"epoch": epoch, "train_loss": train_loss, "lr": opt.param_groups[0]["lr"],
                               "seconds": time.perf_counter() - t_epoch}
        if len(val_scans):
            hist = validate(model, val_scans, cfg, dist)  # unwrapped: DDP's forward syncs buffers on every rank
            m = hist.best_f1()
            threshold = m.threshold
            row.update({f"val_{k}": v for k, v in m.as_dict().items() if k not in ("tp", "fp", "tn", "fn")})
            row["val_auc_pr"] = hist.average_precision()
            improved = m.f1 > best_f1
            score = m.f1
        else:
            improved, score = True, -train_loss
        if improved:
            best_f1, best_threshold, bad_epochs = score, threshold, 0
        else:
            bad_epochs += 1
        if dist.main:
            say(f"epoch {epoch}: loss {train_loss:.4f}" + (f", val F1 {row['val_f1']:.4f} mIoU {row['val_miou']:.4f} "
                                                           f"at threshold {threshold:.3f}" if "val_f1" in row else ""))
            _append_csv(metrics_path, row)
            state = _state(model, opt, sched, cfg, epoch=epoch + 1, next_iter=0, best_f1=best_f1,
                           best_threshold=best_threshold, bad_epochs=bad_epochs, threshold=threshold)
            if improved:
                save_checkpoint({k: state[k] for k in ("format", "model", "model_name", "config", "tenext_version")}
                                | {"threshold": threshold, "epoch": epoch, "val_f1": float(score)}, out / "best.pt")
            save_checkpoint(state, last_path)
        dist.barrier()
        if bad_epochs >= cfg.optim.patience:
            stopped_early = True
            say(f"early stop: validation F1 did not improve for {bad_epochs} epochs")
            break
    return TrainResult(best_f1, best_threshold, epoch + 1, stopped_early, out)


def _load_init_weights(model: torch.nn.Module, path: str) -> None:
    """Start from another run's weights (fp16 shipped weights are widened); a mismatch names the file."""
    state = load_checkpoint(path, required=("model",))
    weights = {k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()}
    try:
        model.load_state_dict(weights)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: does not match model {type(model).__name__} ({str(e).splitlines()[0]})") from None


def _maybe_inject_kill(iterations_done: int) -> None:
    """Fault injection for tests: SIGKILL this process once ``TENEXT_FAULT_KILL_AFTER_ITER`` iterations are done."""
    target = os.environ.get("TENEXT_FAULT_KILL_AFTER_ITER")
    if target is not None and iterations_done == int(target):
        os.kill(os.getpid(), 9)


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    fields = list(row)
    if not new:
        with path.open() as f:
            header = next(csv.reader(f), None)
        if header:
            fields = header + [k for k in row if k not in header]
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)
