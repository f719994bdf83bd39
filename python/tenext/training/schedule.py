"""Learning-rate schedule: optional linear warm-up, then cosine warm restarts (T_mult 1, eta_min 0).

Stepped every iteration with the fractional epoch ``epoch + i / iters_per_epoch``, as released. A
pure function of that position, so resuming needs nothing but the position itself.
"""

from __future__ import annotations

import math

import torch

__all__ = ["WarmRestarts"]


class WarmRestarts:
    """Sets ``lr = base_lr * factor(epoch_float)`` on every param group.

    Args:
        optimizer: the optimizer whose groups' ``initial_lr`` are the base rates.
        t0_epochs: length of each cosine cycle, in epochs.
        warmup_epochs: linear warm-up length (0 = none).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, t0_epochs: float, warmup_epochs: float = 0.0) -> None:
        self.optimizer = optimizer
        self.t0 = float(t0_epochs)
        self.warmup = float(warmup_epochs)
        for g in optimizer.param_groups:
            g.setdefault("initial_lr", g["lr"])
        self.position = 0.0
        self.step(0.0)

    def factor(self, epoch: float) -> float:
        """The multiplier of the base rate at fractional epoch ``epoch``."""
        if self.warmup > 0 and epoch < self.warmup:
            return epoch / self.warmup
        e = (epoch - self.warmup) % self.t0
        return 0.5 * (1.0 + math.cos(math.pi * e / self.t0))

    def step(self, epoch: float) -> None:
        """Move to fractional epoch ``epoch``."""
        self.position = float(epoch)
        f = self.factor(self.position)
        for g in self.optimizer.param_groups:
            g["lr"] = g["initial_lr"] * f

    def state_dict(self) -> dict[str, float]:
        """Plain-number state for checkpoints."""
        return {"t0": self.t0, "warmup": self.warmup, "position": self.position}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Restore from `state_dict`."""
        self.t0, self.warmup = float(state["t0"]), float(state["warmup"])
        self.step(float(state["position"]))
