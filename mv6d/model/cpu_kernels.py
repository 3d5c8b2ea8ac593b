"""Compiled CPU loops for the PointNet++ index ops (numba), where torch offers no vectorised form.

Farthest point sampling is sequential: every pick depends on the distances the previous ones
left. In torch each pick costs half a dozen calls of a few microseconds, however small the
cloud; here the whole loop is one compiled function (numba compiles it on first use and caches
the machine code beside this file).

Same bits as the torch path: the squared distance is computed as torch's CPU kernels compute
``_square_distance`` (``dx * dx``, then two fused multiply-adds, ``fma(dy, dy, .)`` and
``fma(dz, dz, .)``, as the AVX2 and AVX-512 kernels of ``addcmul_`` do), so the picks are the
indices of the torch loop (``tests/test_pointnet2.py`` compares them). Where that does not hold
(:func:`available` checks it once per process) or numba is missing, the torch loop is used.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["available", "farthest_point_sample_numba"]


@functools.cache
def available() -> bool:
    """Whether the compiled loop can stand in for the torch one here: numba is installed and, on
    a test cloud, it picks exactly the torch loop's points (torch's CPU kernels fuse the
    multiply-adds on AVX2 and AVX-512 machines; a CPU whose kernels round otherwise keeps the
    torch loop). Checked once per process (a few milliseconds, plus compiling on first use)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    import torch

    from mv6d.model.pointnet2 import _farthest_point_sample_torch

    xyz = torch.rand(2, 1000, 3, generator=torch.Generator().manual_seed(0)) - 0.5
    starts = torch.tensor([0, 999])
    expected = _farthest_point_sample_torch(xyz, 200, starts).numpy()
    planes = xyz.transpose(1, 2).contiguous().numpy()
    return bool(np.array_equal(farthest_point_sample_numba(planes, starts.numpy(), 200), expected))


def farthest_point_sample_numba(planes: np.ndarray, starts: np.ndarray, npoint: int) -> np.ndarray:
    """Farthest point sampling of ``B`` clouds from given first points (needs :func:`available`).

    Args:
        planes: ``(B, 3, N)`` float32 coordinate planes, finite.
        starts: ``(B,)`` int64 first point of each cloud.
        npoint: points to choose, ``1 <= npoint <= N``.

    Returns:
        ``(B, npoint)`` int64 indices in selection order (ties to the lowest index).
    """
    from mv6d.model._numba_fps import fps

    return fps(np.ascontiguousarray(planes, dtype=np.float32), np.ascontiguousarray(starts, dtype=np.int64), int(npoint))
