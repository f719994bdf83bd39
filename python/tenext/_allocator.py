"""Keep freed memory inside the process instead of handing it back to the OS after every tensor.

glibc's malloc serves every block above a (dynamic) threshold with its own ``mmap`` and unmaps it
on ``free``; it also trims the heap top once more than a threshold is free. A forward pass
allocates and frees feature matrices of 1-20 MB dozens of times, so every one of them is
page-faulted in again, and every unmap of memory the pool's threads touched costs a TLB-shootdown
interrupt to the other cores. On the 2-core development VM that was a fifth of `predict()`'s time
(kernel time 22% -> 5% of samples with the settings below).

`tune_allocator` raises the mmap threshold to glibc's maximum (32 MiB) and the trim threshold to
1 GiB, so freed blocks are reused from the heap. The price is that the process keeps its peak heap
(a few hundred MB for a LiDAR scan). The command-line tools call it at start-up
(``TENEXT_TUNE_ALLOCATOR=0`` turns that off); library users may call it themselves.
"""

from __future__ import annotations

import os
import sys

__all__ = ["tune_allocator"]

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
_SETTINGS = ((_M_MMAP_THRESHOLD, 32 << 20), (_M_TRIM_THRESHOLD, 1 << 30), (_M_TOP_PAD, 64 << 20))


def tune_allocator() -> bool:
    """Apply the settings above to glibc's malloc; return whether they were applied.

    ``False`` (and nothing changed) on other platforms or C libraries, or when the environment
    variable ``TENEXT_TUNE_ALLOCATOR`` is ``0``.
    """
    if os.environ.get("TENEXT_TUNE_ALLOCATOR", "1").strip() == "0" or not sys.platform.startswith("linux"):
        return False
    import ctypes  # here, not at `import tenext`: only the processes that tune pay for it

    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018  (glibc only: musl's mallopt is a no-op)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in _SETTINGS)
