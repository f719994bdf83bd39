"""Point-level metrics from ONE pooled confusion matrix, and the F1-optimal threshold (DESIGN.md section 6).

Validation pools per-class score histograms (4,096 bins on [0, 1]; all-reduced across ranks), which
give the whole precision-recall curve at once: the F1-optimal threshold, AUC-PR (average precision)
and the confusion matrix at any threshold.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

__all__ = ["BINS", "ConfusionMetrics", "ScoreHistogram", "metrics_from_confusion"]

BINS = 4096


@dataclass(frozen=True)
class ConfusionMetrics:
    """Metrics of a binary confusion matrix, traversable = positive."""

    tp: int
    fp: int
    tn: int
    fn: int
    threshold: float

    @property
    def precision(self) -> float:
        """TP / (TP + FP)."""
        return self.tp / max(1, self.tp + self.fp)

    @property
    def recall(self) -> float:
        """TP / (TP + FN), also called TPR."""
        return self.tp / max(1, self.tp + self.fn)

    @property
    def tnr(self) -> float:
        """TN / (TN + FP)."""
        return self.tn / max(1, self.tn + self.fp)

    @property
    def accuracy(self) -> float:
        """(TP + TN) / all."""
        return (self.tp + self.tn) / max(1, self.tp + self.fp + self.tn + self.fn)

    @property
    def f1(self) -> float:
        """2 TP / (2 TP + FP + FN)."""
        return 2 * self.tp / max(1, 2 * self.tp + self.fp + self.fn)

    @property
    def miou(self) -> float:
        """Mean of the traversable and non-traversable IoUs."""
        iou_pos = self.tp / max(1, self.tp + self.fp + self.fn)
        iou_neg = self.tn / max(1, self.tn + self.fn + self.fp)
        return 0.5 * (iou_pos + iou_neg)

    def as_dict(self) -> dict[str, float]:
        """All counts and metrics as plain numbers."""
        d = {k: float(v) for k, v in asdict(self).items()}
        d.update(f1=self.f1, accuracy=self.accuracy, precision=self.precision, recall=self.recall, tpr=self.recall,
                 tnr=self.tnr, miou=self.miou)
        return d


def metrics_from_confusion(tp: int, fp: int, tn: int, fn: int, threshold: float) -> ConfusionMetrics:
    """Wrap counts in `ConfusionMetrics`."""
    return ConfusionMetrics(int(tp), int(fp), int(tn), int(fn), float(threshold))


class ScoreHistogram:
    """Per-class histograms of predicted probabilities, pooled over a whole evaluation set."""

    def __init__(self, bins: int = BINS) -> None:
        self.bins = bins
        self.pos = torch.zeros(bins, dtype=torch.float64)
        self.neg = torch.zeros(bins, dtype=torch.float64)

    def add(self, prob: torch.Tensor, labels: torch.Tensor) -> None:
        """Add probabilities ``prob`` (N,) with labels 1 / 0 / -1 (ignored)."""
        prob = prob.detach().reshape(-1).to(torch.float64)
        labels = labels.reshape(-1)
        idx = torch.clamp((prob * self.bins).long(), 0, self.bins - 1)
        self.pos += torch.bincount(idx[labels == 1], minlength=self.bins).to(torch.float64)
        self.neg += torch.bincount(idx[labels == 0], minlength=self.bins).to(torch.float64)

    def all_reduce(self) -> None:
        """Sum the histograms over all ranks (no-op without torch.distributed)."""
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.all_reduce(self.pos)
            torch.distributed.all_reduce(self.neg)

    def _counts_above(self) -> tuple[np.ndarray, np.ndarray]:
        """TP and FP when predicting positive for bins >= b, for every b (index b = threshold b / bins)."""
        tp = np.cumsum(self.pos.numpy()[::-1])[::-1]
        fp = np.cumsum(self.neg.numpy()[::-1])[::-1]
        return tp, fp

    def at(self, threshold: float) -> ConfusionMetrics:
        """Confusion at ``threshold`` (a point is positive when prob >= the bin edge at or above it)."""
        b = int(np.clip(np.ceil(threshold * self.bins - 1e-9), 0, self.bins))
        tp_all, fp_all = self._counts_above()
        tp = float(tp_all[b]) if b < self.bins else 0.0
        fp = float(fp_all[b]) if b < self.bins else 0.0
        p, n = float(self.pos.sum()), float(self.neg.sum())
        return metrics_from_confusion(tp, fp, n - fp, p - tp, b / self.bins)

    def best_f1(self) -> ConfusionMetrics:
        """The confusion at the F1-optimal threshold of the pooled PR curve."""
        tp, fp = self._counts_above()
        p = float(self.pos.sum())
        f1 = 2 * tp / np.maximum(1.0, 2 * tp + fp + (p - tp))
        b = int(np.argmax(f1))
        return self.at(b / self.bins)

    def average_precision(self) -> float:
        """AUC-PR as average precision: sum over thresholds of (R_k - R_{k-1}) P_k."""
        tp, fp = self._counts_above()
        p = float(self.pos.sum())
        if p == 0:
            return 0.0
        precision = tp / np.maximum(1.0, tp + fp)
        recall = tp / p
        # thresholds from high to low: recall increases
        r = recall[::-1]
        pr = precision[::-1]
        dr = np.diff(np.concatenate([[0.0], r]))
        return float(np.sum(dr * pr))

    def pr_curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(precision, recall, threshold) per bin edge with any prediction above it, thresholds descending."""
        tp, fp = self._counts_above()
        p = float(self.pos.sum())
        thresholds = np.arange(self.bins) / self.bins
        some = (tp + fp) > 0  # above the highest score precision is undefined, not 0
        precision = tp[some] / (tp[some] + fp[some])
        return precision[::-1], (tp[some] / max(1.0, p))[::-1], thresholds[some][::-1]
