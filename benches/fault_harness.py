"""Fault-injection harness: SIGKILL training at random moments, resume, and check nothing is lost.

Runs a tiny `python -m tenext.train` config (simulated scans, a 3^3-kernel TE-NeXt, checkpoints
every iteration) in a subprocess, kills it with SIGKILL after a random delay, then checks that
``last.pt`` (if one was written yet) loads with ``weights_only=True`` and that ``--resume`` continues
from it. Repeats ``--kills`` times on the same run folder, then lets the run finish and compares its
final weights with an uninterrupted run of the same config: they must be bit-identical (resumption
is exact by construction, see `tenext.training.loop`).

    python benches/fault_harness.py [--kills 20] [--seed 0]

Prints the tally: kills, checkpoints that loaded, resumes that continued, runs lost.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _args(out: Path, synth: Path, epochs: int) -> list[str]:
    sets = [f"out_dir={out}", f"data.synthetic_dir={synth}", "data.synthetic_train=3", "data.synthetic_val=1",
            "data.synthetic_columns=128", "model.overrides.block_kernel=3", "optim.batch_size=1", f"optim.epochs={epochs}",
            "optim.t0_epochs=2", "optim.patience=1000", "checkpoint_every=1", "threads=1"]
    return [sys.executable, "-m", "tenext.train", "--no-progress"] + [a for s in sets for a in ("--set", s)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=60)
    args = ap.parse_args(argv)
    from tenext.training import CheckpointError, load_checkpoint

    rng = np.random.default_rng(args.seed)
    root = Path(tempfile.mkdtemp(prefix="tenext-faults-"))
    synth = root / "synthetic"
    straight = root / "straight"
    t0 = time.perf_counter()
    subprocess.run(_args(straight, synth, args.epochs), check=True, capture_output=True, timeout=900)
    full = time.perf_counter() - t0
    print(f"# uninterrupted run: {full:.1f} s; killing a resumed run {args.kills} times at random moments")
    run = root / "killed"
    loaded = resumed = lost = finished_early = 0
    for k in range(args.kills):
        cmd = _args(run, synth, args.epochs) + (["--resume"] if (run / "last.pt").exists() else [])
        before = load_checkpoint(run / "last.pt") if (run / "last.pt").exists() else None
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        delay = float(rng.uniform(2.0, 6.0))  # about 2 s of it is interpreter and torch start-up
        try:
            proc.wait(timeout=delay)
            finished_early += 1  # it completed before the kill: nothing to test this round
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        if not (run / "last.pt").exists():
            print(f"kill {k + 1}: after {delay:.1f} s, before the first checkpoint")
            continue
        try:
            st = load_checkpoint(run / "last.pt")
            loaded += 1
        except CheckpointError as e:
            lost += 1
            print(f"kill {k + 1}: last.pt does not load: {e}")
            continue
        progressed = before is None or (st["epoch"], st["next_iter"]) >= (before["epoch"], before["next_iter"])
        resumed += int(progressed)
        print(f"kill {k + 1}: after {delay:.1f} s at epoch {st['epoch']}, iteration {st['next_iter']}: "
              f"checkpoint loads{'' if progressed else ', but went BACKWARDS'}")
        if proc.returncode == 0:
            break
    subprocess.run(_args(run, synth, args.epochs) + ["--resume"], check=True, capture_output=True, timeout=900)
    a = load_checkpoint(straight / "last.pt")["model"]
    b = load_checkpoint(run / "last.pt")["model"]
    identical = all(torch.equal(a[n], b[n]) for n in a)
    print(f"\nkills {args.kills}: checkpoints loaded {loaded}, resumes that continued {resumed}, lost {lost}, "
          f"finished before the kill {finished_early}; final weights identical to the uninterrupted run: {identical}")
    return 0 if lost == 0 and identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
