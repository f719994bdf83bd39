"""Loading trained models: from a training checkpoint, or the weights shipped with the package."""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from tenext.models._registry import create_model
from tenext.training.checkpoint import CheckpointError, load_checkpoint

__all__ = ["load_default", "load_model"]

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
_DEFAULT_FILES = {"real": "tenext_kitti_rellis_sim.pt", "sim": "tenext_sim.pt"}


def load_model(path: str | Path) -> torch.nn.Module:
    """A model from a ``python -m tenext.train`` checkpoint (``best.pt`` or ``last.pt``), in eval mode.

    The model's name and overrides come from the config stored in the checkpoint; its decision
    threshold (from validation) is set as ``model.threshold``. Loads with ``weights_only=True``.
    """
    state = load_checkpoint(path, required=("model", "config"))
    try:
        cfg = yaml.safe_load(state["config"])
        model_cfg = cfg.get("model", {})
        model = create_model(model_cfg.get("name", state.get("model_name", "tenext")), **model_cfg.get("overrides", {}))
        weights = {k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()}
        model.load_state_dict(weights)
    except (yaml.YAMLError, AttributeError, RuntimeError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: does not match its model ({type(e).__name__}: {e})".split("\n")[0]) from None
    model.threshold = float(state.get("threshold", 0.5))
    return model.eval()


def load_default(kind: str | None = None) -> torch.nn.Module:
    """The TE-NeXt weights shipped with the package, in eval mode, with ``.threshold``.

    Parameters
    ----------
    kind
        ``"real"``: trained on simulated scans plus real SemanticKITTI / RELLIS-3D frames
        (CC BY-NC-SA 3.0, non-commercial); ``"sim"``: simulator only (the code's MIT licence).
        None: ``"real"`` when this build ships it, else ``"sim"``.
    """
    if kind is None:
        kind = "real" if (WEIGHTS_DIR / _DEFAULT_FILES["real"]).exists() else "sim"
    if kind not in _DEFAULT_FILES:
        raise ValueError(f"kind must be one of {sorted(_DEFAULT_FILES)}, got {kind!r}")
    path = WEIGHTS_DIR / _DEFAULT_FILES[kind]
    if not path.exists():
        raise FileNotFoundError(f"{path}: this build ships no {kind!r} weights yet")
    return load_model(path)
