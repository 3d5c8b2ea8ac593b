"""Pose core: object keypoints (FPS), batched mean-shift voting, least-squares rigid fitting.

- :mod:`mv6d.pose.keypoints`: 8 FPS surface keypoints + the bounding-box centre (last), numpy.
- :mod:`mv6d.pose.meanshift`: densest Gaussian mean-shift mode of many vote sets at once, torch.
- :mod:`mv6d.pose.fit`: weighted Kabsch/Umeyama ``(R, t)`` with ``dst ~ R src + t``, numpy.
"""

from mv6d.pose.fit import fit_rigid_transform
from mv6d.pose.keypoints import (
    bbox_centre,
    farthest_point_sampling,
    farthest_point_sampling_naive,
    object_keypoints,
)
from mv6d.pose.meanshift import MeanShiftResult, NaiveMeanShiftResult, mean_shift, mean_shift_naive

__all__ = [
    "MeanShiftResult",
    "NaiveMeanShiftResult",
    "bbox_centre",
    "farthest_point_sampling",
    "farthest_point_sampling_naive",
    "fit_rigid_transform",
    "mean_shift",
    "mean_shift_naive",
    "object_keypoints",
]
