"""Loading MinkowskiEngine-layout weights.

MinkowskiEngine stores a convolution kernel as ``(K, C_in, C_out)`` like tenext, with the same
coordinates and offsets, but orders the K rows with **x fastest** (row ``ix + K*iy + K^2*iz``),
while tenext orders them z fastest (row ``(ix*K + iy)*K + iz``, the order of a dense weight's
``reshape``). `from_minkowski` permutes the rows of every kernel, so that a converted state dict
computes exactly what it computed under MinkowskiEngine.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

__all__ = ["from_minkowski", "minkowski_to_tenext_rows"]


def minkowski_to_tenext_rows(kernel_size: int) -> torch.Tensor:
    """Index ``p`` such that ``tenext_kernel = me_kernel[p]`` (for a cubic kernel of ``kernel_size``).

    Examples
    --------
    >>> minkowski_to_tenext_rows(2).tolist()
    [0, 4, 2, 6, 1, 5, 3, 7]
    """
    k = int(kernel_size)
    ix, iy, iz = torch.meshgrid(torch.arange(k), torch.arange(k), torch.arange(k), indexing="ij")
    return (ix + k * iy + k * k * iz).reshape(-1)


def _cube_root(n: int) -> int | None:
    k = round(n ** (1.0 / 3.0))
    return k if k**3 == n else None


def from_minkowski(state_dict: Mapping[str, torch.Tensor], *, kernel_name: str = "kernel") -> dict[str, torch.Tensor]:
    """Convert a MinkowskiEngine state dict to tenext's layout.

    Every tensor named ``kernel_name`` (the last component of its key; MinkowskiEngine names conv and
    transposed-conv kernels ``kernel``) is renamed to ``weight`` and has its K = k^3 rows permuted from x-fastest to
    z-fastest order; a 2-D ``(C_in, C_out)`` kernel (k = 1) gets a leading axis. Other entries pass
    through unchanged. Keys must otherwise already match the target model's module names.

    Parameters
    ----------
    state_dict
        MinkowskiEngine-layout tensors.
    kernel_name
        How kernel parameters are named.

    Returns
    -------
    dict
        A state dict for ``model.load_state_dict``.
    """
    out: dict[str, torch.Tensor] = {}
    for key, value in state_dict.items():
        if key.rsplit(".", 1)[-1] != kernel_name:
            out[key] = value
            continue
        kernel = value if value.dim() == 3 else value.unsqueeze(0)
        if kernel.dim() != 3:
            raise ValueError(f"{key}: expected a (K, C_in, C_out) kernel, got shape {tuple(value.shape)}")
        k = _cube_root(kernel.shape[0])
        if k is None:
            raise ValueError(f"{key}: {kernel.shape[0]} kernel rows is not a cube k^3 (only cubic kernels are supported)")
        new_key = key[: -len(kernel_name)] + "weight"
        out[new_key] = kernel[minkowski_to_tenext_rows(k)].contiguous()
    return out
