"""CosyPose-style fusion: candidate matching and the robust object-level refinement.

Independent references: scipy's ``Rotation.align_vectors`` (a weighted Kabsch of its own) for the
joint fit, brute-force enumeration written here for the matching, and the known true pose.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mv6d.eval.cosypose import Candidate, FusionConfig, fuse_object, match_candidates, refine_object_pose
from mv6d.geometry.se3 import make_transform, rotvec_to_matrix
from mv6d.pose.fit import fit_rigid_transform

RNG_KP = np.random.default_rng(3)
MODEL_KP = np.vstack([RNG_KP.uniform(-0.05, 0.05, size=(8, 3)), np.zeros((1, 3))])  # (9, 3), centre last
T_TRUE = make_transform(rotvec_to_matrix([0.3, -0.8, 0.2]), [0.05, -0.02, 0.6])
PTS = np.random.default_rng(4).uniform(-0.05, 0.05, size=(500, 3))


def _posed(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def _add(T: np.ndarray) -> float:
    return float(np.linalg.norm(_posed(T, PTS) - _posed(T_TRUE, PTS), axis=1).mean())


def _candidate(view: int, keypoints: np.ndarray, support: float = 100.0) -> Candidate:
    """A view's candidate whose single-view pose is the Kabsch fit of its own keypoints."""
    R, t = fit_rigid_transform(MODEL_KP, keypoints)
    return Candidate(view=view, T_ref_obj=make_transform(R, t), keypoints_ref=keypoints, support=support, score=0.5)


def _views(seed: int, sigma_m: float = 0.003, outlier: bool = True) -> list[Candidate]:
    """Three views of the true pose with keypoint noise; view 3 an outlier (turned 30 deg, 3 cm
    off: still inside the matching gate, so only the refinement can reject it)."""
    rng = np.random.default_rng(seed)
    cands = [_candidate(v, _posed(T_TRUE, MODEL_KP) + rng.normal(0, sigma_m, (9, 3))) for v in range(3)]
    if outlier:
        T_bad = T_TRUE @ make_transform(rotvec_to_matrix([0.0, 0.52, 0.0]), [0.03, 0.0, 0.0])
        cands.append(_candidate(3, _posed(T_bad, MODEL_KP) + rng.normal(0, sigma_m, (9, 3))))
    return cands


def test_refinement_beats_every_single_view_and_drops_the_outlier():
    fused_add, single_add, wins = [], [], 0
    for seed in range(20):
        cands = _views(seed)
        fused = fuse_object(MODEL_KP, cands, radius_m=0.08)
        assert fused.views_used == (0, 1, 2) and fused.views_rejected == (3,), seed
        assert fused.residual_rms_m[3] > 3 * max(fused.residual_rms_m[v] for v in range(3))
        assert fused.score == pytest.approx(0.5)
        singles = [_add(c.T_ref_obj) for c in cands]
        fused_add.append(_add(fused.T_ref_obj))
        single_add.append(singles)
        wins += fused_add[-1] < min(singles)
        # Without the robust step, the outlier view pulls the pose off by far more.
        naive_R, naive_t = fit_rigid_transform(np.tile(MODEL_KP, (4, 1)), np.vstack([c.keypoints_ref for c in cands]))
        assert _add(make_transform(naive_R, naive_t)) > 2 * fused_add[-1]
    # On average better than every single view (about 1/sqrt(3) of a good view's error), and in
    # most scenes better than the luckiest of the four views.
    assert np.mean(fused_add) < 0.75 * np.mean(single_add, axis=0).min()
    assert wins >= 14, wins


def test_joint_fit_equals_scipy_weighted_kabsch():
    """Inliers only and a Huber threshold far above the noise: a plain weighted least squares."""
    cands = [
        Candidate(c.view, c.T_ref_obj, c.keypoints_ref, support=s, score=0.5)
        for c, s in zip(_views(7, outlier=False), (100.0, 400.0, 25.0))
    ]
    fused = refine_object_pose(MODEL_KP, cands, FusionConfig(huber_m=10.0))
    src = np.tile(MODEL_KP, (3, 1))
    dst = np.vstack([c.keypoints_ref for c in cands])
    w = np.repeat(np.sqrt([100.0, 400.0, 25.0]), 9)
    mu_s, mu_d = np.average(src, axis=0, weights=w), np.average(dst, axis=0, weights=w)
    rot, _ = Rotation.align_vectors(dst - mu_d, src - mu_s, weights=w)
    R = rot.as_matrix()
    np.testing.assert_allclose(fused.T_ref_obj[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(fused.T_ref_obj[:3, 3], mu_d - R @ mu_s, atol=1e-9)


def test_one_view_keeps_its_pose_and_two_views_are_both_kept():
    cands = _views(1)
    single = refine_object_pose(MODEL_KP, cands[3:])
    np.testing.assert_array_equal(single.T_ref_obj, cands[3].T_ref_obj)
    assert single.views_used == (3,) and single.views_rejected == ()
    pair = refine_object_pose(MODEL_KP, cands[:2])
    assert pair.views_used == (0, 1) and pair.views_rejected == ()


def test_a_candidate_beyond_the_gate_is_not_matched():
    cands = _views(2, outlier=False)
    far = _posed(T_TRUE @ make_transform(np.eye(3), [0.3, 0.0, 0.0]), MODEL_KP)
    cands.append(_candidate(5, far, support=1000.0))
    fused = fuse_object(MODEL_KP, cands, radius_m=0.08)
    assert fused.views_used == (0, 1, 2) and fused.views_rejected == (5,)
    assert 5 not in fused.residual_rms_m


def _brute_force_match(centres: np.ndarray, support: np.ndarray, gate: float) -> tuple[int, ...]:
    best, best_key = None, None
    for size in range(len(centres), 0, -1):
        for subset in itertools.combinations(range(len(centres)), size):
            ok = all(np.linalg.norm(centres[i] - centres[j]) <= gate for i in subset for j in subset)
            key = (size, support[list(subset)].sum())
            if ok and (best_key is None or key > best_key):
                best, best_key = subset, key
        if best is not None:
            return best
    raise AssertionError("unreachable")


@pytest.mark.parametrize("seed", range(10))
def test_matching_is_the_largest_consistent_set(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    centres = rng.uniform(0, 0.2, size=(n, 3))
    support = rng.uniform(1, 10, size=n)
    assert match_candidates(centres, support, 0.1) == _brute_force_match(centres, support, 0.1)


def test_matching_ties_go_to_the_larger_support():
    centres = np.array([[0, 0, 0], [0.01, 0, 0], [1, 0, 0], [1.01, 0, 0]], dtype=float)
    assert match_candidates(centres, np.array([1.0, 1.0, 5.0, 1.0]), 0.05) == (2, 3)
    assert match_candidates(centres, np.array([3.0, 4.0, 5.0, 1.0]), 0.05) == (0, 1)


def test_bad_inputs_are_rejected():
    cands = _views(0)
    with pytest.raises(ValueError, match="at least one Candidate"):
        refine_object_pose(MODEL_KP, [])
    with pytest.raises(ValueError, match="distinct views"):
        refine_object_pose(MODEL_KP, [cands[0], cands[0]])
    with pytest.raises(ValueError, match="expected the model keypoints' \\(8, 3\\)"):
        refine_object_pose(MODEL_KP[:8], cands)
    with pytest.raises(ValueError, match="support must be a finite number > 0"):
        Candidate(0, T_TRUE, MODEL_KP, support=0.0)
    with pytest.raises(ValueError, match="keypoints_ref must be finite"):
        Candidate(0, T_TRUE, MODEL_KP[:2], support=1.0)
    with pytest.raises(ValueError, match="gate_m must be"):
        match_candidates(np.zeros((2, 3)), np.ones(2), 0.0)
    with pytest.raises(ValueError, match="centres_m must have shape"):
        match_candidates(np.zeros((13, 3)), np.ones(13), 0.1)
    with pytest.raises(ValueError, match="radius_m must be"):
        fuse_object(MODEL_KP, cands, radius_m=-1.0)
    with pytest.raises(ValueError, match="FusionConfig.huber_m"):
        FusionConfig(huber_m=0.0)
    with pytest.raises(ValueError, match="FusionConfig.irls_iterations"):
        FusionConfig(irls_iterations=0)
