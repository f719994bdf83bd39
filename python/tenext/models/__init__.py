"""TE-NeXt and its ablation baselines: ``create_model(name, **overrides)`` and ``list_models()``."""

from __future__ import annotations

from tenext.models import zoo as _zoo  # noqa: F401  (registers the variants)
from tenext.models._registry import create_model, list_models, register_model
from tenext.models.convert import from_minkowski
from tenext.models.geometric import GeometricBaseline
from tenext.models.pretrained import load_default, load_model
from tenext.models.unet import SparseUNet, UNetConfig

__all__ = ["GeometricBaseline", "SparseUNet", "UNetConfig", "create_model", "from_minkowski", "list_models", "load_default",
           "load_model", "register_model"]
