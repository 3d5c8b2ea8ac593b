"""Geometry core: SE(3) and quaternions, pinhole cameras, normals, multi-view fusion.

Conventions (frames ``T_a_b`` maps b to a, OpenCV camera, metres, wxyz quaternions) are in
``mv6d/conventions.md``.
"""

from mv6d.geometry.camera import (
    MVYCB_INTRINSICS,
    Intrinsics,
    backproject_depth,
    backproject_grid,
    backproject_pixels,
    depth_to_metres,
    in_image,
    look_at,
    project_points,
    project_world_points,
    round_to_pixel,
    valid_depth_mask,
)
from mv6d.geometry.fusion import DepthView, FusedCloud, fuse_views, subsample_indices
from mv6d.geometry.normals import estimate_normals, normals_from_depth, normals_from_grid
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

__all__ = [
    "MVYCB_INTRINSICS",
    "DepthView",
    "FusedCloud",
    "Intrinsics",
    "backproject_depth",
    "backproject_grid",
    "backproject_pixels",
    "compose",
    "depth_to_metres",
    "estimate_normals",
    "fuse_views",
    "in_image",
    "invert_transform",
    "look_at",
    "make_transform",
    "matrix_to_quat_wxyz",
    "matrix_to_rotvec",
    "normals_from_depth",
    "normals_from_grid",
    "perturb_transform",
    "project_points",
    "project_world_points",
    "quat_wxyz_to_matrix",
    "rotate_vectors",
    "rotation_angle_rad",
    "rotvec_to_matrix",
    "round_to_pixel",
    "subsample_indices",
    "transform_points",
    "validate_rotation",
    "validate_transform",
    "valid_depth_mask",
]
