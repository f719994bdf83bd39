"""Shared fixtures: seeded random generators, coordinate sets, thread-state hygiene, the real-scan folder."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import tenext
import torch

SHARED_ROOT = Path(__file__).resolve().parents[1].parent / "shared"
"""``../shared`` relative to the repository root."""

SEED = 20241214


def random_coords(
    rng: np.random.Generator,
    n_per_batch: int,
    *,
    batches: int = 1,
    extent: int = 6,
    tensor_stride: int = 1,
    shuffle: bool = True,
) -> np.ndarray:
    """Unique int32 ``(M, 4)`` rows ``[b, x, y, z]``, x/y/z in ``[-extent, extent) * tensor_stride``.

    Rows are shuffled (not in key order) unless ``shuffle`` is false. Negative coordinates are
    included by construction.
    """
    side = 2 * extent
    rows = []
    for b in range(batches):
        n = min(n_per_batch, side**3)
        flat = rng.choice(side**3, size=n, replace=False)
        xyz = np.stack(np.unravel_index(flat, (side, side, side)), axis=1) - extent
        rows.append(np.concatenate([np.full((n, 1), b), xyz * tensor_stride], axis=1))
    out = np.concatenate(rows, axis=0).astype(np.int32) if rows else np.zeros((0, 4), np.int32)
    if shuffle:
        out = out[rng.permutation(out.shape[0])]
    return np.ascontiguousarray(out)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed numpy generator (fresh per test, so tests do not depend on order)."""
    return np.random.default_rng(SEED)


@pytest.fixture(scope="session")
def make_coords() -> Callable[..., np.ndarray]:
    """Factory ``make_coords(seed, n_per_batch, batches=1, extent=6, tensor_stride=1, shuffle=True)``."""

    def make(seed: int, n_per_batch: int, **kw: object) -> np.ndarray:
        return random_coords(np.random.default_rng(seed), n_per_batch, **kw)  # type: ignore[arg-type]

    return make


@pytest.fixture(autouse=True)
def _restore_threads() -> Iterator[None]:
    """Every test leaves tenext's and torch's thread counts as it found them."""
    n_core, n_torch = tenext.get_num_threads(), torch.get_num_threads()
    yield
    tenext.set_num_threads(n_core)
    torch.set_num_threads(n_torch)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data/real``; skipped when absent unless ``TENEXT_REQUIRE_SHARED=1`` (then it fails)."""
    path = SHARED_ROOT / "data" / "real"
    if not path.is_dir():
        msg = f"shared real-scan data not found at {path}"
        if os.environ.get("TENEXT_REQUIRE_SHARED") == "1":
            pytest.fail(msg + " (TENEXT_REQUIRE_SHARED=1)")
        pytest.skip(msg)
    return path
