"""Atomic file output: write to a hidden temporary name in the target folder, then rename.

A crash, a full disk or an exception mid-write leaves either the previous file or nothing, never a
half-written file under the final name.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path"]


@contextmanager
def atomic_path(target: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it to ``target``, else delete it.

    ``suffix`` keeps writers that pick a format from the extension (matplotlib, numpy) happy. An
    `OSError` while writing (a full disk, a file-size limit) is re-raised naming ``target`` rather
    than the hidden temporary name, so the user learns which output could not be written.
    """
    dst = Path(target)
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        try:
            yield tmp
        except OSError as e:
            raise OSError(e.errno, f"cannot write {dst}: {e.strerror or e}") from e
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
