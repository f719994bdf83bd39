"""Traversability inference: `predict` (array in, per-point probabilities out) and the ``python -m tenext.infer`` tool."""

from __future__ import annotations

from tenext.infer.cli import main
from tenext.infer.predict import UNCLASSIFIED, NoPointsError, PredictResult, as_transform, predict, predict_scan

__all__ = ["UNCLASSIFIED", "NoPointsError", "PredictResult", "as_transform", "main", "predict", "predict_scan"]
