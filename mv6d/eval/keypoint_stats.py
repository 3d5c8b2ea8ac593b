"""Has a network learned object orientations? Statistics of its keypoint offsets against the truth.

A network that has not (yet) learned rotations predicts every keypoint at (about) the object's
centre: its keypoint loss then sits at the value of "vote for the centre" and the fitted rotations
are random. These statistics tell that state apart from a slowly improving one, on any samples,
long before ADD(-S) moves:

- ``spread``: mean distance of the predicted keypoints from the predicted centre, over the same
  for the targets (1 when the predicted keypoints are as far out as the true ones, 0 when they
  collapse onto the centre);
- ``projection``: least-squares coefficient of the true keypoint-minus-centre vectors in the
  predicted ones, ``sum <d_pred, d_true> / sum |d_true|^2`` (1 for a perfect prediction, 0 for
  one uncorrelated with the truth, whatever its spread).

Both are computed per foreground point, from the keypoint offsets MINUS the centre offset of the
same point, so an error of the centre vote does not count against the keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["KeypointStats", "keypoint_direction_stats"]


@dataclass(frozen=True)
class KeypointStats:
    """Keypoint-offset statistics over the foreground points of some samples (metres, ratios)."""

    keypoint_l1_m: float
    """Mean absolute error of the keypoint offsets per coordinate (the loss's keypoint term)."""
    centre_vote_l1_m: float
    """The same error had every keypoint been predicted at the predicted centre."""
    spread: float
    """Mean ``|kp_pred - centre_pred|`` over mean ``|kp_true - centre_true|``."""
    projection: float
    """``sum <kp_pred - centre_pred, kp_true - centre_true> / sum |kp_true - centre_true|^2``."""
    points: int
    """Foreground points the statistics are over."""


def keypoint_direction_stats(
    pred_keypoints: torch.Tensor,
    pred_centre: torch.Tensor,
    true_keypoints: torch.Tensor,
    true_centre: torch.Tensor,
) -> KeypointStats:
    """Statistics of predicted keypoint offsets against their targets (see the module docstring).

    Args:
        pred_keypoints, true_keypoints: ``(P, K, 3)`` keypoint offsets of P foreground points.
        pred_centre, true_centre: ``(P, 3)`` centre offsets of the same points.

    Raises:
        ValueError: shapes that do not match, or no point.
    """
    if pred_keypoints.shape != true_keypoints.shape or pred_keypoints.ndim != 3 or pred_keypoints.shape[-1] != 3:
        raise ValueError(
            "pred_keypoints and true_keypoints must both have shape (P, K, 3), got "
            f"{tuple(pred_keypoints.shape)} and {tuple(true_keypoints.shape)}"
        )
    expected = (pred_keypoints.shape[0], 3)
    if tuple(pred_centre.shape) != expected or tuple(true_centre.shape) != expected:
        raise ValueError(
            f"pred_centre and true_centre must have shape {expected}, got "
            f"{tuple(pred_centre.shape)} and {tuple(true_centre.shape)}"
        )
    if pred_keypoints.shape[0] == 0:
        raise ValueError("keypoint statistics need at least one foreground point, got none")
    pk, pc, tk, tc = (x.double() for x in (pred_keypoints, pred_centre, true_keypoints, true_centre))
    d_pred = pk - pc[:, None]
    d_true = tk - tc[:, None]
    return KeypointStats(
        keypoint_l1_m=float((pk - tk).abs().mean()),
        centre_vote_l1_m=float((pc[:, None] - tk).abs().mean()),
        spread=float(d_pred.norm(dim=-1).mean() / d_true.norm(dim=-1).mean().clamp_min(1e-12)),
        projection=float((d_pred * d_true).sum() / (d_true**2).sum().clamp_min(1e-24)),
        points=int(pred_keypoints.shape[0]),
    )
