"""A process-wide stopwatch for kernel-map and conv-plan construction.

Maps are built lazily inside a network's forward pass, so a caller that wants the split between
"building maps" and "multiplying" (``tenext.infer`` reports both) reads this before and after.
Not thread-safe by design: concurrent forwards add into the same total, which only blurs the split.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["map_build_seconds", "timed_map_build"]

_total = [0.0]


def map_build_seconds() -> float:
    """Seconds spent building kernel maps, downsampled sets and fused-conv plans since import."""
    return _total[0]


@contextmanager
def timed_map_build() -> Iterator[None]:
    """Add the wall time of the ``with`` body to `map_build_seconds` (not re-entrant: do not nest)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        _total[0] += time.perf_counter() - t0
