"""Least-squares rigid transform between corresponding 3-D points (Kabsch / Umeyama without scale).

In MV6D ``src`` are the model keypoints (+ centre) in the object frame and ``dst`` the predicted
keypoints in the reference frame, so the fitted ``(R, t)`` is ``(R_ref_obj, t_ref_obj)``:
``dst_i ~ R src_i + t`` with column vectors (see ``mv6d/conventions.md``).

References: W. Kabsch, Acta Cryst. A32 (1976); S. Umeyama, IEEE TPAMI 13(4) (1991).
"""

from __future__ import annotations

import numpy as np

DEFAULT_RANK_RTOL = 1e-6
"""Relative tolerance of the degeneracy checks (see :func:`fit_rigid_transform`)."""


def _check_spread(centred: np.ndarray, magnitude: np.ndarray, rank_rtol: float, name: str) -> None:
    """Raise unless the weighted, centred points ``(..., N, 3)`` span at least a plane.

    ``magnitude`` ``(...)`` is the largest absolute coordinate, which sets the scale below which a
    spread counts as zero (all points coincide up to rounding).
    """
    sv = np.linalg.svd(centred, compute_uv=False)  # (..., 3), descending
    coincident = sv[..., 0] <= rank_rtol * magnitude
    collinear = sv[..., 1] <= rank_rtol * sv[..., 0]
    if coincident.any():
        raise ValueError(
            f"{name} points all coincide (no spread); a pose needs >= 3 non-collinear points"
        )
    if collinear.any():
        raise ValueError(
            f"{name} points are collinear (second singular value {sv[..., 1].min():.3g} <= "
            f"{rank_rtol:g} x the first); a pose needs >= 3 non-collinear points"
        )


def fit_rigid_transform(
    src: np.ndarray,
    dst: np.ndarray,
    weights: np.ndarray | None = None,
    rank_rtol: float = DEFAULT_RANK_RTOL,
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation minimising ``sum_i w_i |dst_i - (R src_i + t)|^2``, ``R`` in SO(3).

    Weighted Kabsch/Umeyama without scale: with weighted means ``mu_src``, ``mu_dst`` and the
    cross-covariance ``S = sum_i w_i (dst_i - mu_dst)(src_i - mu_src)^T = U diag(s) V^T``,
    ``R = U diag(1, 1, d) V^T`` with ``d = sign(det(U V^T))`` (the reflection guard: the best proper
    rotation even for mirrored or planar data) and ``t = mu_dst - R mu_src``.

    Args:
        src: ``(..., N, 3)`` points in the source frame (object frame), metres.
        dst: ``(..., N, 3)`` corresponding points in the target frame (reference frame), metres.
        weights: ``(..., N)`` non-negative weights; None means all 1. Their scale does not matter.
        rank_rtol: Relative tolerance of the degeneracy checks: the weighted, centred ``src`` and
            ``dst`` must each span a plane (second singular value > ``rank_rtol`` x the first, first
            > ``rank_rtol`` x the largest coordinate), and so must their cross-covariance.

    Returns:
        ``R`` ``(..., 3, 3)`` and ``t`` ``(..., 3)``, float64, such that ``dst ~ R src + t``
        (``R_ref_obj``, ``t_ref_obj`` in MV6D).

    Raises:
        ValueError: On wrong shapes, ``N < 3``, non-finite values, negative weights, fewer than 3
            positive weights, or degenerate (coincident / collinear) correspondences, so that no
            meaningless pose is ever returned silently.
    """
    src_arr = np.asarray(src, dtype=np.float64)
    dst_arr = np.asarray(dst, dtype=np.float64)
    if src_arr.ndim < 2 or src_arr.shape[-1] != 3:
        raise ValueError(f"src must have shape (..., N, 3), got {src_arr.shape}")
    if dst_arr.shape != src_arr.shape:
        raise ValueError(f"dst must have the shape of src {src_arr.shape}, got {dst_arr.shape}")
    if src_arr.shape[-2] < 3:
        raise ValueError(f"need at least 3 correspondences, got N = {src_arr.shape[-2]}")
    if not (np.isfinite(src_arr).all() and np.isfinite(dst_arr).all()):
        raise ValueError("src and dst must be finite, got NaN or inf")
    if not (isinstance(rank_rtol, (int, float)) and 0 < rank_rtol < 1):
        raise ValueError(f"rank_rtol must be a number in (0, 1), got {rank_rtol!r}")
    if weights is None:
        w = np.ones(src_arr.shape[:-1])
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != src_arr.shape[:-1]:
            raise ValueError(
                f"weights must have shape {src_arr.shape[:-1]} (src without the last axis), "
                f"got {w.shape}"
            )
        if not np.isfinite(w).all():
            raise ValueError("weights must be finite, got NaN or inf")
        if (w < 0).any():
            raise ValueError(f"weights must be >= 0, got a minimum of {w.min():g}")
        if ((w > 0).sum(axis=-1) < 3).any():
            raise ValueError("need at least 3 positive weights per point set")
    w = w / w.sum(axis=-1, keepdims=True)

    mu_src = np.einsum("...n,...ni->...i", w, src_arr)
    mu_dst = np.einsum("...n,...ni->...i", w, dst_arr)
    src_c = src_arr - mu_src[..., None, :]
    dst_c = dst_arr - mu_dst[..., None, :]
    sqrt_w = np.sqrt(w)[..., None]
    _check_spread(sqrt_w * src_c, np.abs(src_arr).max(axis=(-2, -1)), rank_rtol, "src")
    _check_spread(sqrt_w * dst_c, np.abs(dst_arr).max(axis=(-2, -1)), rank_rtol, "dst")

    cov = np.einsum("...n,...ni,...nj->...ij", w, dst_c, src_c)
    u, s, vt = np.linalg.svd(cov)
    if (s[..., 1] <= rank_rtol * s[..., 0]).any():
        raise ValueError(
            "src and dst correspondences do not determine a rotation "
            "(their cross-covariance has rank < 2)"
        )
    d = np.where(np.linalg.det(u @ vt) < 0, -1.0, 1.0)
    u[..., :, 2] *= d[..., None]
    rot = u @ vt
    trans = mu_dst - np.einsum("...ij,...j->...i", rot, mu_src)
    return rot, trans
