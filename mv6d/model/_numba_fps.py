"""The numba farthest-point-sampling loop of :mod:`mv6d.model.cpu_kernels` (importing this
module imports numba; the functions are module-level so that numba's cache finds them again)."""

from __future__ import annotations

import llvmlite.ir
import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

_F32 = llvmlite.ir.FloatType()


@intrinsic
def fma32(typingctx, a, b, c):  # noqa: ANN001, ANN201, ARG001
    """``a * b + c`` rounded once (LLVM's fma intrinsic), float32."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202, ARG001
        fn = builder.module.declare_intrinsic("llvm.fma", [_F32], llvmlite.ir.FunctionType(_F32, [_F32] * 3))
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def fps(planes: np.ndarray, starts: np.ndarray, npoint: int) -> np.ndarray:
    """See :func:`mv6d.model.cpu_kernels.farthest_point_sample_numba`."""
    B, _, N = planes.shape
    picks = np.empty((B, npoint), dtype=np.int64)
    min_d2 = np.empty(N, dtype=np.float32)
    for b in range(B):
        x, y, z = planes[b, 0], planes[b, 1], planes[b, 2]
        min_d2[:] = np.inf
        farthest = starts[b]
        for i in range(npoint):
            picks[b, i] = farthest
            cx, cy, cz = x[farthest], y[farthest], z[farthest]
            for j in range(N):  # vectorised by LLVM
                dx = cx - x[j]
                dy = cy - y[j]
                dz = cz - z[j]
                d2 = fma32(dz, dz, fma32(dy, dy, dx * dx))
                if d2 < min_d2[j]:
                    min_d2[j] = d2
            best = min_d2[0]
            farthest = 0
            for j in range(1, N):  # the first maximum, as torch's and numpy's argmax
                if min_d2[j] > best:
                    best = min_d2[j]
                    farthest = j
    return picks
