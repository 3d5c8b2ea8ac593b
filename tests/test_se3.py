"""Tests for mv6d.geometry.se3 against scipy's Rotation, numpy.linalg and brute force."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mv6d.geometry.se3 import (
    compose,
    invert_transform,
    make_transform,
    matrix_to_quat_wxyz,
    matrix_to_rotvec,
    perturb_transform,
    quat_wxyz_to_matrix,
    rotate_vectors,
    rotation_angle_rad,
    rotvec_to_matrix,
    transform_points,
    validate_rotation,
    validate_transform,
)

BATCH_SHAPES = [(), (5,), (2, 3)]


def random_transforms(batch: tuple[int, ...], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(np.prod(batch))
    R = Rotation.random(max(n, 1), random_state=seed).as_matrix()[:n].reshape(batch + (3, 3))
    return make_transform(R, rng.normal(size=batch + (3,)))


# --- validation -----------------------------------------------------------------------------


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_validate_accepts_random_rigid_transforms(batch):
    T = random_transforms(batch)
    np.testing.assert_array_equal(validate_transform(T), T)
    np.testing.assert_array_equal(validate_rotation(T[..., :3, :3]), T[..., :3, :3])
    assert validate_transform(T.astype(np.float32)).dtype == np.float64


def test_validate_rotation_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"R_world_cam is not orthonormal: \|R\^T R - I\| = 0\.3"):
        validate_rotation(np.diag([1.0, 1.0, np.sqrt(1.3)]), name="R_world_cam")
    with pytest.raises(ValueError, match=r"R_a is not a proper rotation: det = -1"):
        validate_rotation(np.diag([1.0, 1.0, -1.0]), name="R_a")
    with pytest.raises(ValueError, match=r"R_b must be finite"):
        validate_rotation(np.full((3, 3), np.nan), name="R_b")
    with pytest.raises(ValueError, match=r"R_c must have shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        validate_rotation(np.zeros((3, 4)), name="R_c")
    batch = np.stack([np.eye(3), np.eye(3), 2 * np.eye(3)])
    with pytest.raises(ValueError, match=r"at index \(2,\)"):
        validate_rotation(batch)


def test_validate_transform_errors_name_the_argument():
    T = np.eye(4)
    bad_row = T.copy()
    bad_row[3, 0] = 0.5
    expected = r"views\[2\]\.T_world_cam must have last row \[0, 0, 0, 1\], got \[0\.5"
    with pytest.raises(ValueError, match=expected):
        validate_transform(bad_row, name="views[2].T_world_cam")
    bad_rot = T.copy()
    bad_rot[0, 1] = 0.2
    with pytest.raises(ValueError, match=r"T_x\[\.\.\., :3, :3\] is not orthonormal"):
        validate_transform(bad_rot, name="T_x")
    with pytest.raises(ValueError, match=r"T_y must have shape \(\.\.\., 4, 4\), got \(3, 3\)"):
        validate_transform(np.eye(3), name="T_y")
    inf = T.copy()
    inf[0, 3] = np.inf
    with pytest.raises(ValueError, match="T_z must be finite"):
        validate_transform(inf, name="T_z")
    with pytest.raises(ValueError, match="real numeric"):
        validate_transform(np.array([["a"] * 4] * 4), name="T")


# --- composition, inversion, points -------------------------------------------------------------


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_invert_matches_numpy_inverse(batch):
    T = random_transforms(batch, seed=1)
    np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(compose(T, invert_transform(T)), np.broadcast_to(np.eye(4), T.shape),
                               atol=1e-12)


def test_compose_is_left_to_right_and_broadcasts():
    T_a_b, T_b_c, T_c_d = (random_transforms((), seed=s) for s in (2, 3, 4))
    np.testing.assert_allclose(compose(T_a_b, T_b_c, T_c_d), T_a_b @ T_b_c @ T_c_d, atol=1e-12)
    # A point in d mapped step by step to a equals the composed map.
    p_d = np.array([[0.1, -0.2, 0.3]])
    step = transform_points(T_a_b, transform_points(T_b_c, transform_points(T_c_d, p_d)))
    chained = transform_points(compose(T_a_b, T_b_c, T_c_d), p_d)
    np.testing.assert_allclose(chained, step, atol=1e-12)
    batch = random_transforms((4,), seed=5)
    assert compose(T_a_b, batch).shape == (4, 4, 4)
    single = compose(T_a_b)
    np.testing.assert_array_equal(single, T_a_b)
    assert single is not T_a_b
    with pytest.raises(ValueError, match="at least one transform"):
        compose()
    with pytest.raises(ValueError, match=r"Ts\[1\] must have shape"):
        compose(T_a_b, np.eye(3))


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_transform_points_matches_homogeneous_brute_force(batch):
    T = random_transforms(batch, seed=6)
    rng = np.random.default_rng(7)
    p = rng.normal(size=batch + (11, 3))
    expected = np.empty_like(p)
    for idx in np.ndindex(*batch):
        for n in range(11):
            expected[idx + (n,)] = (T[idx] @ np.append(p[idx + (n,)], 1.0))[:3]
    np.testing.assert_allclose(transform_points(T, p), expected, atol=1e-12)


def test_transform_points_keeps_type_and_dtype():
    T = random_transforms((), seed=8)
    p = np.random.default_rng(9).normal(size=(20, 3))
    out32 = transform_points(T, p.astype(np.float32))
    assert out32.dtype == np.float32
    np.testing.assert_allclose(out32, transform_points(T, p), atol=1e-5)
    assert transform_points(T, np.ones((2, 3), dtype=np.int64)).dtype == np.float64
    for dtype in (torch.float32, torch.float64):
        pt = torch.as_tensor(p, dtype=dtype)
        out = transform_points(T, pt)
        assert isinstance(out, torch.Tensor) and out.dtype == dtype
        np.testing.assert_allclose(out.numpy(), transform_points(T, p), atol=1e-5)
    # A tensor transform with batch dims also works.
    out = transform_points(torch.as_tensor(random_transforms((3,), seed=1)), torch.zeros(3, 4, 3))
    assert out.shape == (3, 4, 3)
    with pytest.raises(ValueError, match=r"p_b must have shape \(\.\.\., N, 3\)"):
        transform_points(T, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"p_b must have shape \(\.\.\., N, 3\)"):
        transform_points(T, torch.zeros(4, 2))


def test_transform_points_broadcasts_batch_of_transforms_over_shared_points():
    T = random_transforms((4,), seed=19)
    p = np.random.default_rng(20).normal(size=(6, 3))
    out = transform_points(T, p)
    assert out.shape == (4, 6, 3)
    for b in range(4):
        np.testing.assert_allclose(out[b], transform_points(T[b], p), atol=1e-12)


def test_rotate_vectors_ignores_translation():
    T = random_transforms((3,), seed=21)
    v = np.random.default_rng(22).normal(size=(3, 8, 3))
    expected = np.einsum("bij,bnj->bni", T[:, :3, :3], v)
    np.testing.assert_allclose(rotate_vectors(T[:, :3, :3], v), expected, atol=1e-12)
    # A direction is the difference of two points: translation cancels.
    difference = transform_points(T, v) - transform_points(T, 0 * v)
    np.testing.assert_allclose(rotate_vectors(T[:, :3, :3], v), difference, atol=1e-12)
    assert rotate_vectors(np.eye(3), v.astype(np.float32)).dtype == np.float32
    with pytest.raises(ValueError, match=r"v_b must have shape \(\.\.\., N, 3\)"):
        rotate_vectors(np.eye(3), np.zeros(3))


def test_make_transform_broadcasts_and_checks_shapes():
    R = Rotation.random(3, random_state=0).as_matrix()
    T = make_transform(R, np.array([1.0, 2.0, 3.0]))
    assert T.shape == (3, 4, 4)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    np.testing.assert_array_equal(T[:, :3, 3], np.tile([1.0, 2.0, 3.0], (3, 1)))
    with pytest.raises(ValueError, match=r"t must have shape \(\.\.\., 3\), got \(4,\)"):
        make_transform(np.eye(3), np.zeros(4))


# --- quaternions and rotation vectors ---------------------------------------------------------


def wxyz_to_xyzw(q):
    return q[..., [1, 2, 3, 0]]


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_quat_to_matrix_matches_scipy(batch):
    q = np.random.default_rng(10).normal(size=batch + (4,))
    expected = Rotation.from_quat(wxyz_to_xyzw(q).reshape(-1, 4)).as_matrix()
    expected = expected.reshape(batch + (3, 3))
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), expected, atol=1e-12)
    # Unnormalised input gives the same rotation (q is normalised inside).
    np.testing.assert_allclose(quat_wxyz_to_matrix(3.7 * q), expected, atol=1e-12)


def test_quat_to_matrix_rejects_bad_input():
    with pytest.raises(ValueError, match="non-zero norm"):
        quat_wxyz_to_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="non-zero norm"):
        quat_wxyz_to_matrix(np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]]))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 4\), got \(3,\)"):
        quat_wxyz_to_matrix(np.zeros(3))
    with pytest.raises(ValueError, match="q must be finite"):
        quat_wxyz_to_matrix(np.array([np.nan, 0, 0, 0]))


def special_rotations() -> np.ndarray:
    """Rotations that stress matrix -> quaternion: identity, 180 deg turns, near-180 deg turns."""
    rotvecs = [np.zeros(3)]
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], np.ones(3) / np.sqrt(3)):
        rotvecs += [np.pi * axis, (np.pi - 1e-7) * axis, 1e-9 * axis, -0.5 * axis]
    return Rotation.from_rotvec(np.array(rotvecs)).as_matrix()


def test_matrix_to_quat_matches_scipy_canonical():
    R = np.concatenate([Rotation.random(200, random_state=11).as_matrix(), special_rotations()])
    q = matrix_to_quat_wxyz(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    expected = Rotation.from_matrix(R).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    # For w == 0 both signs are canonical (w >= 0), so compare up to sign there.
    sign = np.where(np.sum(q * expected, axis=-1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(q, sign * expected, atol=1e-9)
    np.testing.assert_array_equal(sign[np.abs(q[:, 0]) > 1e-6], 1.0)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), R, atol=1e-9)
    assert matrix_to_quat_wxyz(R[:200].reshape(4, 50, 3, 3)).shape == (4, 50, 4)
    with pytest.raises(ValueError, match="not orthonormal"):
        matrix_to_quat_wxyz(2 * np.eye(3))


def test_rotvec_round_trip_matches_scipy():
    rotvec = np.concatenate(
        [
            Rotation.random(100, random_state=12).as_rotvec(),
            Rotation.from_matrix(special_rotations()).as_rotvec(),
        ]
    )
    R = rotvec_to_matrix(rotvec)
    np.testing.assert_allclose(R, Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-12)
    back = matrix_to_rotvec(R)
    np.testing.assert_allclose(rotvec_to_matrix(back), R, atol=1e-9)
    angles = Rotation.from_matrix(R).magnitude()
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), angles, atol=1e-7)
    # Away from pi the rotation vector is unique.
    away = np.linalg.norm(rotvec, axis=-1) < np.pi - 1e-3
    np.testing.assert_allclose(back[away], rotvec[away], atol=1e-9)


def test_rotation_angle_matches_scipy_and_is_accurate_near_zero_and_pi():
    A = Rotation.random(300, random_state=13)
    B = Rotation.random(300, random_state=14)
    expected = (A.inv() * B).magnitude()
    got = rotation_angle_rad(A.as_matrix(), B.as_matrix())
    np.testing.assert_allclose(got, expected, atol=1e-9)
    R = A.as_matrix()
    for angle in (1e-9, 1e-6, 0.3, np.pi - 1e-6, np.pi):
        turn = Rotation.from_rotvec(angle * np.array([0.0, 0.6, 0.8])).as_matrix()
        got = rotation_angle_rad(R, R @ turn)
        np.testing.assert_allclose(got, angle, rtol=1e-6, atol=1e-12)
    assert rotation_angle_rad(np.eye(3), R).shape == (300,)


# --- perturbation -------------------------------------------------------------------------


def test_perturb_with_zero_sigma_returns_input():
    T = random_transforms((4,), seed=15)
    out = perturb_transform(T, 0.0, 0.0, np.random.default_rng(0))
    np.testing.assert_array_equal(out, T)


def test_perturb_statistics_match_sigma():
    n = 20_000
    T = np.broadcast_to(random_transforms((), seed=16), (n, 4, 4))
    sigma_t_m, sigma_rot_rad = 0.02, 0.01
    out = perturb_transform(T, sigma_t_m, sigma_rot_rad, np.random.default_rng(17))
    validate_transform(out)
    dt = out[:, :3, 3] - T[:, :3, 3]
    # The std of a normal estimated from n samples has relative standard error 1/sqrt(2n) = 0.5%.
    np.testing.assert_allclose(dt.std(axis=0), sigma_t_m, rtol=0.03)
    np.testing.assert_allclose(dt.mean(axis=0), 0.0, atol=4 * sigma_t_m / np.sqrt(n))
    # The rotation acts in the camera frame: R' = R Exp(w), w ~ N(0, sigma^2 I).
    w = matrix_to_rotvec(np.swapaxes(T[:, :3, :3], -1, -2) @ out[:, :3, :3])
    np.testing.assert_allclose(w.std(axis=0), sigma_rot_rad, rtol=0.03)
    # Axes are independent: off-diagonal correlations are ~0.
    corr = np.corrcoef(np.concatenate([dt, w], axis=1).T)
    np.testing.assert_allclose(corr, np.eye(6), atol=0.05)


def test_perturb_is_reproducible_and_checks_arguments():
    T = random_transforms((3,), seed=18)
    a = perturb_transform(T, 0.01, 0.02, np.random.default_rng(5))
    b = perturb_transform(T, 0.01, 0.02, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], a[1] @ invert_transform(T[1]) @ T[0])  # each camera its own noise
    with pytest.raises(ValueError, match="sigma_t_m must be a finite number >= 0"):
        perturb_transform(T, -0.1, 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="sigma_rot_rad must be a finite number >= 0"):
        perturb_transform(T, 0.1, np.nan, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        perturb_transform(T, 0.1, 0.1, 0)
    with pytest.raises(ValueError, match="T must have last row"):
        perturb_transform(2 * np.eye(4), 0.1, 0.1, np.random.default_rng(0))
