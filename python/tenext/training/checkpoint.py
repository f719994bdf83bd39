"""Atomic checkpoints that load with ``torch.load(weights_only=True)``.

Values are tensors, Python scalars, str, lists and dicts only (config as YAML text, threshold as a
float, RNG state as a ByteTensor), so no checkpoint ever needs the unsafe unpickler. Writes go to a
temporary file in the same folder, then `os.replace`, so a crash or a full disk leaves the previous
file intact.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint"]


class CheckpointError(ValueError):
    """A checkpoint is missing, truncated, corrupted or not a tenext checkpoint."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (temp file + rename).

    Raises `OSError` naming ``path`` when the write fails (full disk); the previous file stays as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        # Serialise in memory first: torch's zip writer turns a failed write (full disk) into an opaque
        # RuntimeError, whereas a plain write raises OSError with the errno.
        buf = io.BytesIO()
        torch.save(state, buf)
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a shipped or shared file should follow the umask
        os.replace(tmp, target)
    except OSError as e:  # a full disk or a file-size limit: name the checkpoint, keep the previous one
        Path(tmp).unlink(missing_ok=True)
        raise OSError(e.errno, f"cannot write checkpoint {target}: {e.strerror or e} (the previous file is intact)") from e
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def load_checkpoint(path: str | Path, *, required: tuple[str, ...] = ("model", "config")) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; raise `CheckpointError` naming the file otherwise."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint not found")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for a damaged file
        raise CheckpointError(f"{p}: corrupted or not a tenext checkpoint ({type(e).__name__}: {e})".split("\n")[0]) from None
    if not isinstance(state, dict) or any(k not in state for k in required):
        raise CheckpointError(f"{p}: not a tenext checkpoint (missing {', '.join(k for k in required if k not in state)})")
    return state
