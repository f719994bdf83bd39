"""A dependency-free one-line progress bar on stderr with a rate, redrawn at most twice a second."""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar"]


class ProgressBar:
    """``label [#####     ] 12/50 3.21 scans/s``; silent when disabled or when there is one item."""

    def __init__(self, total: int, label: str = "", unit: str = "scans", enabled: bool = True) -> None:
        self.total, self.label, self.unit = total, label, unit
        self.enabled = enabled and total > 1
        self.done = 0
        self.t0 = self.last = time.perf_counter()

    def advance(self, n: int = 1, note: str = "") -> None:
        """Count ``n`` more items done and redraw when due (always at the end)."""
        self.done += n
        now = time.perf_counter()
        if self.enabled and (now - self.last > 0.5 or self.done >= self.total):
            rate = self.done / max(1e-9, now - self.t0)
            bar = "#" * int(24 * self.done / max(1, self.total))
            sys.stderr.write(f"\r{self.label}[{bar:<24}] {self.done}/{self.total} {rate:.2f} {self.unit}/s {note[:40]:<40}")
            sys.stderr.flush()
            self.last = now

    @property
    def rate(self) -> float:
        """Items per second so far."""
        return self.done / max(1e-9, time.perf_counter() - self.t0)

    def close(self) -> None:
        """End the bar's line."""
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
