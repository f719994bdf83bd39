"""Training: config, schedule, metrics, checkpoints and the loop behind ``python -m tenext.train``."""

from __future__ import annotations

from tenext.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tenext.training.config import ConfigError, TrainConfig, load_config
from tenext.training.loop import TrainResult, train
from tenext.training.metrics import ConfusionMetrics, ScoreHistogram
from tenext.training.schedule import WarmRestarts

__all__ = ["CheckpointError", "ConfigError", "ConfusionMetrics", "ScoreHistogram", "TrainConfig", "TrainResult",
           "WarmRestarts", "load_checkpoint", "load_config", "save_checkpoint", "train"]
