"""``python -m tenext.training.export``: turn a training checkpoint into shippable inference weights.

    python -m tenext.training.export runs/sim/best.pt python/tenext/weights/tenext_sim.pt --note "..."

Keeps only what inference needs (model weights in fp16, the model config, the decision threshold,
the validation F1, provenance text) so a 5.4 M-parameter TE-NeXt fits in about 11 MB. Loading widens
the weights back to float32 (`tenext.models.load_model`); fp16 rounding moves probabilities by
about 1e-3, which the export measures on a probe scan and stores as ``fp16_max_abs_error``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tenext.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

__all__ = ["export_weights", "main"]


def _probe_error(state: dict[str, Any], half: dict[str, torch.Tensor], tmp_dir: Path) -> float:
    """Largest |p_fp32 - p_fp16| over the voxels of a simulated scan."""
    from tenext.data.synthetic import generate_scan
    from tenext.infer.predict import predict
    from tenext.models import load_model

    full_path, half_path = tmp_dir / ".probe32.pt", tmp_dir / ".probe16.pt"
    try:
        save_checkpoint(state, full_path)
        save_checkpoint(state | {"model": half}, half_path)
        points, _ = generate_scan(12345)
        a = predict(points, load_model(full_path))
        b = predict(points, load_model(half_path))
        return float(np.nanmax(np.abs(a - b)))
    finally:
        full_path.unlink(missing_ok=True)
        half_path.unlink(missing_ok=True)


def export_weights(src: str | Path, dst: str | Path, note: str = "") -> dict[str, Any]:
    """Write the fp16 inference checkpoint of ``src`` to ``dst`` atomically; return what was written (less weights)."""
    st = load_checkpoint(src, required=("model", "config"))
    half = {k: v.half() if v.is_floating_point() else v for k, v in st["model"].items()}
    base = {"format": "tenext-weights-v1", "model_name": st.get("model_name", "tenext"), "config": st["config"],
            "threshold": float(st.get("threshold", 0.5)), "val_f1": float(st.get("val_f1", float("nan"))),
            "epoch": int(st.get("epoch", -1)), "tenext_version": st.get("tenext_version", ""), "note": note}
    err = _probe_error(base | {"model": st["model"]}, half, Path(dst).parent)
    out = base | {"fp16_max_abs_error": err}
    save_checkpoint(out | {"model": half}, dst)
    return out


def main(argv: list[str] | None = None) -> int:
    """Export and print a one-line summary; return the exit code."""
    ap = argparse.ArgumentParser(prog="python -m tenext.training.export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="best.pt or last.pt of a training run")
    ap.add_argument("out", type=Path, help="where to write the fp16 weights")
    ap.add_argument("--note", default="", help="provenance text stored in the file (data, config, commit)")
    args = ap.parse_args(argv)
    try:
        info = export_weights(args.checkpoint, args.out, args.note)
    except (CheckpointError, OSError) as e:
        print(f"tenext.training.export: error: {e}", file=sys.stderr)
        return 2
    size = args.out.stat().st_size / 1e6
    print(f"{args.out}: {size:.2f} MB, threshold {info['threshold']:.4f}, val F1 {info['val_f1']:.4f}, "
          f"fp16 max |dp| {info['fp16_max_abs_error']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
