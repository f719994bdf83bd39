"""The core's thread pool: the setter, surviving fork (DataLoader workers), concurrent Python threads."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import queue
import select
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import tenext
from tenext import ops

TIMEOUT_S = 60


def _cloud(seed: int, n: int = 40_000) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = (rng.standard_normal((n, 3)) * np.array([15.0, 15.0, 1.0])).astype(np.float32)
    return p, rng.integers(0, 2, size=n).astype(np.int32)


def _work(seed: int) -> list[np.ndarray]:
    """Every Rust op on one cloud: voxelize, submanifold map, downsample, strided and transposed maps."""
    p, batch = _cloud(seed)
    coords, inverse = ops.voxelize(p, 0.2, batch=batch)
    km = ops.kernel_map(coords, coords, 3)
    coarse, cinv = ops.downsample(coords, 2)
    up = ops.kernel_map(coarse, coords, 2, transposed=True)
    return [coords, inverse, km.in_idx, km.out_idx, km.offset_ptr, coarse, cinv, up.in_idx, up.out_idx]


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _child(q: mp.Queue, seed: int, threads: int | None) -> None:
    if threads is not None:
        tenext.set_num_threads(threads)
    q.put((_digest(_work(seed)), tenext.get_num_threads()))


def test_set_get_num_threads_round_trip():
    for n in (1, 2, 3, 1):
        tenext.set_num_threads(n)
        assert tenext.get_num_threads() == n
        assert tenext.build_info()["num_threads"] == n
    with pytest.raises(ValueError):
        tenext.set_num_threads(0)
    assert tenext.get_num_threads() == 1


@pytest.mark.skipif(sys.platform == "win32", reason="fork needs a POSIX system")
@pytest.mark.parametrize("child_threads", [None, 1, 2])
def test_forked_child_matches_parent(child_threads):
    tenext.set_num_threads(2)
    expected = _digest(_work(1))  # the parent has used (and started) the pool
    _work(2)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=_child, args=(q, 1, child_threads))
    proc.start()
    try:
        digest, n = q.get(timeout=TIMEOUT_S)
    except queue.Empty:
        pytest.fail(f"forked child produced no result within {TIMEOUT_S} s (hang after fork?)")
    finally:
        proc.join(timeout=TIMEOUT_S)
        if proc.is_alive():
            proc.kill()
            proc.join()
            pytest.fail("forked child did not exit in time")
    assert proc.exitcode == 0
    assert digest == expected
    assert n >= 1 and (child_threads is None or n == child_threads)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="os.fork needs a POSIX system")
def test_os_fork_child_exits_cleanly():
    tenext.set_num_threads(2)
    expected = _digest(_work(3))
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never return into pytest
        code = 1
        try:
            os.close(r)
            os.write(w, _digest(_work(3)).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        ready, _, _ = select.select([f], [], [], TIMEOUT_S)
        if not ready:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail(f"os.fork child produced no result within {TIMEOUT_S} s")
        got = f.read().decode()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert got == expected
    # The parent's pool still works after the fork.
    assert _digest(_work(3)) == expected


def test_concurrent_python_threads_equal_single_call():
    tenext.set_num_threads(2)
    seeds = [10, 11, 12, 10, 11, 12, 10, 11]
    expected = {s: _digest(_work(s)) for s in set(seeds)}
    with ThreadPoolExecutor(max_workers=4) as ex:
        got = list(ex.map(lambda s: _digest(_work(s)), seeds))
    assert got == [expected[s] for s in seeds]


def test_concurrent_threads_while_resizing_pool():
    # Changing the thread count while other Python threads run core calls must not change results.
    expected = _digest(_work(20))

    def job(i: int) -> str:
        if i % 3 == 0:
            tenext.set_num_threads(1 + i % 2)
        return _digest(_work(20))

    with ThreadPoolExecutor(max_workers=3) as ex:
        assert set(ex.map(job, range(6))) == {expected}
