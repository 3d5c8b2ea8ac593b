"""MV6D: multi-view 6D pose estimation on RGB-D frames with a deep point-wise voting network.

Sub-packages, one per concern:
- ``mv6d.geometry``: cameras, SE(3), depth to points, multi-view fusion, normals.
- ``mv6d.pose``: keypoint selection, mean-shift voting, least-squares pose fitting.
- ``mv6d.metrics``: ADD, ADD-S, AUC and accuracy reports (YCB-Video protocol).
- ``mv6d.data``: object models, synthetic multi-view scenes, dataset loaders.

Conventions (frames, units, quaternions) are written down once in ``mv6d/conventions.md``.
"""

__version__ = "0.1.0"
