"""The paper's colours (DESIGN.md section 5) and the per-point classes they paint.

Without ground truth a point is traversable or not; with it, a true / false positive / negative
(traversable is the positive class). Points the network did not classify, and points whose ground
truth is ignored, are grey.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLASS_COLORS", "CLASS_NAMES", "point_classes"]

TRAVERSABLE, NOT_TRAVERSABLE, FALSE_POSITIVE, FALSE_NEGATIVE, UNCLASSIFIED = 0, 1, 2, 3, 4
CLASS_COLORS = np.array([(127, 179, 213), (241, 148, 138), (106, 90, 205), (255, 195, 0), (160, 160, 160)], dtype=np.uint8)
"""RGB per class index: traversable / TP, not traversable / TN, FP, FN, unclassified."""
CLASS_NAMES = ("traversable", "not traversable", "false positive", "false negative", "not classified")
GT_NAMES = ("true positive", "true negative", "false positive", "false negative", "not classified / ignored")


def point_classes(probabilities: np.ndarray, threshold: float, truth: np.ndarray | None = None) -> np.ndarray:
    """uint8 class index per point (see `CLASS_COLORS`); ``truth`` is 1 / 0 / -1 (ignored) per point."""
    prob = np.asarray(probabilities)
    ok = ~np.isnan(prob)
    pred = np.zeros(prob.shape[0], dtype=bool)
    pred[ok] = prob[ok] >= threshold
    cls = np.where(pred, TRAVERSABLE, NOT_TRAVERSABLE).astype(np.uint8)
    if truth is not None:
        t = np.asarray(truth)
        cls[pred & (t == 0)] = FALSE_POSITIVE
        cls[~pred & (t == 1)] = FALSE_NEGATIVE
        ok &= t >= 0
    cls[~ok] = UNCLASSIFIED
    return cls
