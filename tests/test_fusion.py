"""Tests for mv6d.geometry.fusion on analytically ray-cast scenes (a ground plane and spheres)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mv6d.geometry.camera import (
    Intrinsics,
    backproject_pixels,
    in_image,
    look_at,
    project_points,
    round_to_pixel,
    valid_depth_mask,
)
from mv6d.geometry.fusion import DepthView, FusedCloud, fuse_views, subsample_indices
from mv6d.geometry.normals import normals_from_depth
from mv6d.geometry.se3 import (
    compose,
    rotate_vectors,
    invert_transform,
    make_transform,
    rotvec_to_matrix,
    transform_points,
)

INTR = Intrinsics(fx=160.0, fy=160.0, cx=79.5, cy=59.5, width=160, height=120)
# World frame: ground plane z = 0 and two spheres resting on it (centre, radius), metres.
SPHERES = [(np.array([0.0, 0.0, 0.15]), 0.15), (np.array([0.25, -0.2, 0.1]), 0.1)]
EYES = [np.array([1.2, -0.9, 1.0]), np.array([-0.8, -1.1, 0.9]), np.array([0.3, 1.3, 1.1])]


def render_depth(T_world_cam: np.ndarray, intr: Intrinsics = INTR) -> np.ndarray:
    """Ray-cast the scene: (H, W) float32 depth in metres, 0 where a ray hits nothing."""
    v, u = np.mgrid[: intr.height, : intr.width].astype(np.float64)
    rays_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    d = rays_cam @ T_world_cam[:3, :3].T  # world directions; ray parameter s = depth
    o = T_world_cam[:3, 3]
    best = np.full(u.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_plane = -o[2] / d[..., 2]
    best = np.where(s_plane > 0, s_plane, best)
    for c, r in SPHERES:
        a = np.einsum("hwc,hwc->hw", d, d)
        b = 2.0 * d @ (o - c)
        disc = b * b - 4 * a * ((o - c) @ (o - c) - r * r)
        s = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        best = np.where((disc >= 0) & (s > 0) & (s < best), s, best)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def distance_to_scene(points_world: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to the nearest scene surface (plane or sphere)."""
    dist = np.abs(points_world[:, 2])
    for c, r in SPHERES:
        dist = np.minimum(dist, np.abs(np.linalg.norm(points_world - c, axis=1) - r))
    return dist


def scene_normals(points_world: np.ndarray) -> np.ndarray:
    """(N, 3) outward surface normal of the surface each point lies on."""
    normals = np.tile([0.0, 0.0, 1.0], (len(points_world), 1))
    for c, r in SPHERES:
        on = np.abs(np.linalg.norm(points_world - c, axis=1) - r) < 1e-4
        normals[on] = (points_world[on] - c) / r
    return normals


def coloured(shape: tuple[int, int], view: int) -> np.ndarray:
    """(H, W, 3) uint8 image that encodes (u, v, view) so provenance can be read back."""
    v, u = np.mgrid[: shape[0], : shape[1]]
    return np.stack([u % 256, v % 256, np.full_like(u, 40 * view)], -1).astype(np.uint8)


def make_views(poses, rgb: bool = False) -> list[DepthView]:
    return [
        DepthView(render_depth(T), INTR, T, rgb=coloured(INTR.shape, i) if rgb else None)
        for i, T in enumerate(poses)
    ]


POSES = [look_at(eye, np.array([0.05, -0.05, 0.1])) for eye in EYES]


def test_scene_renders_with_depth_everywhere():
    for T in POSES:
        depth = render_depth(T)
        assert np.all(depth > 0) and np.all(depth < 5)


def test_views_fuse_onto_the_scene_surface_in_the_reference_frame():
    cloud = fuse_views(make_views(POSES[:2]))
    np.testing.assert_allclose(cloud.T_ref_cam[0], np.eye(4), atol=1e-12)
    expected_T_ref_cam1 = invert_transform(POSES[0]) @ POSES[1]
    np.testing.assert_allclose(cloud.T_ref_cam[1], expected_T_ref_cam1, atol=1e-12)
    points_world = transform_points(POSES[0], cloud.points.astype(np.float64))
    assert distance_to_scene(points_world).max() < 2e-5
    # Where view 1 sees what view 0 sees, its points fall between view 0's samples.
    p0, p1 = (cloud.points[cloud.view_index == i] for i in (0, 1))
    uv, z = project_points(p1, INTR)
    seen = in_image(uv, z, INTR)
    pix = round_to_pixel(uv[seen])
    depth0 = render_depth(POSES[0])
    visible = np.abs(depth0[pix[:, 1], pix[:, 0]] - z[seen]) < 0.02
    assert visible.sum() > 0.5 * len(p1)
    nn, _ = cKDTree(p0).query(p1[seen][visible])
    footprint_m = 3.0 / INTR.fx  # one pixel at 3 m
    assert np.median(nn) < 0.5 * footprint_m and np.percentile(nn, 99) < 2 * footprint_m
    # A 5 cm vertical error in the pose of view 1 shows in both statistics.
    wrong = POSES[1].copy()
    wrong[:3, 3] += [0.0, 0.0, 0.05]
    views = [
        DepthView(render_depth(POSES[0]), INTR, POSES[0]),
        DepthView(render_depth(POSES[1]), INTR, wrong),
    ]
    p1_wrong = fuse_views(views).points[cloud.view_index == 1]
    nn_wrong, _ = cKDTree(p0).query(p1_wrong[seen][visible])
    assert np.median(nn_wrong) > 4 * np.median(nn)
    p1_wrong_world = transform_points(POSES[0], p1_wrong.astype(np.float64))
    assert np.median(distance_to_scene(p1_wrong_world)) > 0.03


def test_views_sharing_rays_fuse_to_identical_points():
    # Rotating a camera by 180 deg about its optical axis maps the pixel grid onto itself when the
    # principal point is the image centre, so both views sample exactly the same surface points.
    flip = make_transform(rotvec_to_matrix(np.array([0.0, 0.0, np.pi])), np.zeros(3))
    poses = [POSES[0], compose(POSES[0], flip)]
    cloud = fuse_views(make_views(poses))
    p0, p1 = (cloud.points[cloud.view_index == i] for i in (0, 1))
    assert len(p0) == len(p1)
    nn, _ = cKDTree(p0).query(p1)
    assert nn.max() < 1e-5


def test_provenance_reprojects_to_own_pixel_with_own_depth_colour_and_normal():
    views = make_views(POSES, rgb=True)
    cloud = fuse_views(views, points_per_view=2000, seed=3)
    assert len(cloud) == 6000 and cloud.n_views == 3
    np.testing.assert_array_equal(cloud.view_index, np.repeat([0, 1, 2], 2000))
    for i, view in enumerate(views):
        sel = cloud.view_index == i
        T_cam_ref = invert_transform(cloud.T_ref_cam[i])
        p_cam = transform_points(T_cam_ref, cloud.points[sel].astype(np.float64))
        uv, z = project_points(p_cam, view.intrinsics)
        np.testing.assert_array_equal(round_to_pixel(uv), cloud.pixel_uv[sel])
        u, v = cloud.pixel_uv[sel].T
        np.testing.assert_allclose(z, view.depth[v, u], rtol=1e-5)
        np.testing.assert_array_equal(cloud.rgb[sel], view.rgb[v, u])
        # Normals: unit, facing the camera that saw the point, close to the analytic normal.
        n = cloud.normals[sel].astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
        cam_centre_ref = cloud.T_ref_cam[i, :3, 3]
        assert np.all(np.einsum("nc,nc->n", n, cam_centre_ref - cloud.points[sel]) > 0)
        n_world = n @ POSES[0][:3, :3].T
        p_world = transform_points(POSES[0], cloud.points[sel].astype(np.float64))
        cos = np.einsum("nc,nc->n", n_world, scene_normals(p_world))
        assert np.median(cos) > np.cos(np.radians(1.0))


def test_fused_cloud_does_not_depend_on_the_world_frame():
    G = make_transform(rotvec_to_matrix(np.array([0.3, -1.2, 0.7])), np.array([5.0, -2.0, 1.0]))
    views = make_views(POSES)
    moved = [DepthView(v.depth, v.intrinsics, G @ v.T_world_cam) for v in views]
    a = fuse_views(views, points_per_view=300)
    b = fuse_views(moved, points_per_view=300)
    np.testing.assert_allclose(a.points, b.points, atol=2e-5)
    np.testing.assert_allclose(a.T_ref_cam, b.T_ref_cam, atol=1e-9)
    np.testing.assert_array_equal(a.pixel_uv, b.pixel_uv)


def test_uint16_depth_matches_float_depth():
    depth_m = render_depth(POSES[0])
    raw = np.round(depth_m * 1000.0 / 0.5).astype(np.uint16)  # depth_scale 0.5 mm per unit
    a = fuse_views([DepthView(depth_m, INTR, POSES[0])])
    b = fuse_views([DepthView(raw, INTR, POSES[0], depth_scale_mm=0.5)])
    np.testing.assert_array_equal(a.pixel_uv, b.pixel_uv)
    np.testing.assert_allclose(b.points[:, 2], a.points[:, 2], atol=0.25e-3 + 1e-6)


def test_budget_padding_and_determinism():
    views = make_views(POSES[:2])
    # Only 3 x 3 pixels of view 1 have depth: the interior one gets a normal (8 neighbours are
    # valid around it), so with normals 1 point is available; without, all 9.
    sparse = np.zeros(INTR.shape, np.float32)
    sparse[50:53, 60:63] = render_depth(POSES[1])[50:53, 60:63]
    views[1] = DepthView(sparse, INTR, POSES[1])
    cloud = fuse_views(views, points_per_view=40, seed=7, with_normals=False)
    assert cloud.normals is None and len(cloud) == 80
    sel = cloud.view_index == 1
    block = {(u, v) for u in range(60, 63) for v in range(50, 53)}
    assert {tuple(p) for p in cloud.pixel_uv[sel]} == block
    # View 0 had enough points: drawn without replacement.
    assert len({tuple(p) for p in cloud.pixel_uv[~sel]}) == 40
    with_n = fuse_views(views, points_per_view=40, seed=7)
    only_centre = np.tile([61, 51], (40, 1))
    np.testing.assert_array_equal(with_n.pixel_uv[with_n.view_index == 1], only_centre)
    # Same seed: byte-identical; other seed: another sample.
    again = fuse_views(views, points_per_view=40, seed=7, with_normals=False)
    for field in ("points", "view_index", "pixel_uv", "T_ref_cam"):
        assert getattr(cloud, field).tobytes() == getattr(again, field).tobytes()
    other = fuse_views(views, points_per_view=40, seed=8, with_normals=False)
    assert not np.array_equal(other.pixel_uv[~sel], cloud.pixel_uv[~sel])


def reference_fuse(views: list[DepthView], points_per_view: int, seed: int, max_depth_m) -> dict:
    """The straightforward algorithm: the full normal map of every view, its finite pixels,
    the budget drawn from them, everything gathered at the drawn pixels."""
    T_ref_world = invert_transform(views[0].T_world_cam)
    streams = np.random.SeedSequence(seed).spawn(len(views))
    out = {"points": [], "normals": [], "uv": [], "rgb": []}
    for i, view in enumerate(views):
        T_ref_cam = compose(T_ref_world, view.T_world_cam)
        normals = normals_from_depth(view.depth, INTR)
        flat = np.flatnonzero(valid_depth_mask(view.depth, max_depth_m) & np.isfinite(normals[..., 0]))
        flat = flat[subsample_indices(len(flat), points_per_view, np.random.default_rng(streams[i]))]
        uv = np.stack([flat % INTR.width, flat // INTR.width], axis=1).astype(np.int32)
        out["points"].append(transform_points(T_ref_cam, backproject_pixels(view.depth, INTR, uv)))
        out["normals"].append(rotate_vectors(T_ref_cam[:3, :3], normals.reshape(-1, 3)[flat]))
        out["uv"].append(uv)
        out["rgb"].append(view.rgb.reshape(-1, 3)[flat])
    return {k: np.concatenate(v) for k, v in out.items()}


@pytest.mark.parametrize("max_depth_m", [None, 1.7])
def test_budgeted_fusion_equals_the_full_normal_map_reference_bit_for_bit(max_depth_m):
    views = make_views(POSES, rgb=True)
    rng = np.random.default_rng(3)
    for view in views:
        view.depth[rng.random(INTR.shape) < 0.05] = 0.0  # holes, so some normals are undefined
    got = fuse_views(views, points_per_view=700, seed=11, max_depth_m=max_depth_m)
    ref = reference_fuse(views, 700, 11, max_depth_m)
    np.testing.assert_array_equal(got.pixel_uv, ref["uv"])
    np.testing.assert_array_equal(got.points, ref["points"].astype(np.float32))
    np.testing.assert_array_equal(got.normals, ref["normals"].astype(np.float32))
    np.testing.assert_array_equal(got.rgb, ref["rgb"])
    assert np.isfinite(got.normals).all()


def test_without_budget_keeps_every_valid_point_and_max_depth():
    views = make_views(POSES[:2])
    all_points = fuse_views(views, with_normals=False)
    assert len(all_points) == 2 * INTR.width * INTR.height
    with_normals = fuse_views(views)
    interior = 2 * (INTR.width - 2) * (INTR.height - 2)
    assert 0.95 * interior < len(with_normals) <= interior
    near = fuse_views(views, max_depth_m=1.6, with_normals=False)
    assert 0 < len(near) < len(all_points)
    for i in range(2):
        sel = near.view_index == i
        T_cam_ref = invert_transform(near.T_ref_cam[i])
        p_cam = transform_points(T_cam_ref, near.points[sel].astype(np.float64))
        assert p_cam[:, 2].max() <= 1.6 + 1e-6


def test_subsample_indices():
    rng = np.random.default_rng(0)
    idx = subsample_indices(100, 30, rng)
    assert idx.shape == (30,) and idx.dtype == np.int64
    assert len(np.unique(idx)) == 30 and idx.min() >= 0 and idx.max() < 100
    np.testing.assert_array_equal(idx, np.sort(idx))
    np.testing.assert_array_equal(subsample_indices(5, 5, rng), np.arange(5))
    padded = subsample_indices(4, 11, rng)
    assert padded.shape == (11,) and set(padded.tolist()) == {0, 1, 2, 3}
    # Uniform without replacement: every index has probability budget / n of being picked.
    counts = np.zeros(20)
    for _ in range(2000):
        counts[subsample_indices(20, 5, rng)] += 1
    np.testing.assert_allclose(counts / 2000, 0.25, atol=0.04)
    with pytest.raises(ValueError, match="n_available must be >= 1"):
        subsample_indices(0, 5, rng)
    with pytest.raises(ValueError, match="budget must be >= 1"):
        subsample_indices(5, 0, rng)
    with pytest.raises(ValueError, match="budget must be an integer, got 2.5"):
        subsample_indices(5, 2.5, rng)


def test_fuse_views_errors_name_the_view():
    views = make_views(POSES, rgb=True)
    with pytest.raises(ValueError, match="at least one DepthView"):
        fuse_views([])
    bad_pose = list(views)
    bad_pose[2] = DepthView(views[2].depth, INTR, 2.0 * POSES[2], rgb=views[2].rgb)
    with pytest.raises(ValueError, match=r"views\[2\]\.T_world_cam"):
        fuse_views(bad_pose)
    empty = list(views)
    empty[1] = DepthView(np.zeros(INTR.shape, np.float32), INTR, POSES[1], rgb=views[1].rgb)
    with pytest.raises(ValueError, match=r"views\[1\] has no valid depth pixels"):
        fuse_views(empty, points_per_view=10)
    assert len(fuse_views(empty)) > 0  # without a budget an empty view is allowed
    bad_rgb = list(views)
    bad_rgb[0] = DepthView(views[0].depth, INTR, POSES[0], rgb=views[0].rgb[:, :-1])
    with pytest.raises(ValueError, match=r"views\[0\]\.rgb must be uint8 of shape \(120, 160, 3\)"):
        fuse_views(bad_rgb)
    some_rgb = list(views)
    some_rgb[1] = DepthView(views[1].depth, INTR, POSES[1])
    with pytest.raises(ValueError, match=r"rgb is None for views \[1\]"):
        fuse_views(some_rgb)
    with pytest.raises(ValueError, match=r"views\[1\]\.depth is uint16, so depth_scale_mm"):
        fuse_views([views[0], DepthView(np.ones(INTR.shape, np.uint16), INTR, POSES[1])])
    with pytest.raises(ValueError, match=r"views\[0\]\.depth has shape \(60, 80\)"):
        fuse_views([DepthView(np.ones((60, 80), np.float32), INTR, POSES[0])])
    with pytest.raises(ValueError, match="points_per_view must be >= 1"):
        fuse_views(views, points_per_view=0)
    with pytest.raises(ValueError, match="points_per_view must be an integer"):
        fuse_views(views, points_per_view=100.0)
    with pytest.raises(ValueError, match=r"views\[0\] must be a DepthView"):
        fuse_views([POSES[0]])


def test_fused_cloud_validates_shapes():
    ok = dict(
        points=np.zeros((4, 3), np.float32),
        view_index=np.zeros(4, np.int64),
        pixel_uv=np.zeros((4, 2), np.int32),
        normals=None,
        rgb=None,
        T_ref_cam=np.eye(4)[None],
    )
    assert len(FusedCloud(**ok)) == 4
    cases = [
        (dict(points=np.zeros((4, 2))), r"points must have shape \(N, 3\)"),
        (dict(view_index=np.zeros(3, np.int64)), r"view_index must have shape \(4,\)"),
        (dict(view_index=np.ones(4, np.int64)), r"view_index must lie in \[0, 1\)"),
        (dict(pixel_uv=np.zeros((4, 2), np.float32)), r"pixel_uv must have a dtype like int32"),
        (dict(normals=np.zeros((4, 2), np.float32)), r"normals must have shape \(4, 3\)"),
        (dict(rgb=np.zeros((3, 3), np.uint8)), r"rgb must have shape \(4, 3\)"),
        (dict(T_ref_cam=np.eye(4)), r"T_ref_cam must have shape \(V, 4, 4\)"),
    ]
    for change, match in cases:
        with pytest.raises(ValueError, match=match):
            FusedCloud(**(ok | change))
