"""The core next to torch: forked DataLoader workers and torch at one thread while rayon runs two.

Issue 6 asks that the Rust core give the same results from forked DataLoader workers as from a single
call, and that ``torch.set_num_threads(1)`` together with the core's own rayon threads never deadlocks.
A deadlock here would show as a pytest-timeout failure, not a hang of the suite.
"""

from __future__ import annotations

import hashlib
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import tenext
import torch
from tenext import ops

pytestmark = pytest.mark.timeout(180)


def _cloud(seed: int, n: int = 30_000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((n, 3)) * np.array([12.0, 12.0, 1.0])).astype(np.float32)


def _digest_of_core_work(seed: int) -> str:
    """voxelize, a submanifold k=3 map, a downsample and the transposed map back, hashed."""
    cloud = _cloud(seed)
    coords, inverse = ops.voxelize(cloud, 0.2, batch=np.zeros(len(cloud), dtype=np.int32))
    km = ops.kernel_map(coords, coords, 3)
    coarse, cinv = ops.downsample(coords, 2)
    up = ops.kernel_map(coarse, coords, 2, transposed=True)
    h = hashlib.sha256()
    for a in (coords, inverse, km.in_idx, km.out_idx, km.offset_ptr, coarse, cinv, up.in_idx, up.out_idx):
        h.update(a.tobytes())
    return h.hexdigest()


class _CoreDataset(torch.utils.data.Dataset):
    """Each item runs the core in the worker process and returns the digest plus a torch-side sum."""

    def __init__(self, seeds: list[int]) -> None:
        self.seeds = seeds

    def __len__(self) -> int:
        return len(self.seeds)

    def __getitem__(self, i: int) -> tuple[str, int]:
        return _digest_of_core_work(self.seeds[i]), tenext.get_num_threads()


@pytest.mark.skipif(sys.platform == "win32", reason="fork needs a POSIX system")
@pytest.mark.parametrize("torch_threads", [1, 2])
def test_forked_dataloader_workers_match_single_calls(torch_threads: int) -> None:
    torch.set_num_threads(torch_threads)
    tenext.set_num_threads(2)
    seeds = [3, 4, 5, 6, 3, 4]
    expected = [_digest_of_core_work(s) for s in seeds]  # the parent's pool is started before the fork
    loader = torch.utils.data.DataLoader(_CoreDataset(seeds), batch_size=None, num_workers=2,
                                         multiprocessing_context="fork", timeout=120)
    got = list(loader)
    assert [d for d, _ in got] == expected
    assert all(n >= 1 for _, n in got)


def _forward_backward(model: torch.nn.Module, x: tenext.SparseTensor) -> tuple[bytes, bytes]:
    out = model(x)
    loss = out.feats.square().sum()
    grads = torch.autograd.grad(loss, [p for p in model.parameters()])
    return out.feats.detach().numpy().tobytes(), torch.cat([g.reshape(-1) for g in grads]).numpy().tobytes()


def _small_net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(
        tenext.nn.Conv3d(1, 8, 3), tenext.nn.ReLU(), tenext.nn.Conv3d(8, 8, 2, stride=2),
        tenext.nn.GELU(), tenext.nn.ConvTranspose3d(8, 4, 2, stride=2),
    )


def test_torch_one_thread_with_rayon_threads_from_several_python_threads() -> None:
    """Several Python threads run forward+backward at once with torch at 1 thread and rayon at 2."""
    torch.set_num_threads(1)
    tenext.set_num_threads(2)
    model = _small_net()

    def job(seed: int) -> tuple[bytes, bytes]:
        x = tenext.SparseTensor.from_points([_cloud(seed, 8_000)[:, :3]], voxel_size=0.3)
        return _forward_backward(model, x)

    seeds = [1, 2, 1, 2, 1, 2]
    expected = {s: job(s) for s in (1, 2)}
    with ThreadPoolExecutor(max_workers=3) as ex:
        got = list(ex.map(job, seeds))
    assert got == [expected[s] for s in seeds]
    torch.set_num_threads(2)
