"""Tests for mv6d.geometry.camera: intrinsics, depth conversion, (back-)projection."""

import cv2
import numpy as np
import pytest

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
from mv6d.geometry.se3 import invert_transform, transform_points, validate_transform

SMALL = Intrinsics(fx=60.0, fy=55.0, cx=19.5, cy=14.0, width=40, height=30)


def random_depth(intr: Intrinsics, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.3, 3.0, size=(intr.height, intr.width)).astype(np.float32)


# --- Intrinsics -------------------------------------------------------------------------------


def test_intrinsics_K_and_from_K_round_trip():
    K = MVYCB_INTRINSICS.K
    np.testing.assert_array_equal(K, [[497.7778, 0, 320.0], [0, 497.7778, 240.0], [0, 0, 1]])
    assert Intrinsics.from_K(K, 640, 480) == MVYCB_INTRINSICS
    assert MVYCB_INTRINSICS.shape == (480, 640)
    assert isinstance(Intrinsics(1, 2, 3, 4, np.int64(5), 6).width, int)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(fx=0.0), r"Intrinsics\.fx must be > 0"),
        (dict(fy=-3.0), r"Intrinsics\.fy must be > 0"),
        (dict(fx=np.inf), r"Intrinsics\.fx must be a finite number"),
        (dict(cx=np.nan), r"Intrinsics\.cx must be a finite number"),
        (dict(width=0), r"Intrinsics\.width must be a positive integer"),
        (dict(height=480.5), r"Intrinsics\.height must be a positive integer"),
        (dict(width=True), r"Intrinsics\.width must be a positive integer"),
    ],
)
def test_intrinsics_validation(kwargs, match):
    args = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480) | kwargs
    with pytest.raises(ValueError, match=match):
        Intrinsics(**args)


def test_from_K_rejects_skew_and_bad_shape():
    K = SMALL.K
    K[0, 1] = 0.5
    with pytest.raises(ValueError, match="no skew"):
        Intrinsics.from_K(K, 40, 30)
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\), got \(3, 4\)"):
        Intrinsics.from_K(np.zeros((3, 4)), 40, 30)


# --- depth_to_metres --------------------------------------------------------------------------


def test_depth_to_metres_uint16_scaling():
    raw = np.array([[0, 1000], [1234, 65535]], dtype=np.uint16)
    np.testing.assert_allclose(depth_to_metres(raw, depth_scale_mm=1.0), raw / 1000.0, rtol=1e-6)
    # BOP: value * depth_scale = millimetres, e.g. depth_scale 0.1 -> 10 units per mm.
    out = depth_to_metres(raw, depth_scale_mm=0.1)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, raw * 0.1 / 1000.0, rtol=1e-6)
    assert out[0, 0] == 0.0


def test_depth_to_metres_float_is_metres_and_copied():
    d = np.array([[0.5, 1.5]], dtype=np.float64)
    out = depth_to_metres(d)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, d.astype(np.float32))
    out[0, 0] = 9.0
    assert d[0, 0] == 0.5


@pytest.mark.parametrize(
    "depth, scale, match",
    [
        (np.ones((2, 2), np.float32), 1.0, "depth_scale_mm must be None"),
        (np.ones((2, 2), np.uint16), None, "depth_scale_mm .* is required"),
        (np.ones((2, 2), np.uint16), 0.0, "depth_scale_mm must be a finite number > 0"),
        (np.ones((2, 2), np.int32), 1.0, "floating point .* or uint16 .* got dtype int32"),
        (np.ones((2, 2), np.uint8), 1.0, "got dtype uint8"),
        (np.ones((2, 2, 1), np.float32), None, r"depth must have shape \(H, W\), got \(2, 2, 1\)"),
    ],
)
def test_depth_to_metres_rejects_bad_input(depth, scale, match):
    with pytest.raises(ValueError, match=match):
        depth_to_metres(depth, scale)


# --- back-projection --------------------------------------------------------------------------


def test_backproject_matches_inverse_K():
    depth = random_depth(SMALL)
    points, uv = backproject_depth(depth, SMALL)
    assert points.dtype == np.float32 and uv.dtype == np.int32
    assert points.shape == (SMALL.width * SMALL.height, 3)
    # Reference: p = z K^-1 [u, v, 1]^T, pixel by pixel.
    v, u = np.mgrid[: SMALL.height, : SMALL.width]
    homog = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=0)
    expected = (np.linalg.inv(SMALL.K) @ homog * depth.ravel()).T
    np.testing.assert_allclose(points, expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(uv, np.stack([u.ravel(), v.ravel()], axis=1))


def test_backproject_then_project_is_identity_on_pixels():
    depth = random_depth(MVYCB_INTRINSICS, seed=1)
    points, uv = backproject_depth(depth, MVYCB_INTRINSICS)
    uv_proj, z = project_points(points, MVYCB_INTRINSICS)
    assert np.all(in_image(uv_proj, z, MVYCB_INTRINSICS))
    np.testing.assert_allclose(uv_proj, uv, atol=1e-3)
    np.testing.assert_array_equal(round_to_pixel(uv_proj), uv)
    np.testing.assert_allclose(z, depth[uv[:, 1], uv[:, 0]], rtol=1e-6)


def test_plane_depth_map_gives_points_on_the_plane():
    # Plane n . p = d in the camera frame; along the ray r(u, v) = K^-1 [u, v, 1] the depth is
    # z = d / (n . r).
    n = np.array([0.2, -0.3, -1.0])
    n /= np.linalg.norm(n)
    d = -1.2
    v, u = np.mgrid[: SMALL.height, : SMALL.width]
    rays = np.stack([(u - SMALL.cx) / SMALL.fx, (v - SMALL.cy) / SMALL.fy, np.ones(u.shape)], -1)
    depth = d / (rays @ n)
    assert np.all(depth > 0)
    points, _ = backproject_depth(depth.astype(np.float32), SMALL)
    np.testing.assert_allclose(points.astype(np.float64) @ n, d, atol=1e-5)


def test_backproject_drops_invalid_depth():
    depth = np.full((SMALL.height, SMALL.width), 1.0, dtype=np.float32)
    bad = {(0, 0): 0.0, (1, 2): -1.0, (3, 4): np.nan, (5, 6): np.inf, (7, 8): -np.inf, (9, 9): 5.0}
    for (row, col), value in bad.items():
        depth[row, col] = value
    points, uv = backproject_depth(depth, SMALL, max_depth_m=4.0)
    assert len(points) == depth.size - len(bad)
    assert np.all(np.isfinite(points)) and np.all(points[:, 2] == 1.0)
    dropped = {(int(r), int(c)) for r, c in bad}
    kept = {(int(row), int(col)) for col, row in uv}
    assert not dropped & kept
    # max_depth_m is inclusive, and without it the far pixel is kept.
    assert len(backproject_depth(depth, SMALL, max_depth_m=5.0)[0]) == depth.size - len(bad) + 1
    assert len(backproject_depth(depth, SMALL)[0]) == depth.size - len(bad) + 1
    # Every pixel invalid: empty outputs with the right shapes.
    points, uv = backproject_depth(np.zeros_like(depth), SMALL)
    assert points.shape == (0, 3) and uv.shape == (0, 2)


def test_backproject_grid_matches_backproject_depth():
    depth = random_depth(SMALL, seed=2)
    depth[3, 5] = 0.0
    grid = backproject_grid(depth, SMALL)
    assert grid.shape == (SMALL.height, SMALL.width, 3)
    assert np.all(np.isnan(grid[3, 5]))
    points, uv = backproject_depth(depth, SMALL)
    np.testing.assert_allclose(grid[uv[:, 1], uv[:, 0]], points, rtol=1e-6)


def test_backproject_pixels_and_valid_mask():
    depth = random_depth(SMALL, seed=5)
    depth[::3, ::4] = 0.0
    mask = valid_depth_mask(depth, max_depth_m=2.5)
    np.testing.assert_array_equal(mask, (depth > 0) & (depth <= 2.5))
    points, uv = backproject_depth(depth, SMALL, max_depth_m=2.5)
    np.testing.assert_array_equal(uv[:, ::-1], np.argwhere(mask))
    pick = np.random.default_rng(6).choice(len(uv), 50, replace=False)
    np.testing.assert_array_equal(backproject_pixels(depth, SMALL, uv[pick]), points[pick])
    assert backproject_pixels(depth, SMALL, np.zeros((0, 2), np.int64)).shape == (0, 3)
    with pytest.raises(ValueError, match=r"pixels_uv must lie inside the 40 x 30 image"):
        backproject_pixels(depth, SMALL, np.array([[40, 0]]))
    with pytest.raises(ValueError, match=r"pixels_uv must lie inside"):
        backproject_pixels(depth, SMALL, np.array([[0, -1]]))
    with pytest.raises(ValueError, match=r"pixels_uv must be an integer array of shape \(N, 2\)"):
        backproject_pixels(depth, SMALL, np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="max_depth_m must be > 0 or None"):
        valid_depth_mask(depth, max_depth_m=-1.0)


def test_backproject_rejects_bad_input():
    with pytest.raises(ValueError, match=r"depth_m must have shape \(height, width\) = \(30, 40\)"):
        backproject_depth(np.ones((40, 30), np.float32), SMALL)
    with pytest.raises(ValueError, match="convert uint16 depth with depth_to_metres"):
        backproject_depth(np.ones((30, 40), np.uint16), SMALL)
    with pytest.raises(ValueError, match="max_depth_m must be > 0"):
        backproject_depth(np.ones((30, 40), np.float32), SMALL, max_depth_m=0.0)
    with pytest.raises(ValueError, match="intrinsics must be an Intrinsics"):
        backproject_depth(np.ones((30, 40), np.float32), SMALL.K)
    with pytest.raises(ValueError, match=r"depth_m must have shape"):
        backproject_grid(np.ones((30, 41), np.float32), SMALL)


# --- projection -------------------------------------------------------------------------------


def test_project_points_matches_opencv():
    rng = np.random.default_rng(3)
    points = rng.uniform([-1, -1, 0.5], [1, 1, 3], size=(100, 3))
    uv, z = project_points(points, MVYCB_INTRINSICS)
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), MVYCB_INTRINSICS.K, None)
    np.testing.assert_allclose(uv, expected[:, 0], atol=1e-9)
    np.testing.assert_array_equal(z, points[:, 2])
    batched_uv, batched_z = project_points(points.reshape(4, 25, 3), MVYCB_INTRINSICS)
    np.testing.assert_array_equal(batched_uv.reshape(100, 2), uv)
    assert batched_z.shape == (4, 25)
    with pytest.raises(ValueError, match=r"points_cam must have shape \(\.\.\., N, 3\)"):
        project_points(np.zeros((5, 2)), MVYCB_INTRINSICS)


def test_in_image_edges_and_behind_camera():
    W, H = SMALL.width, SMALL.height
    uv = np.array(
        [[-0.5, 0.0], [-0.51, 0.0], [W - 0.5, 0], [W - 0.51, 0], [0, H - 0.5], [0, H - 0.51],
         [10, 10], [10, 10], [10, 10], [np.nan, 3]]
    )  # fmt: skip
    z = np.array([1, 1, 1, 1, 1, 1, 1, -1, 0, 1.0])
    expected = [True, False, False, True, False, True, True, False, False, False]
    np.testing.assert_array_equal(in_image(uv, z, SMALL), expected)
    np.testing.assert_array_equal(round_to_pixel(uv[[0, 3, 5]]), [[0, 0], [W - 1, 0], [0, H - 1]])
    with pytest.raises(ValueError, match=r"uv must have shape \(\.\.\., N, 2\)"):
        in_image(uv, z[:-1], SMALL)


def test_points_behind_camera_are_masked():
    points = np.array([[0.1, 0.1, -1.0], [0.0, 0.0, 0.0], [0.01, 0.02, 1.0]])
    uv, z = project_points(points, SMALL)
    np.testing.assert_array_equal(in_image(uv, z, SMALL), [False, False, True])


def test_project_world_points_and_look_at():
    eye = np.array([1.0, -2.0, 1.5])
    target = np.array([0.1, 0.2, 0.3])
    T_world_cam = look_at(eye, target)
    validate_transform(T_world_cam)
    np.testing.assert_allclose(T_world_cam[:3, 3], eye)
    # The target lies on the optical axis: it projects to the principal point.
    uv, z = project_world_points(target[None], T_world_cam, MVYCB_INTRINSICS)
    np.testing.assert_allclose(uv[0], [MVYCB_INTRINSICS.cx, MVYCB_INTRINSICS.cy], atol=1e-9)
    np.testing.assert_allclose(z[0], np.linalg.norm(target - eye))
    # World up (+z) appears up in the image (smaller v) and the image x axis is horizontal.
    uv_up, _ = project_world_points((target + [0, 0, 0.1])[None], T_world_cam, MVYCB_INTRINSICS)
    assert uv_up[0, 1] < MVYCB_INTRINSICS.cy
    np.testing.assert_allclose(uv_up[0, 0], MVYCB_INTRINSICS.cx, atol=1e-9)
    assert abs(T_world_cam[2, 0]) < 1e-12
    # Same as transforming to the camera by hand.
    pts = np.random.default_rng(4).normal(size=(7, 3))
    pts_cam = transform_points(invert_transform(T_world_cam), pts)
    uv_ref, z_ref = project_points(pts_cam, MVYCB_INTRINSICS)
    uv_w, z_w = project_world_points(pts, T_world_cam, MVYCB_INTRINSICS)
    np.testing.assert_allclose(uv_w, uv_ref)
    np.testing.assert_allclose(z_w, z_ref)
    with pytest.raises(ValueError, match="parallel"):
        look_at(np.zeros(3), np.array([0, 0, 1.0]))
    with pytest.raises(ValueError, match="must differ"):
        look_at(np.ones(3), np.ones(3))
