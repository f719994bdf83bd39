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

It also asks for transparent huge pages on the heap where the kernel leaves them to ``madvise``
(the common default): feature matrices and kernel maps of 1-20 MB span thousands of 4 KiB pages
each, and the TLB misses of walking them cost 3-4 ms of a 70 ms forward on the development VM
(measured with glibc's own ``glibc.malloc.hugetlb=1`` tunable, which only works when set before
the process starts). Here the heap is first grown by 512 MB of address space (blocks malloc'd
and freed again: nothing is touched, so nothing becomes resident) and that range is marked
``MADV_HUGEPAGE``; pages the process touches there later come as 2 MiB pages. Growth beyond it gets
ordinary pages. ``TENEXT_HUGE_PAGES=0`` skips this step alone.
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
    tuned = all(mallopt(param, value) == 1 for param, value in _SETTINGS)
    if tuned and os.environ.get("TENEXT_HUGE_PAGES", "1").strip() != "0":
        _heap_huge_pages(libc)
    return tuned


_HUGE_PAGE = 2 << 20
_MADV_HUGEPAGE = 14
_HEAP_RESERVE_BLOCKS = 32  # x 16 MiB: below the 32 MiB mmap threshold, so they come from the heap


def _thp_mode() -> str:
    """The kernel's transparent-huge-page mode (``always``, ``madvise``, ``never``), or ``""``."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            text = f.read()
    except OSError:
        return ""
    return text[text.find("[") + 1:text.find("]")] if "[" in text else ""


def _heap_huge_pages(libc) -> bool:  # noqa: ANN001
    """Grow the heap by untouched address space and mark it ``MADV_HUGEPAGE`` (see the module docs)."""
    import ctypes

    if _thp_mode() != "madvise":
        return False  # "always": nothing to ask for; "never" / unknown: nothing to gain
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.restype, libc.free.argtypes = None, [ctypes.c_void_p]
    libc.madvise.restype, libc.madvise.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    blocks = [libc.malloc(16 << 20) for _ in range(_HEAP_RESERVE_BLOCKS)]
    for b in blocks:
        if b:
            libc.free(b)
    heap = None
    with open("/proc/self/maps") as f:
        for line in f:
            if line.rstrip().endswith("[heap]"):
                heap = tuple(int(v, 16) for v in line.split()[0].split("-"))
    if heap is None:
        return False
    lo = (heap[0] + _HUGE_PAGE - 1) & ~(_HUGE_PAGE - 1)
    return heap[1] > lo and libc.madvise(lo, heap[1] - lo, _MADV_HUGEPAGE) == 0
