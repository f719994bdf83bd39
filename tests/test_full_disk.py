"""A disk that fills up mid-write leaves the previous outputs and checkpoints intact.

The disk is made "full" for a child process with ``RLIMIT_FSIZE``: the kernel then fails any write
past the limit (EFBIG once ``SIGXFSZ`` is ignored), exactly where a full disk fails with ENOSPC, and
that needs no root and no tmpfs mount. Each test first writes good files without the limit, then
reruns with new content under the limit and checks that the old bytes are still there, that no
temporary file is left behind, and that the error names the file that could not be written.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE semantics are Linux's"),
              pytest.mark.timeout(240)]

LIMIT = 150_000  # bytes: the 120k-point .npy (480 kB) and checkpoints (MBs) cannot fit; .pyc caches may fail silently


def _limited() -> None:  # runs in the child between fork and exec
    import resource
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _run(args: list[str], cwd: Path, limit: bool) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=200,
                          preexec_fn=_limited if limit else None)


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def _write_scan(path: Path, seed: int) -> None:
    from tenext.data.synthetic import generate_scan

    pts, _ = generate_scan(seed)
    pts.astype("<f4").tofile(path)


def test_infer_outputs_survive_a_full_disk(tmp_path: Path) -> None:
    scan, out = tmp_path / "cloud.bin", tmp_path / "out"
    _write_scan(scan, 5)
    first = _run(["-m", "tenext.infer", str(scan), "--out", str(out), "--no-viz", "--quiet"], tmp_path, limit=False)
    assert first.returncode == 0, first.stderr
    before = _digests(out)
    assert {"cloud.npy", "cloud.label", "summary.json"} <= set(before)
    assert os.path.getsize(out / "cloud.npy") > LIMIT

    _write_scan(scan, 6)  # a different scan under the same name: new outputs would differ
    second = _run(["-m", "tenext.infer", str(scan), "--out", str(out), "--no-viz", "--quiet"], tmp_path, limit=True)
    assert second.returncode != 0
    errors = [line for line in second.stderr.splitlines() if "error:" in line]
    assert errors and "cannot write" in errors[0] and "cloud.npy" in errors[0], second.stderr
    assert "Traceback" not in second.stderr
    assert _digests(out) == before  # every previous file, byte for byte; nothing new, no temp files
    np.load(out / "cloud.npy")  # and it still loads


def test_checkpoint_survives_a_full_disk(tmp_path: Path) -> None:
    script = (
        "import sys, torch\n"
        "from tenext.training import save_checkpoint\n"
        "n = int(sys.argv[1])\n"
        "try:\n"
        "    save_checkpoint({'model': {'w': torch.full((n,), float(n))}, 'config': 'x: 1'}, 'ck/last.pt')\n"
        "except OSError as e:\n"
        "    print(e, file=sys.stderr); raise SystemExit(1)\n"
    )
    first = _run(["-c", script, "100000"], tmp_path, limit=False)
    assert first.returncode == 0, first.stderr
    before = _digests(tmp_path / "ck")
    second = _run(["-c", script, "200000"], tmp_path, limit=True)
    assert second.returncode == 1
    assert "cannot write checkpoint" in second.stderr and "last.pt" in second.stderr, second.stderr
    assert _digests(tmp_path / "ck") == before

    from tenext.training import load_checkpoint

    state = load_checkpoint(tmp_path / "ck" / "last.pt")
    assert state["model"]["w"].shape == (100000,) and float(state["model"]["w"][0]) == 100000.0
