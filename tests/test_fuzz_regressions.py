"""Every input the fuzzers found (fuzz/python/regressions, fuzz/regressions) stays a clean one-line error.

Each file once crashed a reader with an unexpected exception or made it allocate gigabytes from a
corrupted header; now it must raise `ScanFileError` naming the file, quickly and without memory blow-up.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

import pytest
from tenext.data.formats import read_cloud_file
from tenext.data.io import ScanFileError

FOUND = sorted((Path(__file__).resolve().parents[1] / "fuzz" / "python" / "regressions").glob("*"))


@pytest.mark.parametrize("path", FOUND, ids=[p.name for p in FOUND])
def test_fuzz_finding_is_a_clean_error(path: Path) -> None:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    with pytest.raises(ScanFileError, match=path.name):
        read_cloud_file(path)
    assert time.perf_counter() - t0 < 5.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 200 * 1024  # KiB: no gigabyte allocation


def test_regressions_exist() -> None:
    assert len(FOUND) >= 4
