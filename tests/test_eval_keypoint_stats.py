import numpy as np
import pytest
import torch

from mv6d.eval.keypoint_stats import keypoint_direction_stats


def _truth(seed: int = 0, points: int = 50, keypoints: int = 8):
    g = torch.Generator().manual_seed(seed)
    centre = torch.randn(points, 3, generator=g) * 0.03
    keypoints_ = centre[:, None] + torch.randn(points, keypoints, 3, generator=g) * 0.06
    return keypoints_, centre


def test_perfect_collapsed_and_scaled_predictions():
    kp, ctr = _truth()
    perfect = keypoint_direction_stats(kp, ctr, kp, ctr)
    assert perfect.keypoint_l1_m == 0 and perfect.spread == pytest.approx(1) and perfect.projection == pytest.approx(1)
    # every keypoint voted at the (true) centre: no spread, no projection, the centre-vote error
    collapsed = keypoint_direction_stats(ctr[:, None].expand_as(kp), ctr, kp, ctr)
    assert collapsed.spread == 0 and collapsed.projection == 0
    assert collapsed.keypoint_l1_m == pytest.approx(collapsed.centre_vote_l1_m)
    # half-way to the truth: spread and projection 0.5; a centre error does not count
    shift = torch.tensor([0.02, -0.01, 0.005])
    half = keypoint_direction_stats(ctr[:, None] + shift + 0.5 * (kp - ctr[:, None]), ctr + shift, kp, ctr)
    assert half.spread == pytest.approx(0.5) and half.projection == pytest.approx(0.5)


def test_matches_a_numpy_computation_and_ignores_uncorrelated_spread():
    kp, ctr = _truth(1)
    pk, pc = _truth(2)  # an unrelated prediction of the same spread
    s = keypoint_direction_stats(pk, pc, kp, ctr)
    pk, pc, kp, ctr = (x.double() for x in (pk, pc, kp, ctr))
    dp = (pk - pc[:, None]).numpy().reshape(-1, 3)
    dt = (kp - ctr[:, None]).numpy().reshape(-1, 3)
    assert s.projection == pytest.approx(np.sum(dp * dt) / np.sum(dt * dt), rel=1e-9)
    assert s.spread == pytest.approx(np.linalg.norm(dp, axis=1).mean() / np.linalg.norm(dt, axis=1).mean(), rel=1e-9)
    assert s.keypoint_l1_m == pytest.approx(np.abs((pk - kp).numpy()).mean(), rel=1e-9)
    assert 0.7 < s.spread < 1.4 and abs(s.projection) < 0.1 and s.points == 50


def test_bad_shapes_are_refused():
    kp, ctr = _truth()
    with pytest.raises(ValueError, match=r"shape \(P, K, 3\)"):
        keypoint_direction_stats(kp[:, :4], ctr, kp, ctr)
    with pytest.raises(ValueError, match="pred_centre and true_centre must have shape"):
        keypoint_direction_stats(kp, ctr[:10], kp, ctr)
    with pytest.raises(ValueError, match="at least one foreground point"):
        keypoint_direction_stats(kp[:0], ctr[:0], kp[:0], ctr[:0])
