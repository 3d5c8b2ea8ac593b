"""Tests of mv6d.pose.fit.fit_rigid_transform against known poses, scipy, and brute force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mv6d.pose.fit import fit_rigid_transform


def _apply(rot: np.ndarray, trans: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``R p + t`` for ``(..., N, 3)`` points (column-vector convention)."""
    return np.einsum("...ij,...nj->...ni", rot, pts) + trans[..., None, :]


def _cost(
    rot: np.ndarray, trans: np.ndarray, src: np.ndarray, dst: np.ndarray, w: np.ndarray
) -> float:
    return float(np.sum(w * np.sum((dst - _apply(rot, trans, src)) ** 2, axis=-1)))


def _brute_force(
    src: np.ndarray, dst: np.ndarray, w: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Best of several nonlinear least-squares solves over (rotation vector, t), random starts."""
    sqrt_w = np.sqrt(w)[:, None]

    def residuals(p: np.ndarray) -> np.ndarray:
        rot = Rotation.from_rotvec(p[:3]).as_matrix()
        return (sqrt_w * (dst - src @ rot.T - p[3:])).ravel()

    starts = Rotation.random(12, random_state=seed).as_rotvec()
    fits = [
        least_squares(
            residuals, np.concatenate([r, np.zeros(3)]), xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
        for r in starts
    ]
    best = min(fits, key=lambda f: f.cost)
    return Rotation.from_rotvec(best.x[:3]).as_matrix(), best.x[3:]


def _angle(r1: np.ndarray, r2: np.ndarray) -> float:
    """Geodesic angle between two rotations ``(3, 3)``, radians (via the rotation vector, which
    stays accurate near zero, unlike the arccos of the trace)."""
    return float(Rotation.from_matrix(r1.T @ r2).magnitude())


def test_recovers_known_transform_noise_free() -> None:
    rng = np.random.default_rng(0)
    rot = Rotation.random(500, random_state=1).as_matrix()
    trans = rng.uniform(-1.0, 1.0, (500, 3))
    src = rng.normal(0.0, 0.1, (500, 9, 3))
    dst = _apply(rot, trans, src)
    est_r, est_t = fit_rigid_transform(src, dst)
    assert est_r.shape == (500, 3, 3) and est_t.shape == (500, 3)
    np.testing.assert_allclose(est_r, rot, atol=1e-10)
    np.testing.assert_allclose(est_t, trans, atol=1e-10)
    for i in range(5):  # unbatched calls give the same answer
        r_i, t_i = fit_rigid_transform(src[i], dst[i])
        np.testing.assert_allclose(r_i, rot[i], atol=1e-10)
        np.testing.assert_allclose(t_i, trans[i], atol=1e-10)
    # Any leading batch shape.
    r4, t4 = fit_rigid_transform(src[:8].reshape(2, 4, 9, 3), dst[:8].reshape(2, 4, 9, 3))
    np.testing.assert_allclose(r4.reshape(8, 3, 3), rot[:8], atol=1e-10)
    np.testing.assert_allclose(t4.reshape(8, 3), trans[:8], atol=1e-10)


@pytest.mark.parametrize("weighted", [False, True])
def test_agrees_with_scipy_align_vectors(weighted: bool) -> None:
    rng = np.random.default_rng(2)
    for trial in range(20):
        rot = Rotation.random(random_state=trial).as_matrix()
        src = rng.normal(0.0, 0.1, (12, 3))
        dst = _apply(rot, rng.normal(0.0, 0.5, 3), src) + rng.normal(0.0, 0.01, (12, 3))
        w = rng.uniform(0.1, 2.0, 12) if weighted else np.ones(12)
        est_r, _ = fit_rigid_transform(src, dst, w if weighted else None)
        # align_vectors(a, b) finds C minimising sum w |a_i - C b_i|^2 without a translation, so
        # give it the points centred on their weighted means, which is what the optimal t removes.
        wn = w / w.sum()
        src_c, dst_c = src - wn @ src, dst - wn @ dst
        ref, _ = Rotation.align_vectors(dst_c, src_c, weights=w)
        assert _angle(est_r, ref.as_matrix()) < 1e-9


def test_weighted_agrees_with_brute_force_least_squares() -> None:
    rng = np.random.default_rng(3)
    for trial in range(4):
        rot = Rotation.random(random_state=10 + trial).as_matrix()
        src = rng.normal(0.0, 0.1, (9, 3))
        dst = _apply(rot, rng.normal(0.0, 0.5, 3), src) + rng.normal(0.0, 0.02, (9, 3))
        w = rng.uniform(0.0, 3.0, 9)
        w[0] = 0.0  # a zero weight is allowed
        est_r, est_t = fit_rigid_transform(src, dst, w)
        ref_r, ref_t = _brute_force(src, dst, w, seed=trial)
        np.testing.assert_allclose(est_r, ref_r, atol=1e-6)
        np.testing.assert_allclose(est_t, ref_t, atol=1e-6)
        assert _cost(est_r, est_t, src, dst, w) <= _cost(ref_r, ref_t, src, dst, w) + 1e-12


def test_zero_weights_drop_points_and_weight_scale_does_not_matter() -> None:
    rng = np.random.default_rng(4)
    src = rng.normal(0.0, 0.1, (10, 3))
    dst = _apply(Rotation.random(random_state=4).as_matrix(), np.ones(3), src) + rng.normal(
        0, 0.01, (10, 3)
    )
    w = rng.uniform(0.5, 1.5, 10)
    w[[2, 7]] = 0.0
    r_w, t_w = fit_rigid_transform(src, dst, w)
    r_d, t_d = fit_rigid_transform(src[w > 0], dst[w > 0], w[w > 0])
    r_s, t_s = fit_rigid_transform(src, dst, 1000.0 * w)
    np.testing.assert_allclose(r_w, r_d, atol=1e-12)
    np.testing.assert_allclose(t_w, t_d, atol=1e-12)
    np.testing.assert_allclose(r_w, r_s, atol=1e-12)
    np.testing.assert_allclose(t_w, t_s, atol=1e-12)


def test_reflection_guard_planar_data() -> None:
    # Planar data leave the third singular vectors of the cross-covariance free, so an unguarded SVD
    # returns a reflection for about half of these cases; the guard must recover every rotation.
    rng = np.random.default_rng(5)
    rot = Rotation.random(200, random_state=5).as_matrix()
    src = np.concatenate([rng.normal(0.0, 0.1, (200, 6, 2)), np.zeros((200, 6, 1))], axis=-1)
    trans = rng.normal(0.0, 0.3, (200, 3))
    est_r, est_t = fit_rigid_transform(src, _apply(rot, trans, src))
    np.testing.assert_allclose(np.linalg.det(est_r), 1.0, atol=1e-12)
    np.testing.assert_allclose(est_r, rot, atol=1e-9)
    np.testing.assert_allclose(est_t, trans, atol=1e-9)


def test_reflection_guard_mirrored_data() -> None:
    # dst is a mirror image of src: the unconstrained orthogonal optimum is a reflection; the answer
    # must be the best proper rotation, as found by brute force over SO(3).
    rng = np.random.default_rng(6)
    mirror = np.diag([1.0, 1.0, -1.0]) @ Rotation.random(random_state=6).as_matrix()
    for trial in range(3):
        src = rng.normal(0.0, 0.1, (8, 3))
        dst = _apply(mirror, rng.normal(0.0, 0.2, 3), src)
        w = np.ones(8)
        est_r, est_t = fit_rigid_transform(src, dst)
        np.testing.assert_allclose(np.linalg.det(est_r), 1.0, atol=1e-12)
        np.testing.assert_allclose(est_r @ est_r.T, np.eye(3), atol=1e-12)
        ref_r, ref_t = _brute_force(src, dst, w, seed=20 + trial)
        assert _cost(est_r, est_t, src, dst, w) <= _cost(ref_r, ref_t, src, dst, w) + 1e-12
        np.testing.assert_allclose(est_r, ref_r, atol=1e-6)


def _good(n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    src = rng.normal(0.0, 0.1, (n, 3))
    return src, src + 0.1


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        ((np.zeros((5, 2)), np.zeros((5, 2))), {}, r"src must have shape \(\.\.\., N, 3\)"),
        ((np.zeros(3), np.zeros(3)), {}, r"src must have shape \(\.\.\., N, 3\)"),
        ((_good()[0], _good(6)[1]), {}, "dst must have the shape of src"),
        (_good(2), {}, "at least 3 correspondences"),
        ((np.full((4, 3), np.nan), np.zeros((4, 3))), {}, "must be finite"),
        ((_good()[0], np.full((5, 3), np.inf)), {}, "must be finite"),
        (_good(), {"weights": np.ones(4)}, "weights must have shape"),
        (_good(), {"weights": np.array([1.0, 1.0, -0.5, 1.0, 1.0])}, "weights must be >= 0"),
        (_good(), {"weights": np.array([1.0, np.nan, 1.0, 1.0, 1.0])}, "weights must be finite"),
        (_good(), {"weights": np.array([1.0, 0.0, 0.0, 1.0, 0.0])}, "at least 3 positive weights"),
        (_good(), {"weights": np.zeros(5)}, "at least 3 positive weights"),
        (_good(), {"rank_rtol": 0.0}, "rank_rtol must be"),
    ],
)
def test_invalid_arguments(args: tuple, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fit_rigid_transform(*args, **kwargs)


def test_degenerate_correspondences_raise() -> None:
    rng = np.random.default_rng(8)
    line = np.linspace(0.0, 1.0, 6)[:, None] * np.array([0.3, -0.2, 0.5]) + 0.7
    spread = rng.normal(0.0, 0.1, (6, 3))
    with pytest.raises(ValueError, match="src points are collinear"):
        fit_rigid_transform(line, spread)
    with pytest.raises(ValueError, match="dst points are collinear"):
        fit_rigid_transform(spread, line + rng.normal(0.0, 1e-9, (6, 3)))  # collinear up to 1e-9 m
    with pytest.raises(ValueError, match="src points all coincide"):
        fit_rigid_transform(np.full((6, 3), 0.4), spread)
    with pytest.raises(ValueError, match="dst points all coincide"):
        fit_rigid_transform(spread, np.full((6, 3), 1.0) + rng.normal(0.0, 1e-12, (6, 3)))
    # The positive-weight points of a spread set can still be collinear.
    w = np.zeros(6)
    w[[0, 2, 4]] = 1.0
    src = spread.copy()
    src[[0, 2, 4]] = line[:3]
    with pytest.raises(ValueError, match="src points are collinear"):
        fit_rigid_transform(src, spread, w)
    # One bad set in a batch fails the call.
    with pytest.raises(ValueError, match="src points are collinear"):
        fit_rigid_transform(np.stack([spread, line]), np.stack([spread, spread]))
    # Both sets span a plane, yet the cross-covariance has rank 1: the rotation is undetermined.
    src = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
    dst = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, 1]])
    with pytest.raises(ValueError, match="do not determine a rotation"):
        fit_rigid_transform(src, dst)
