"""Tests for mv6d.geometry.normals against closed forms (planes, spheres) and a naive PCA twin."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mv6d.geometry.camera import Intrinsics, backproject_depth, backproject_grid
from mv6d.geometry.normals import (
    estimate_normals,
    normals_at_pixels,
    normals_defined,
    normals_from_depth,
    normals_from_grid,
)

INTR = Intrinsics(fx=150.0, fy=150.0, cx=79.5, cy=59.5, width=160, height=120)


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) rays K^-1 [u, v, 1] (z component 1), so a ray parameter equals the depth."""
    v, u = np.mgrid[: intr.height, : intr.width].astype(np.float64)
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)


def plane_depth(intr: Intrinsics, n: np.ndarray, d: float) -> np.ndarray:
    """Depth of the plane {p : n . p = d} along each pixel ray."""
    return d / (pixel_rays(intr) @ n)


def sphere_depth(intr: Intrinsics, centre: np.ndarray, radius: float) -> np.ndarray:
    """Depth of the near side of a sphere along each pixel ray (0 where the ray misses)."""
    r = pixel_rays(intr)
    a = np.einsum("hwc,hwc->hw", r, r)
    b = -2.0 * r @ centre
    c = centre @ centre - radius**2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    return np.where(hit, (-b - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a), 0.0)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("...c,...c->...", a, b)
    cos = cos / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def naive_normals_from_depth(depth_m: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Pixel-by-pixel twin of normals_from_depth (same central-difference definition)."""
    H, W = depth_m.shape
    K_inv = np.linalg.inv(intr.K)

    def point(v, u):
        z = depth_m[v, u]
        return None if not (np.isfinite(z) and z > 0) else z * (K_inv @ np.array([u, v, 1.0]))

    out = np.full((H, W, 3), np.nan)
    for v in range(1, H - 1):
        for u in range(1, W - 1):
            pixels = [(v, u), (v, u - 1), (v, u + 1), (v - 1, u), (v + 1, u)]
            p, left, right, up, down = (point(*q) for q in pixels)
            if any(q is None for q in (p, left, right, up, down)):
                continue
            n = np.cross(down - up, right - left)
            n /= np.linalg.norm(n)
            out[v, u] = n if n @ p < 0 else -n
    return out


@pytest.mark.parametrize(
    "n_plane, d",
    [
        (np.array([0.0, 0.0, 1.0]), 1.0),  # fronto-parallel
        (np.array([0.3, -0.4, 1.0]), 1.5),  # tilted, normal pointing away from the camera
        (np.array([-0.5, 0.2, -1.0]), -0.8),  # tilted, normal pointing at the camera
    ],
)
def test_tilted_plane_gives_its_exact_normal(n_plane, d):
    n_plane = n_plane / np.linalg.norm(n_plane)
    depth = plane_depth(INTR, n_plane, d)
    assert np.all(depth > 0)
    normals = normals_from_depth(depth, INTR)
    assert normals.shape == (INTR.height, INTR.width, 3) and normals.dtype == np.float32
    inner = normals[1:-1, 1:-1]
    # The normal facing the camera (origin): sign chosen so that dot(n, -p) > 0, i.e. -sign(d) n.
    expected = -np.sign(d) * n_plane
    # Exact up to float32 rounding (the normals are computed in float32).
    np.testing.assert_allclose(inner, np.broadcast_to(expected, inner.shape), atol=5e-5)
    # Border pixels have no central difference.
    assert np.all(np.isnan(normals[0])) and np.all(np.isnan(normals[-1]))
    assert np.all(np.isnan(normals[:, 0])) and np.all(np.isnan(normals[:, -1]))


def test_sphere_gives_radial_normals():
    centre = np.array([0.05, -0.03, 1.0])
    radius = 0.3
    depth = sphere_depth(INTR, centre, radius)
    normals = normals_from_depth(depth, INTR)
    grid = backproject_grid(depth, INTR)
    radial = (grid - centre) / radius
    finite = np.all(np.isfinite(normals), axis=-1)
    hit = depth > 0
    assert finite.sum() > 0.9 * hit.sum() - 2 * (INTR.width + INTR.height)
    # Pixels off the sphere or next to its silhouette have no normal.
    assert not np.any(finite & ~hit)
    err = angle_deg(normals[finite], radial[finite])
    # Away from grazing angles (dot(n, view ray) > 0.3) the central difference is accurate.
    view = -grid[finite] / np.linalg.norm(grid[finite], axis=-1, keepdims=True)
    frontal = np.einsum("nc,nc->n", radial[finite], view) > 0.3
    assert np.median(err) < 0.05
    assert err[frontal].max() < 0.5


def test_matches_naive_twin_on_bumpy_depth_with_holes():
    intr = Intrinsics(fx=40.0, fy=42.0, cx=11.0, cy=8.5, width=24, height=18)
    rng = np.random.default_rng(0)
    v, u = np.mgrid[: intr.height, : intr.width]
    depth = 1.0 + 0.05 * np.sin(u / 3.0) * np.cos(v / 2.0) + 0.002 * rng.normal(size=u.shape)
    depth[rng.random(u.shape) < 0.08] = 0.0
    depth[4, 7] = np.nan
    depth[10, 3] = -1.0
    got = normals_from_depth(depth, intr)
    expected = naive_normals_from_depth(depth, intr)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    ok = ~np.isnan(expected)
    np.testing.assert_allclose(got[ok], expected[ok], atol=1e-5)
    # Every defined normal is unit length and faces the camera.
    grid = backproject_grid(depth, intr)
    defined = np.all(np.isfinite(got), axis=-1)
    np.testing.assert_allclose(np.linalg.norm(got[defined], axis=-1), 1.0, atol=1e-6)
    assert np.all(np.einsum("nc,nc->n", got[defined], -grid[defined]) > 0)


def awkward_depth(intr: Intrinsics, seed: int) -> np.ndarray:
    """Bumpy depth with holes (0, NaN, negative, inf), an empty band along the top and left
    (so the valid box is smaller than the image) and a patch of depths so tiny that the cross
    products underflow (degenerate normals next to defined ones)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[: intr.height, : intr.width]
    depth = 1.0 + 0.05 * np.sin(u / 3.0) * np.cos(v / 2.0) + 0.002 * rng.normal(size=u.shape)
    depth[rng.random(u.shape) < 0.08] = 0.0
    depth[:3] = 0.0
    depth[:, :2] = 0.0
    depth[4, 7], depth[10, 3], depth[12, 9] = np.nan, -1.0, np.inf
    depth[6:12, 12:20] = 10.0 ** rng.uniform(-12.0, -10.0, size=(6, 8))
    return depth


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_defined_mask_and_per_pixel_normals_equal_the_full_map_bit_for_bit(seed):
    intr = Intrinsics(fx=40.0, fy=42.0, cx=11.0, cy=8.5, width=24, height=18)
    depth = awkward_depth(intr, seed)
    full = normals_from_depth(depth, intr)
    defined = np.isfinite(full[..., 0])
    patch = defined[7:11, 13:19]
    assert patch.any() and not patch.all()  # the tiny patch has degenerate and defined normals
    np.testing.assert_array_equal(normals_defined(depth, intr), defined)
    # Independent twin: the defined normals are the naive pixel-by-pixel ones (off the patch,
    # where float64 and float32 agree on which cross products vanish).
    naive = naive_normals_from_depth(depth, intr)
    away = defined.copy()
    away[5:13, 11:21] = False
    np.testing.assert_allclose(full[away], naive[away], atol=1e-5)
    # Every pixel, border ones included, in a shuffled order with repeats.
    v, u = np.mgrid[: intr.height, : intr.width]
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    uv = np.concatenate([uv, uv[:50]])[np.random.default_rng(seed).permutation(len(uv) + 50)]
    got = normals_at_pixels(depth, intr, uv.astype(np.int32))
    assert got.dtype == np.float32 and got.shape == (len(uv), 3)
    np.testing.assert_array_equal(got, full[uv[:, 1], uv[:, 0]])  # NaNs in the same places


def test_defined_mask_and_per_pixel_normals_on_empty_and_tiny_maps():
    intr = Intrinsics(fx=40.0, fy=42.0, cx=11.0, cy=8.5, width=24, height=18)
    assert not normals_defined(np.zeros((18, 24)), intr).any()
    line = np.zeros((18, 24))
    line[5, :] = 1.0  # one row of depth: no pixel has four neighbours
    assert not normals_defined(line, intr).any()
    assert normals_at_pixels(line, intr, np.zeros((0, 2), dtype=np.int64)).shape == (0, 3)
    tiny = Intrinsics(fx=4.0, fy=4.0, cx=1.0, cy=0.5, width=3, height=2)
    assert not normals_defined(np.ones((2, 3)), tiny).any()
    assert np.isnan(normals_at_pixels(np.ones((2, 3)), tiny, [[1, 0], [1, 1]])).all()


def test_per_pixel_normals_reject_bad_pixels():
    depth = np.ones((INTR.height, INTR.width))
    with pytest.raises(ValueError, match=r"pixels_uv must be an integer array of shape \(N, 2\), got float64"):
        normals_at_pixels(depth, INTR, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"pixels_uv must be an integer array of shape \(N, 2\), got int64 \(4, 3\)"):
        normals_at_pixels(depth, INTR, np.zeros((4, 3), dtype=np.int64))
    with pytest.raises(ValueError, match=r"pixels_uv must lie inside the 160 x 120 image, got u in \[0, 160\]"):
        normals_at_pixels(depth, INTR, [[0, 0], [160, 5]])
    with pytest.raises(ValueError, match="must lie inside"):
        normals_at_pixels(depth, INTR, [[0, -1]])
    with pytest.raises(ValueError, match=r"depth_m must have shape \(height, width\)"):
        normals_defined(np.ones((3, 3)), INTR)
    with pytest.raises(ValueError, match="depth_m must be floating point metres"):
        normals_at_pixels(np.ones((INTR.height, INTR.width), dtype=np.uint16), INTR, [[1, 1]])


def test_grid_input_validation_and_tiny_images():
    with pytest.raises(ValueError, match=r"points_grid must have shape \(H, W, 3\), got \(4, 4\)"):
        normals_from_grid(np.zeros((4, 4)))
    assert np.all(np.isnan(normals_from_grid(np.ones((2, 5, 3)))))
    with pytest.raises(ValueError, match=r"depth_m must have shape \(height, width\)"):
        normals_from_depth(np.ones((3, 3)), INTR)


def naive_pca_normals(points: np.ndarray, viewpoint: np.ndarray, k: int) -> np.ndarray:
    """Smallest-eigenvalue eigenvector of each k-neighbourhood's covariance (scipy KD-tree)."""
    _, idx = cKDTree(points).query(points, k=k)
    out = np.empty_like(points)
    for i, nbrs in enumerate(idx):
        q = points[nbrs] - points[nbrs].mean(axis=0)
        n = np.linalg.eigh(q.T @ q)[1][:, 0]
        out[i] = n if n @ (viewpoint - points[i]) >= 0 else -n
    return out


def test_estimate_normals_matches_naive_pca_and_faces_viewpoint():
    rng = np.random.default_rng(1)
    # Noisy samples of a smooth height field, with a viewpoint above it.
    xy = rng.uniform(-0.5, 0.5, size=(1500, 2))
    z = 0.1 * np.sin(3 * xy[:, 0]) + 0.002 * rng.normal(size=1500)
    points = np.column_stack([xy, z])
    viewpoint = np.array([0.2, -0.1, 2.0])
    got = estimate_normals(points, viewpoint, k=20)
    assert got.shape == (1500, 3) and got.dtype == np.float32
    expected = naive_pca_normals(points, viewpoint, k=20)
    assert np.percentile(angle_deg(got, expected), 99) < 0.1
    assert np.all(np.einsum("nc,nc->n", got, viewpoint - points) >= 0)
    # Moving the viewpoint to the other side flips every normal.
    flipped = estimate_normals(points, np.array([0.0, 0.0, -2.0]), k=20)
    np.testing.assert_allclose(flipped, -got, atol=1e-6)


def test_both_estimators_agree_on_a_sphere_depth_map():
    centre = np.array([0.0, 0.02, 0.9])
    depth = sphere_depth(INTR, centre, 0.35)
    points, uv = backproject_depth(depth, INTR)
    grid_normals = normals_from_depth(depth, INTR)[uv[:, 1], uv[:, 0]]
    knn_normals = estimate_normals(points, np.zeros(3), k=30)
    ok = np.all(np.isfinite(grid_normals), axis=1)
    err = angle_deg(grid_normals[ok], knn_normals[ok])
    assert np.median(err) < 0.5
    assert np.percentile(err, 95) < 3.0
    # Both face the camera at the origin.
    assert np.all(np.einsum("nc,nc->n", knn_normals, -points) >= 0)
    assert np.all(np.einsum("nc,nc->n", grid_normals[ok], -points[ok]) > 0)


def test_estimate_normals_rejects_bad_input():
    pts = np.random.default_rng(2).normal(size=(10, 3))
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\), got \(10, 2\)"):
        estimate_normals(pts[:, :2], np.zeros(3))
    with pytest.raises(ValueError, match="at least 3 points"):
        estimate_normals(pts[:2], np.zeros(3))
    with pytest.raises(ValueError, match="points must be finite"):
        estimate_normals(np.vstack([pts, [np.nan, 0, 0]]), np.zeros(3))
    with pytest.raises(ValueError, match=r"viewpoint must be a finite \(3,\) vector"):
        estimate_normals(pts, np.zeros(2))
    with pytest.raises(ValueError, match="k must be an integer >= 3"):
        estimate_normals(pts, np.zeros(3), k=2)
