"""``python -m tenext.train``: train TE-NeXt (or a baseline) from a YAML config.

    python -m tenext.train --config configs/sim.yaml --set optim.epochs=20 --set out_dir=runs/a
    python -m tenext.train --config configs/sim.yaml --resume          # continue runs/a exactly
    torchrun --nproc-per-node 2 -m tenext.train --config configs/sim.yaml

Writes ``out_dir/config.yaml`` (the resolved config), ``last.pt`` (resumable), ``best.pt`` (the best
validation F1, with its threshold) and ``metrics.csv``.
"""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, load the config strictly, train; return the exit code."""
    ap = argparse.ArgumentParser(prog="python -m tenext.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="YAML config (unknown keys are errors)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config value, e.g. optim.lr=1e-3 (repeatable)")
    ap.add_argument("--resume", action="store_true", help="continue from out_dir/last.pt")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    from tenext.data import ScanFileError
    from tenext.training import CheckpointError, ConfigError, load_config, train

    try:
        cfg = load_config(args.config, args.overrides)
        result = train(cfg, resume=args.resume, progress=not args.no_progress)
    except (ConfigError, ScanFileError, CheckpointError, ValueError) as e:
        print(f"tenext.train: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. the disk filled up while writing a checkpoint
        print(f"tenext.train: error: {e}", file=sys.stderr)
        return 1
    finally:
        # Under torchrun: tear the gloo group down before the interpreter exits. Left to exit-time
        # destructors, a rank was seen to die with SIGABRT after training had finished.
        import torch.distributed as td

        if td.is_available() and td.is_initialized():
            td.destroy_process_group()
    if os.environ.get("RANK", "0") != "0":  # under torchrun only rank 0 reports
        return 0
    print(f"best validation F1 {result.best_f1:.4f} at threshold {result.best_threshold:.3f} after "
          f"{result.epochs_run} epochs{' (early stop)' if result.stopped_early else ''}; checkpoints in {result.out_dir}")
    return 0


if __name__ == "__main__":
    from tenext._allocator import tune_allocator

    tune_allocator()  # the process entry point, not main(): see tenext._allocator
    raise SystemExit(main())
