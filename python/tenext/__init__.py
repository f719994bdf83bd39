"""tenext: Rust-accelerated 3-D sparse convolutions on CPU PyTorch.

Users import this package; the compiled module ``tenext._core`` is private.

Examples
--------
>>> import numpy as np, tenext
>>> x = tenext.SparseTensor.from_points([np.random.rand(1000, 3).astype(np.float32) * 10], 0.2)
>>> y = tenext.nn.Conv3d(1, 8, 3)(x)
>>> y.feats.shape[1]
8
"""

from __future__ import annotations

import torch as _torch

from tenext import _core, nn, ops
from tenext.exceptions import TenextError
from tenext.sparse.tensor import SparseTensor, cat

__all__ = ["SparseTensor", "TenextError", "__version__", "build_info", "cat", "get_num_threads", "nn", "ops",
           "set_num_threads"]

__version__ = "0.1.0"


def set_num_threads(n: int) -> None:
    """Set the number of threads of tenext's Rust core (1 = sequential). Torch's own pool is separate."""
    if int(n) < 1:
        raise ValueError(f"the number of threads must be >= 1, got {n}")
    _core.set_num_threads(int(n))


def get_num_threads() -> int:
    """The number of threads of tenext's Rust core."""
    return int(_core.get_num_threads())


def build_info() -> dict[str, object]:
    """How the core was built: profile (release / debug), the dispatched instruction set, threads."""
    return dict(_core.build_info())


# The core's pool follows torch's thread count unless the user sets it (TENEXT_NUM_THREADS also works).
import os as _os  # noqa: E402

if "TENEXT_NUM_THREADS" not in _os.environ:
    _core.set_num_threads(max(1, _torch.get_num_threads()))
