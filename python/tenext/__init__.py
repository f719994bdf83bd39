"""tenext: Rust-accelerated 3-D sparse convolutions on CPU PyTorch.

Users import this package; the compiled module ``tenext._core`` is private. Submodules load on
first use (PEP 562), so the parts that need no torch (``tenext.nav``, ``tenext.data.synthetic``,
the readers) import without it.

Examples
--------
>>> import numpy as np, tenext
>>> x = tenext.SparseTensor.from_points([np.random.rand(1000, 3).astype(np.float32) * 10], 0.2)
>>> y = tenext.nn.Conv3d(1, 8, 3)(x)
>>> y.feats.shape[1]
8
"""

from __future__ import annotations

import importlib
import os as _os
from typing import Any

from tenext import _core
from tenext._allocator import tune_allocator
from tenext.exceptions import TenextError

__all__ = ["SparseTensor", "TenextError", "__version__", "build_info", "cat", "get_num_threads", "nn", "ops",
           "set_num_threads", "tune_allocator"]

__version__ = "0.1.0"

_ATTRS = {"SparseTensor": "tenext.sparse.tensor", "cat": "tenext.sparse.tensor"}
_SUBMODULES = {"nn", "ops", "sparse", "models", "data", "infer", "nav", "viz", "training", "evaluate", "train"}
_threads_synced = False


def _sync_threads_with_torch() -> None:
    """The core's pool follows torch's thread count unless the user set it (TENEXT_NUM_THREADS also works)."""
    global _threads_synced
    if not _threads_synced:
        _threads_synced = True
        if "TENEXT_NUM_THREADS" not in _os.environ:
            import torch

            _core.set_num_threads(max(1, torch.get_num_threads()))


def __getattr__(name: str) -> Any:
    if name in _ATTRS:
        _sync_threads_with_torch()
        value = getattr(importlib.import_module(_ATTRS[name]), name)
    elif name in _SUBMODULES:
        if name not in ("nav", "data"):
            _sync_threads_with_torch()
        value = importlib.import_module(f"tenext.{name}")
    else:
        raise AttributeError(f"module 'tenext' has no attribute {name!r}")
    globals()[name] = value
    return value


def set_num_threads(n: int) -> None:
    """Set the number of threads of tenext's Rust core (1 = sequential). Torch's own pool is separate."""
    global _threads_synced
    if int(n) < 1:
        raise ValueError(f"the number of threads must be >= 1, got {n}")
    _threads_synced = True  # an explicit choice wins over the torch default
    _core.set_num_threads(int(n))


def get_num_threads() -> int:
    """The number of threads of tenext's Rust core."""
    return int(_core.get_num_threads())


def build_info() -> dict[str, object]:
    """How the core was built: profile (release / debug), the dispatched instruction set, threads."""
    return dict(_core.build_info())
