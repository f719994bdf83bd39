"""`tenext.tune_allocator`: freed blocks stay in the process (glibc), the heap asks for huge pages, and the opt-outs work."""

from __future__ import annotations

import subprocess
import sys

import pytest

# A child allocates and frees a 20 MB block and reports how much of it the process still holds.
_CHILD = """
import sys, numpy as np, tenext
tuned = tenext.tune_allocator() if sys.argv[1] == "tune" else False
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
# whether some part of the heap may use transparent huge pages (marked MADV_HUGEPAGE), checked
# before numpy allocates: numpy marks its own large arrays
heap, eligible = False, False
with open("/proc/self/smaps") as f:
    for line in f:
        if "-" in line.split()[0] and len(line.split()) >= 5:
            heap = line.rstrip().endswith("[heap]")
        elif heap and line.startswith("THPeligible:") and line.split()[1] == "1":
            eligible = True
before = rss_mb()
a = np.ones(5_000_000, np.float32)   # 20 MB, touched
del a
print(tuned, rss_mb() - before, eligible)
"""


def _run(mode: str, env_value: str | None = None, huge: str | None = None) -> tuple[bool, float, bool]:
    import os

    env = dict(os.environ)
    env.pop("TENEXT_TUNE_ALLOCATOR", None)
    env.pop("TENEXT_HUGE_PAGES", None)
    if env_value is not None:
        env["TENEXT_TUNE_ALLOCATOR"] = env_value
    if huge is not None:
        env["TENEXT_HUGE_PAGES"] = huge
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, env=env, check=True, timeout=60)
    tuned, kept, eligible = out.stdout.split()
    return tuned == "True", float(kept), eligible == "True"


def _thp_madvise() -> bool:
    from tenext._allocator import _thp_mode

    return _thp_mode() == "madvise"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_tuned_allocator_keeps_freed_blocks_and_default_returns_them() -> None:
    tuned, kept, _ = _run("tune")
    assert tuned
    assert kept > 15, f"tuned: only {kept:.1f} MB of a freed 20 MB block stayed in the process"
    tuned, kept, _ = _run("default")
    assert not tuned
    assert kept < 5, f"default glibc should unmap a freed 20 MB block, {kept:.1f} MB stayed"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_environment_turns_the_tuning_off() -> None:
    tuned, kept, eligible = _run("tune", env_value="0")
    assert not tuned and kept < 5 and not eligible


@pytest.mark.skipif(not sys.platform.startswith("linux") or not _thp_madvise(), reason="transparent huge pages in madvise mode")
def test_tuning_marks_the_heap_for_huge_pages_unless_turned_off() -> None:
    assert _run("tune")[2], "no heap range is THP-eligible after tune_allocator()"
    assert not _run("default")[2]
    tuned, kept, eligible = _run("tune", huge="0")
    assert tuned and kept > 15 and not eligible
