"""Rigid transforms (SE(3)), rotations and quaternions.

Conventions (see ``mv6d/conventions.md``): ``T_a_b`` is a ``(4, 4)`` homogeneous matrix that maps
the coordinates of a point in frame b to frame a, ``p_a = T_a_b @ p_b`` with column vectors.
Quaternions are wxyz (scalar first); this module is the only place that converts quaternions and
the only place that talks to scipy's xyzw ``Rotation``.

Every function accepts leading batch dimensions (``(..., 4, 4)``, ``(..., 3, 3)``, ``(..., 4)``)
and broadcasts them with numpy's rules. Translations are in metres, angles in radians.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

__all__ = [
    "validate_rotation",
    "validate_transform",
    "make_transform",
    "invert_transform",
    "compose",
    "transform_points",
    "rotate_vectors",
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "rotation_angle_rad",
    "perturb_transform",
]


def _check_trailing_shape(x: np.ndarray, trailing: tuple[int, ...], name: str) -> None:
    if x.ndim < len(trailing) or x.shape[x.ndim - len(trailing) :] != trailing:
        want = "(..., " + ", ".join(str(d) for d in trailing) + ")"
        raise ValueError(f"{name} must have shape {want}, got {x.shape}")


def _as_float_array(x: Any, trailing: tuple[int, ...], name: str) -> np.ndarray:
    """``x`` as a float64 array whose last dimensions are ``trailing``; ValueError otherwise."""
    arr = np.asarray(x)
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    _check_trailing_shape(arr, trailing, name)
    return arr.astype(np.float64, copy=False)


def _worst_index(err: np.ndarray) -> str:
    """Text naming the batch index of the largest entry of ``err`` (empty for unbatched)."""
    if err.ndim == 0:
        return ""
    index = tuple(int(i) for i in np.unravel_index(int(np.argmax(err)), err.shape))
    return f" at index {index}"


def validate_rotation(R: Any, name: str = "R", atol: float = 1e-5) -> np.ndarray:
    """Check that ``R`` holds proper rotation matrices and return it as float64.

    Args:
        R: ``(..., 3, 3)`` rotation matrices.
        name: the argument's name, used in error messages.
        atol: largest accepted entry of ``|R^T R - I|`` and of ``|det R - 1|``.

    Returns:
        ``R`` as a float64 array of shape ``(..., 3, 3)``.

    Raises:
        ValueError: wrong shape, non-finite entries, not orthonormal, or a reflection (det -1).
    """
    R = _as_float_array(R, (3, 3), name)
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be finite, got NaN or inf entries")
    if R.size == 0:
        return R
    ortho_err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    if ortho_err.max() > atol:
        raise ValueError(
            f"{name} is not orthonormal: |R^T R - I| = {ortho_err.max():.3g} "
            f"(atol {atol:g}){_worst_index(ortho_err)}"
        )
    det = np.linalg.det(R)
    det_err = np.abs(det - 1.0)
    if det_err.max() > atol:
        raise ValueError(
            f"{name} is not a proper rotation: det = {det.flat[int(np.argmax(det_err))]:.3g}, "
            f"expected +1 (a reflection?){_worst_index(det_err)}"
        )
    return R


def validate_transform(T: Any, name: str = "T", atol: float = 1e-5) -> np.ndarray:
    """Check that ``T`` holds rigid homogeneous transforms and return it as float64.

    Args:
        T: ``(..., 4, 4)`` homogeneous transforms ``[[R, t], [0, 0, 0, 1]]``, t in metres.
        name: the argument's name, used in error messages.
        atol: tolerance on the last row and on the rotation part (see ``validate_rotation``).

    Returns:
        ``T`` as a float64 array of shape ``(..., 4, 4)``.

    Raises:
        ValueError: wrong shape, non-finite entries, last row not ``[0, 0, 0, 1]``, or an invalid
            rotation part; the message names ``name``.
    """
    T = _as_float_array(T, (4, 4), name)
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite, got NaN or inf entries")
    if T.size == 0:
        return T
    row_err = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    if row_err.max() > atol:
        bad = T[..., 3, :].reshape(-1, 4)[int(np.argmax(row_err))]
        raise ValueError(
            f"{name} must have last row [0, 0, 0, 1], got {np.array2string(bad, precision=4)}"
            f"{_worst_index(row_err)}"
        )
    validate_rotation(T[..., :3, :3], name=f"{name}[..., :3, :3]", atol=atol)
    return T


def make_transform(R: Any, t: Any) -> np.ndarray:
    """Build homogeneous transforms from rotations and translations.

    Args:
        R: ``(..., 3, 3)`` rotation matrices ``R_a_b``.
        t: ``(..., 3)`` translations ``t_a_b`` in metres; batch dims broadcast against ``R``'s.

    Returns:
        ``(..., 4, 4)`` float64 transforms ``T_a_b`` with ``p_a = R p_b + t``.
    """
    R = _as_float_array(R, (3, 3), "R")
    t = _as_float_array(t, (3,), "t")
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: Any) -> np.ndarray:
    """Invert rigid transforms in closed form: ``T_b_a = inv(T_a_b)``.

    Args:
        T: ``(..., 4, 4)`` rigid transforms (use ``validate_transform`` first for untrusted input;
            the closed form ``[R^T, -R^T t]`` is wrong for non-rigid matrices).

    Returns:
        ``(..., 4, 4)`` float64 inverse transforms.
    """
    T = _as_float_array(T, (4, 4), "T")
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    t_inv = -(R_inv @ T[..., :3, 3:4])[..., 0]
    return make_transform(R_inv, t_inv)


def compose(*Ts: Any) -> np.ndarray:
    """Chain transforms left to right: ``compose(T_a_b, T_b_c, T_c_d) = T_a_d``.

    Args:
        *Ts: one or more ``(..., 4, 4)`` transforms; batch dims broadcast.

    Returns:
        ``(..., 4, 4)`` float64 product ``Ts[0] @ Ts[1] @ ...``.
    """
    if not Ts:
        raise ValueError("compose needs at least one transform, got none")
    out = _as_float_array(Ts[0], (4, 4), "Ts[0]")
    for i, T in enumerate(Ts[1:], start=1):
        out = out @ _as_float_array(T, (4, 4), f"Ts[{i}]")
    return out.copy() if len(Ts) == 1 else out


def _is_torch_tensor(x: Any) -> bool:
    # Only look for torch if the caller already imported it: a tensor cannot exist otherwise,
    # and importing torch here would cost a second on every numpy-only import.
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _apply_affine(R: np.ndarray, t: np.ndarray | None, p: np.ndarray) -> np.ndarray:
    """``R p + t`` for ``R (..., 3, 3)``, ``t (..., 3)``, ``p (..., N, 3)``, element-wise.

    Written out per component because BLAS matmul on an (N, 3) x (3, 3) product is slow (it is
    tuned for large inner dimensions and is easily 10-30x slower here).
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rows = []
    for i in range(3):
        row = x * R[..., i, 0, None] + y * R[..., i, 1, None] + z * R[..., i, 2, None]
        rows.append(row if t is None else row + t[..., i, None])
    return np.stack(rows, axis=-1)


def _check_points(p: Any, name: str) -> None:
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., N, 3), got {tuple(p.shape)}")


def transform_points(T_a_b: Any, p_b: Any) -> Any:
    """Map points from frame b to frame a: ``p_a = R_a_b p_b + t_a_b``.

    Args:
        T_a_b: ``(..., 4, 4)`` transforms (numpy array or torch tensor).
        p_b: ``(..., N, 3)`` points in frame b, metres; numpy array or torch tensor. The batch
            dims of ``T_a_b`` and ``p_b`` broadcast.

    Returns:
        ``(..., N, 3)`` points in frame a, of the same type as ``p_b`` (numpy or torch, same
        device) and of ``p_b``'s floating dtype (float64 for integer input).
    """
    if _is_torch_tensor(p_b):
        import torch

        dtype = p_b.dtype if p_b.is_floating_point() else torch.float64
        T = torch.as_tensor(T_a_b, dtype=dtype, device=p_b.device)
        if T.ndim < 2 or tuple(T.shape[-2:]) != (4, 4):
            raise ValueError(f"T_a_b must have shape (..., 4, 4), got {tuple(T.shape)}")
        _check_points(p_b, "p_b")
        p = p_b.to(dtype)
        return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]

    p = np.asarray(p_b)
    _check_points(p, "p_b")
    dtype = p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64
    T = _as_float_array(T_a_b, (4, 4), "T_a_b").astype(dtype, copy=False)
    return _apply_affine(T[..., :3, :3], T[..., :3, 3], p.astype(dtype, copy=False))


def rotate_vectors(R_a_b: Any, v_b: Any) -> np.ndarray:
    """Rotate direction vectors (normals, offsets) from frame b to frame a: ``v_a = R_a_b v_b``.

    Args:
        R_a_b: ``(..., 3, 3)`` rotations (e.g. ``T_a_b[..., :3, :3]``).
        v_b: ``(..., N, 3)`` vectors in frame b; batch dims broadcast against ``R_a_b``'s.

    Returns:
        ``(..., N, 3)`` vectors in frame a, of ``v_b``'s floating dtype (float64 for integers).
    """
    v = np.asarray(v_b)
    _check_points(v, "v_b")
    dtype = v.dtype if np.issubdtype(v.dtype, np.floating) else np.float64
    R = _as_float_array(R_a_b, (3, 3), "R_a_b").astype(dtype, copy=False)
    return _apply_affine(R, None, v.astype(dtype, copy=False))


def quat_wxyz_to_matrix(q: Any) -> np.ndarray:
    """Convert quaternions (wxyz, scalar first) to rotation matrices.

    Args:
        q: ``(..., 4)`` quaternions ``(w, x, y, z)``; normalised here, so any non-zero scale works.

    Returns:
        ``(..., 3, 3)`` float64 rotation matrices.

    Raises:
        ValueError: wrong shape, non-finite entries, or a (near) zero-norm quaternion.
    """
    q = _as_float_array(q, (4,), "q")
    if not np.all(np.isfinite(q)):
        raise ValueError("q must be finite, got NaN or inf entries")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if q.size and norm.min() < 1e-12:
        raise ValueError(f"q must have non-zero norm, got |q| = {norm.min():.3g}")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(R: Any) -> np.ndarray:
    """Convert rotation matrices to unit quaternions (wxyz), canonical with ``w >= 0``.

    Args:
        R: ``(..., 3, 3)`` rotation matrices (checked with ``validate_rotation``).

    Returns:
        ``(..., 4)`` float64 unit quaternions ``(w, x, y, z)`` with ``w >= 0``.
    """
    R = validate_rotation(R, name="R")
    m = R
    # Four candidate quaternions, each computed from a different pivot (w, x, y or z). Picking
    # the one with the largest pivot avoids dividing by a small number (Shepperd's method).
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    pivots = np.stack(
        [1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr, 1 + 2 * m[..., 2, 2] - tr],
        axis=-1,
    )  # = 4 * (w^2, x^2, y^2, z^2)
    s21, s12 = m[..., 2, 1], m[..., 1, 2]
    s02, s20 = m[..., 0, 2], m[..., 2, 0]
    s10, s01 = m[..., 1, 0], m[..., 0, 1]
    candidates = np.stack(
        [
            np.stack([pivots[..., 0], s21 - s12, s02 - s20, s10 - s01], axis=-1),
            np.stack([s21 - s12, pivots[..., 1], s01 + s10, s02 + s20], axis=-1),
            np.stack([s02 - s20, s01 + s10, pivots[..., 2], s12 + s21], axis=-1),
            np.stack([s10 - s01, s02 + s20, s12 + s21, pivots[..., 3]], axis=-1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4 components), each proportional to q
    best = np.argmax(pivots, axis=-1)[..., None, None]
    q = np.take_along_axis(candidates, best, axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def rotvec_to_matrix(rotvec: Any) -> np.ndarray:
    """Rotation vectors (axis times angle in radians) to rotation matrices (Rodrigues).

    Args:
        rotvec: ``(..., 3)`` rotation vectors, radians.

    Returns:
        ``(..., 3, 3)`` float64 rotation matrices.
    """
    rotvec = _as_float_array(rotvec, (3,), "rotvec")
    half = 0.5 * np.linalg.norm(rotvec, axis=-1, keepdims=True)
    # sin(a/2)/a with its Taylor series near 0, where the quotient is 0/0.
    small = half < 1e-4
    safe = np.where(small, 1.0, half)
    scale = np.where(small, 0.5 - half**2 / 12.0, np.sin(safe) / (2.0 * safe))
    return quat_wxyz_to_matrix(np.concatenate([np.cos(half), scale * rotvec], axis=-1))


def matrix_to_rotvec(R: Any) -> np.ndarray:
    """Rotation matrices to rotation vectors with angle in ``[0, pi]``.

    Args:
        R: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 3)`` float64 rotation vectors (unit axis times angle in radians).
    """
    q = matrix_to_quat_wxyz(R)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    half = np.arctan2(sin_half, q[..., :1])
    small = sin_half < 1e-8
    scale = np.where(small, 2.0, 2.0 * half / np.where(small, 1.0, sin_half))
    return scale * q[..., 1:]


def rotation_angle_rad(R_a: Any, R_b: Any) -> np.ndarray:
    """Geodesic distance between rotations: the angle of ``R_a^T R_b``, in ``[0, pi]`` radians.

    Args:
        R_a: ``(..., 3, 3)`` rotation matrices.
        R_b: ``(..., 3, 3)`` rotation matrices; batch dims broadcast against ``R_a``'s.

    Returns:
        ``(...)`` float64 angles in radians.
    """
    R_a = _as_float_array(R_a, (3, 3), "R_a")
    R_b = _as_float_array(R_b, (3, 3), "R_b")
    D = np.swapaxes(R_a, -1, -2) @ R_b
    # atan2(sin, cos) stays accurate near 0 and pi, where arccos((tr - 1) / 2) loses digits.
    cos = 0.5 * (D[..., 0, 0] + D[..., 1, 1] + D[..., 2, 2] - 1.0)
    axis = np.stack(
        [D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * np.linalg.norm(axis, axis=-1)
    return np.arctan2(sin, cos)


def perturb_transform(
    T: Any, sigma_t_m: float, sigma_rot_rad: float, rng: np.random.Generator
) -> np.ndarray:
    """Add random pose noise to camera poses, as in MV-YCB WiggleCam.

    For a camera pose ``T = T_world_cam`` this returns
    ``T' = Trans(dt) @ T @ Rot(w)`` with ``dt ~ N(0, sigma_t_m^2 I)`` and
    ``w ~ N(0, sigma_rot_rad^2 I)``: the camera centre moves by ``dt`` in the world frame
    (``t' = t + dt``) and the camera turns about its own centre by the rotation vector ``w``
    expressed in its own frame (``R' = R @ rotvec_to_matrix(w)``). Each batch element draws its
    own noise; ``dt`` is drawn before ``w``.

    Args:
        T: ``(..., 4, 4)`` rigid transforms (camera poses ``T_world_cam``).
        sigma_t_m: standard deviation of each translation component, metres (>= 0).
        sigma_rot_rad: standard deviation of each rotation-vector component, radians (>= 0).
        rng: numpy random generator; the result is a pure function of its state.

    Returns:
        ``(..., 4, 4)`` float64 perturbed transforms; equal to ``T`` when both sigmas are 0.
    """
    T = validate_transform(T, name="T")
    for value, name in ((sigma_t_m, "sigma_t_m"), (sigma_rot_rad, "sigma_rot_rad")):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    batch = T.shape[:-2]
    dt = rng.normal(0.0, 1.0, size=batch + (3,)) * sigma_t_m
    w = rng.normal(0.0, 1.0, size=batch + (3,)) * sigma_rot_rad
    out = T.copy()
    out[..., :3, :3] = T[..., :3, :3] @ rotvec_to_matrix(w)
    out[..., :3, 3] += dt
    return out
