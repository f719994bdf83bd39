"""`tenext.tune_allocator`: freed blocks stay in the process (glibc), and the opt-out works."""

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
before = rss_mb()
a = np.ones(5_000_000, np.float32)   # 20 MB, touched
del a
print(tuned, rss_mb() - before)
"""


def _run(mode: str, env_value: str | None = None) -> tuple[bool, float]:
    import os

    env = dict(os.environ)
    env.pop("TENEXT_TUNE_ALLOCATOR", None)
    if env_value is not None:
        env["TENEXT_TUNE_ALLOCATOR"] = env_value
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, env=env, check=True, timeout=60)
    tuned, kept = out.stdout.split()
    return tuned == "True", float(kept)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_tuned_allocator_keeps_freed_blocks_and_default_returns_them() -> None:
    tuned, kept = _run("tune")
    assert tuned
    assert kept > 15, f"tuned: only {kept:.1f} MB of a freed 20 MB block stayed in the process"
    tuned, kept = _run("default")
    assert not tuned
    assert kept < 5, f"default glibc should unmap a freed 20 MB block, {kept:.1f} MB stayed"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_environment_turns_the_tuning_off() -> None:
    tuned, kept = _run("tune", env_value="0")
    assert not tuned and kept < 5
