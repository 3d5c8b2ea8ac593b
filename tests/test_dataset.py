"""MultiViewDataset on tiny ray-cast scenes (spheres and boxes on a floor) written with save_scene.

The helpers at the top (shapes, ray caster, scene builder) are also used by test_bop_reader.py.
Independent references: the analytic shapes (a point labelled as a sphere lies at its radius
from the sphere's centre), plain numpy 4x4 algebra with ``np.linalg.inv``, and the masks of the
in-memory records.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from torch.utils.data import DataLoader

from mv6d.data import format as fmt
from mv6d.data.camera_noise import CameraPoseNoise
from mv6d.data.augment import AugmentConfig
from mv6d.data.dataset import LoaderConfig, MultiViewDataset, build_sample, collate_multiview
from mv6d.data.seeds import sample_seed_sequence
from mv6d.data.objects import NUM_CLASSES, keypoints_by_obj_id, label_of_obj_id
from mv6d.data.models import ObjectModel
from mv6d.data.views import ViewCountBatchSampler, training_view_lists
from mv6d.geometry.camera import Intrinsics, look_at
from mv6d.geometry.normals import normals_from_depth
from mv6d.geometry.se3 import make_transform, rotvec_to_matrix

INTR = Intrinsics(75.0, 75.0, 39.5, 29.5, 80, 60)
FLOOR_RADIUS_M = 0.4


# -- synthetic scenes ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sphere:
    """A sphere centred at its frame's origin; keypoints on its surface, centre last."""

    obj_id: int
    radius_m: float

    def keypoints(self) -> np.ndarray:
        d = np.vstack([np.eye(3), -np.eye(3), [[1, 1, 1], [-1, -1, 1]]])
        return np.vstack([self.radius_m * d / np.linalg.norm(d, axis=1, keepdims=True), np.zeros((1, 3))])

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Ray parameter of the first hit of rays ``o + t d`` (object frame), inf for a miss."""
        b, a, c = d @ o, np.einsum("pi,pi->p", d, d), o @ o - self.radius_m**2
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc >= 0) & (t > 0), t, np.inf)

    def surface_residual(self, p_obj: np.ndarray) -> np.ndarray:
        return np.abs(np.linalg.norm(p_obj, axis=-1) - self.radius_m)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box centred at its frame's origin; keypoints = its 8 corners, centre last."""

    obj_id: int
    half_m: tuple[float, float, float]

    def keypoints(self) -> np.ndarray:
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * self.half_m
        return np.vstack([corners, np.zeros((1, 3))])

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        h = np.asarray(self.half_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - o) / d, (h - o) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((near <= far) & (near > 0), near, np.inf)

    def surface_residual(self, p_obj: np.ndarray) -> np.ndarray:
        return np.abs(np.max(np.abs(p_obj) / self.half_m, axis=-1) - 1.0) * min(self.half_m)


def ring_cameras(n: int, distance_m: float = 0.6, elevation_deg: float = 45.0, az0_deg: float = 0.0) -> np.ndarray:
    """``(n, 4, 4)`` cameras on a circle around the origin, looking at (0, 0, 0.03)."""
    target = np.array([0.0, 0.0, 0.03])
    e = np.radians(elevation_deg)
    out = []
    for i in range(n):
        a = np.radians(az0_deg) + 2 * np.pi * i / n
        eye = target + distance_m * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        out.append(look_at(eye, target))
    return np.stack(out)


def render(shapes, T_world_obj, T_world_cam, intr: Intrinsics = INTR):
    """Ray-cast the shapes and a floor disc (z = 0): rgb, depth (z along the optical axis), masks."""
    V, K, H, W = len(T_world_cam), len(shapes), intr.height, intr.width
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    # Rays with camera-frame z = 1, so the ray parameter of a hit is its depth.
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones((H, W))], -1).reshape(-1, 3)
    rgb = np.zeros((V, H, W, 3), np.uint8)
    depth = np.zeros((V, H, W), np.float32)
    full = np.zeros((V, K, H, W), bool)
    visib = np.zeros((V, K, H, W), bool)
    for i, Tc in enumerate(T_world_cam):
        d_w, o_w = rays @ Tc[:3, :3].T, Tc[:3, 3]
        ts = [s.intersect(To[:3, :3].T @ (o_w - To[:3, 3]), d_w @ To[:3, :3]) for s, To in zip(shapes, T_world_obj)]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = -o_w[2] / d_w[:, 2]
        on_disc = np.linalg.norm(o_w[:2] + t_floor[:, None] * d_w[:, :2], axis=1) < FLOOR_RADIUS_M
        ts.append(np.where((t_floor > 0) & on_disc, t_floor, np.inf))
        T = np.stack(ts)
        near = np.argmin(T, axis=0)
        t = T[near, np.arange(T.shape[1])]
        hit = np.isfinite(t)
        depth[i] = np.where(hit, t, 0).reshape(H, W)
        p = o_w + np.where(hit, t, 0)[:, None] * d_w
        colour = np.repeat(90 + 60 * ((np.floor(p[:, :1] / 0.05) + np.floor(p[:, 1:2] / 0.05)) % 2), 3, axis=1)
        for k in range(K):
            full[i, k] = np.isfinite(T[k]).reshape(H, W)
            visib[i, k] = (hit & (near == k)).reshape(H, W)
            base = np.array([(37 * (k + 1)) % 200 + 40, (91 * (k + 1)) % 200 + 40, (53 * (k + 3)) % 200 + 40])
            stripes = 0.7 + 0.3 * (np.sin(p[:, 2:3] * 200) > 0)
            colour[near == k] = (base * stripes)[near == k]
        colour[~hit] = 0
        rgb[i] = colour.reshape(H, W, 3).astype(np.uint8)
    return rgb, depth, full, visib


SHAPES = (Sphere(7, 0.015), Sphere(1, 0.05), Box(2, (0.04, 0.03, 0.025)), Sphere(5, 0.03), Sphere(9, 0.025))
"""obj 7 sits inside box 2 (never visible; listed first so that its full mask, which covers
box pixels, would win if labels were read from full masks); obj 9 is outside the view of camera 2
of ``ring_cameras(3)``."""
POSES = np.stack(
    [
        make_transform(rotvec_to_matrix([0.4, -0.2, 0.9]), [0.12, 0.02, 0.025]),
        make_transform(np.eye(3), [0.0, 0.0, 0.05]),
        make_transform(rotvec_to_matrix([0, 0, 0.5]), [0.12, 0.02, 0.025]),
        make_transform(rotvec_to_matrix([0.3, 0.2, 0.1]), [-0.10, 0.08, 0.03]),
        make_transform(rotvec_to_matrix([1.0, 0.0, 0.0]), [-0.05, -0.30, 0.025]),
    ]
)
BALL = 1
"""Index of the big sphere (obj 1, at the centre, seen by every camera) in ``SHAPES``."""
KEYPOINTS = {s.obj_id: s.keypoints() for s in SHAPES}


def make_record(scene_id: int, shapes=SHAPES, poses=POSES, T_world_cam=None, nominal=None) -> fmt.SceneRecord:
    T_world_cam = ring_cameras(3) if T_world_cam is None else T_world_cam
    rgb, depth, full, visib = render(shapes, poses, T_world_cam)
    return fmt.SceneRecord(
        scene_id=scene_id,
        intrinsics=INTR,
        rgb=rgb,
        depth_m=depth,
        T_world_cam=T_world_cam,
        T_world_cam_nominal=nominal,
        obj_ids=np.array([s.obj_id for s in shapes]),
        T_world_obj=np.asarray(poses),
        masks_visib=visib,
        masks_full=full,
    )


def nudged(T_world_cam: np.ndarray, view: int) -> np.ndarray:
    """The camera poses with one of them moved by 2 cm and turned by about 1.7 degrees."""
    out = T_world_cam.copy()
    out[view] = out[view] @ make_transform(rotvec_to_matrix([0.02, -0.01, 0.015]), [0.02, -0.01, 0.0])
    return out


def _shift_x(dx_m: float) -> np.ndarray:
    """Added to a pose, moves it by ``dx_m`` along world x."""
    s = np.zeros((4, 4))
    s[0, 3] = dx_m
    return s


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Dataset root: scene 0 (nominal pose of camera 1 off), 1 (3 objects, no nominal poses),
    9 (test split, nominal pose of camera 0 off)."""
    root = tmp_path_factory.mktemp("mvycb")
    cams = ring_cameras(3)
    records = {
        0: make_record(0, nominal=nudged(cams, 1)),
        1: make_record(1, shapes=SHAPES[:3], poses=POSES[:3] + _shift_x(0.01)),
        9: make_record(9, nominal=nudged(cams, 0)),
    }
    for sid, rec in records.items():
        fmt.save_scene(fmt.scene_dir(root, sid), rec)
    fmt.save_split_json(root)
    return root, records


def _dataset(root: Path, cfg: LoaderConfig, split="train", view_lists=((0, 1, 2),), **kw) -> MultiViewDataset:
    return MultiViewDataset(root, split, KEYPOINTS, list(view_lists), cfg, **kw)


def _item(ds: MultiViewDataset, scene_id: int, view_list) -> int:
    return ds.items.index((scene_id, tuple(view_list)))


ALL_POINTS = LoaderConfig(points_per_view=None)


# -- targets and labels -------------------------------------------------------------------------


def test_targets_point_to_the_true_centre_and_keypoints(data):
    root, records = data
    rec = records[0]
    s = _dataset(root, ALL_POINTS)[_item(_dataset(root, ALL_POINTS), 0, (0, 1, 2))]
    T_ref_world = np.linalg.inv(rec.T_world_cam[0])
    points = s.points.numpy().astype(np.float64)
    inst = s.instance.numpy()
    assert (inst >= 0).sum() > 500
    for k, shape in enumerate(SHAPES):
        T_ref_obj = T_ref_world @ rec.T_world_obj[k]
        np.testing.assert_allclose(s.T_ref_obj[k].numpy(), T_ref_obj, atol=1e-6)
        on = inst == k
        if not on.any():
            continue
        # The points labelled k lie on shape k's surface (depth stored to 0.1 mm).
        p_obj = (np.linalg.inv(T_ref_obj) @ np.c_[points[on], np.ones(on.sum())].T).T[:, :3]
        assert shape.surface_residual(p_obj).max() < 2e-4
        kp_ref = (T_ref_obj @ np.c_[shape.keypoints(), np.ones(9)].T).T[:, :3]
        centre_votes = points[on] + s.centre_offsets[on].numpy()
        np.testing.assert_allclose(centre_votes, np.broadcast_to(kp_ref[8], centre_votes.shape), atol=2e-6)
        votes = points[on, None, :] + s.keypoint_offsets[on].numpy()
        np.testing.assert_allclose(votes, np.broadcast_to(kp_ref[:8], votes.shape), atol=2e-6)
        if isinstance(shape, Sphere):
            np.testing.assert_allclose(np.linalg.norm(s.centre_offsets[on].numpy(), axis=1), shape.radius_m, atol=2e-4)
    bg = inst < 0
    assert not s.centre_offsets[bg].any() and not s.keypoint_offsets[bg].any()
    for t in (s.points, s.normals, s.centre_offsets, s.keypoint_offsets, s.T_ref_obj, s.images, s.rgb_points):
        assert torch.isfinite(t).all()


def test_labels_match_the_visible_masks(data):
    root, records = data
    ds = _dataset(root, ALL_POINTS, view_lists=[(2, 0, 1), (1,)])
    for sid, vl in ((0, (2, 0, 1)), (0, (1,)), (1, (2, 0, 1))):
        rec = records[sid]
        s = ds[_item(ds, sid, vl)]
        cams = np.asarray(vl)[s.view_index.numpy()]
        u, v = s.pixel_uv[:, 0].numpy(), s.pixel_uv[:, 1].numpy()
        expected = np.zeros(len(u), dtype=np.int64)
        for k, obj_id in enumerate(rec.obj_ids):
            expected[rec.masks_visib[cams, k, v, u]] = label_of_obj_id(obj_id)
        np.testing.assert_array_equal(s.labels.numpy(), expected)
        assert s.labels.max() < NUM_CLASSES
        # instance and labels agree; visible = "has a point"
        inst = s.instance.numpy()
        np.testing.assert_array_equal(inst >= 0, expected > 0)
        np.testing.assert_array_equal(s.obj_ids.numpy()[inst[inst >= 0]], s.labels.numpy()[inst >= 0])
        np.testing.assert_array_equal(s.visible.numpy(), [np.any(inst == k) for k in range(len(rec.obj_ids))])
        # Point colours are the image colours at their pixels.
        np.testing.assert_array_equal(s.rgb_points.numpy(), s.images.numpy()[s.view_index.numpy(), :, v, u])


def test_label_images_sample_the_visible_masks_at_block_centres(data):
    root, records = data
    stride = 4
    ds = _dataset(root, replace(ALL_POINTS, label_image_stride=stride), view_lists=[(2, 0, 1)])
    for sid in (0, 1):
        rec = records[sid]
        s = ds[_item(ds, sid, (2, 0, 1))]
        h, w = INTR.height // stride, INTR.width // stride
        assert s.label_images.shape == (3, h, w) and s.label_images.dtype == torch.int64
        # independently: a per-pixel loop over the masks of each listed camera
        for i, cam in enumerate((2, 0, 1)):
            expected = np.zeros((h, w), dtype=np.int64)
            for r in range(h):
                for c in range(w):
                    for k in range(len(rec.obj_ids)):  # the first object of the list wins
                        if rec.masks_visib[cam, k, stride // 2 + stride * r, stride // 2 + stride * c]:
                            expected[r, c] = label_of_obj_id(rec.obj_ids[k])
                            break
            np.testing.assert_array_equal(s.label_images[i].numpy(), expected)
        assert len(np.unique(s.label_images.numpy())) > 2
        # the points that sit on block centres carry the label of their block
        u, v = s.pixel_uv[:, 0].numpy(), s.pixel_uv[:, 1].numpy()
        on = ((u - stride // 2) % stride == 0) & ((v - stride // 2) % stride == 0)
        assert on.sum() > 50
        got = s.label_images.numpy()[s.view_index.numpy()[on], v[on] // stride, u[on] // stride]
        np.testing.assert_array_equal(got, s.labels.numpy()[on])
    # none by default; stacked by collate; a mix is refused
    plain = _dataset(root, LoaderConfig(points_per_view=50), view_lists=[(0, 1)])
    labelled = _dataset(root, LoaderConfig(points_per_view=50, label_image_stride=8), view_lists=[(0, 1)])
    assert plain[0].label_images is None and collate_multiview([plain[0], plain[1]]).label_images is None
    batch = collate_multiview([labelled[0], labelled[1]])
    assert batch.label_images.shape == (2, 2, INTR.height // 8, INTR.width // 8)
    assert torch.equal(batch.to("cpu").label_images, batch.label_images)
    with pytest.raises(ValueError, match="label_images or none"):
        collate_multiview([plain[0], labelled[1]])
    with pytest.raises(ValueError, match="label_image_stride"):
        LoaderConfig(label_image_stride=-1)
    with pytest.raises(ValueError, match="exceeds"):
        _dataset(root, LoaderConfig(points_per_view=50, label_image_stride=10_000), view_lists=[(0,)])[0]


def test_objects_unseen_in_the_views_are_marked_invisible(data):
    root, records = data
    ds = _dataset(root, ALL_POINTS, view_lists=[(0, 1, 2), (2,), (1,)])
    ids = list(records[0].obj_ids)
    hidden, out_of_view_2 = ids.index(7), ids.index(9)
    all_views = ds[_item(ds, 0, (0, 1, 2))]
    assert not all_views.visible[hidden] and all_views.visible[out_of_view_2]
    only_2 = ds[_item(ds, 0, (2,))]
    assert not only_2.visible[hidden] and not only_2.visible[out_of_view_2]
    assert only_2.visible.sum() == len(ids) - 2
    assert (only_2.labels == label_of_obj_id(9)).sum() == 0
    # The ground truth of unseen objects is still given, finite.
    np.testing.assert_allclose(
        only_2.T_ref_obj[hidden].numpy(),
        np.linalg.inv(records[0].T_world_cam[2]) @ records[0].T_world_obj[hidden],
        atol=1e-6,
    )
    assert ds[_item(ds, 0, (1,))].visible[out_of_view_2]


# -- frames and poses ---------------------------------------------------------------------------


def _by_pixel(s) -> dict[tuple[int, int, int], int]:
    cams = np.asarray(s.view_list)[s.view_index.numpy()]
    return {(int(c), int(u), int(v)): i for i, (c, (u, v)) in enumerate(zip(cams, s.pixel_uv.numpy()))}


def test_reference_frame_is_the_first_view(data):
    root, records = data
    rec = records[0]
    ds = _dataset(root, ALL_POINTS, view_lists=[(0, 1, 2), (1, 2, 0)])
    a, b = ds[_item(ds, 0, (0, 1, 2))], ds[_item(ds, 0, (1, 2, 0))]
    T_b_a = np.linalg.inv(rec.T_world_cam[1]) @ rec.T_world_cam[0]
    index_a, index_b = _by_pixel(a), _by_pixel(b)
    assert index_a.keys() == index_b.keys()
    keys = sorted(index_a)
    ia, ib = [index_a[k] for k in keys], [index_b[k] for k in keys]
    pa = a.points.numpy()[ia].astype(np.float64)
    mapped = (T_b_a @ np.c_[pa, np.ones(len(pa))].T).T[:, :3]
    np.testing.assert_allclose(b.points.numpy()[ib], mapped, atol=2e-6)
    np.testing.assert_allclose(b.normals.numpy()[ib], a.normals.numpy()[ia] @ T_b_a[:3, :3].T, atol=1e-5)
    R_b_a = T_b_a[:3, :3]
    np.testing.assert_allclose(b.keypoint_offsets.numpy()[ib], a.keypoint_offsets.numpy()[ia] @ R_b_a.T, atol=2e-6)
    np.testing.assert_allclose(b.T_ref_obj.numpy(), T_b_a @ a.T_ref_obj.numpy().astype(np.float64), atol=1e-6)
    np.testing.assert_allclose(b.T_ref_cam_true[0].numpy(), np.eye(4), atol=1e-6)
    np.testing.assert_allclose(b.T_ref_cam_true.numpy(), T_b_a @ a.T_ref_cam_true.numpy()[[1, 2, 0]], atol=1e-6)


def _points_of_view(s, view_position: int) -> np.ndarray:
    return s.points.numpy()[s.view_index.numpy() == view_position]


@pytest.mark.parametrize("scene_id, nudged_view", [(0, 1), (9, 0)])
def test_nominal_poses_fuse_differently_exactly_where_they_differ(data, scene_id, nudged_view):
    root, records = data
    rec = records[scene_id]
    split = fmt.split_of(scene_id)
    true_ds = _dataset(root, ALL_POINTS, split=split)
    nom_ds = _dataset(root, ALL_POINTS, split=split, cameras="nominal")
    true, nom = true_ds[_item(true_ds, scene_id, (0, 1, 2))], nom_ds[_item(nom_ds, scene_id, (0, 1, 2))]
    # Same pixels (the subsampling does not depend on the poses), so points compare one to one.
    np.testing.assert_array_equal(true.pixel_uv.numpy(), nom.pixel_uv.numpy())
    G = rec.T_world_cam_nominal
    changed = []
    for i in range(3):
        rel_true = np.linalg.inv(rec.T_world_cam[0]) @ rec.T_world_cam[i]
        rel_nom = np.linalg.inv(G[0]) @ G[i]
        np.testing.assert_allclose(nom.T_ref_cam[i].numpy(), rel_nom, atol=1e-6)
        np.testing.assert_allclose(nom.T_ref_cam_true[i].numpy(), rel_true, atol=1e-6)
        p_true, p_nom = _points_of_view(true, i), _points_of_view(nom, i)
        if np.allclose(rel_true, rel_nom):
            np.testing.assert_array_equal(p_true, p_nom)
        else:
            changed.append(i)
            assert np.linalg.norm(p_true - p_nom, axis=1).min() > 5e-3
            # Given poses: nominal points = nominal relative pose applied to the camera-frame points.
            q_cam = (np.linalg.inv(rel_true) @ np.c_[p_true, np.ones(len(p_true))].T.astype(np.float64)).T
            np.testing.assert_allclose(p_nom, (rel_nom @ q_cam.T).T[:, :3], atol=2e-6)
    # The ground truth stays in the TRUE frame of the first camera.
    np.testing.assert_array_equal(true.T_ref_obj.numpy(), nom.T_ref_obj.numpy())
    np.testing.assert_array_equal(true.T_ref_cam_true.numpy(), nom.T_ref_cam_true.numpy())
    # Misplaced points still vote for the true centre (targets = true centre - given point).
    on = nom.instance.numpy() == BALL
    votes = nom.points.numpy()[on] + nom.centre_offsets.numpy()[on]
    np.testing.assert_allclose(votes, np.broadcast_to(nom.T_ref_obj[BALL, :3, 3].numpy(), votes.shape), atol=2e-6)
    assert changed == ([1] if nudged_view == 1 else [1, 2])
    moved = on & np.isin(nom.view_index.numpy(), changed)
    radii = np.linalg.norm(nom.centre_offsets.numpy()[moved], axis=1)
    assert np.abs(radii - SHAPES[BALL].radius_m).max() > 5e-3


def test_nominal_equals_true_without_nominal_poses(data):
    root, records = data
    assert records[1].T_world_cam_nominal is None
    ds_true, ds_nom = _dataset(root, ALL_POINTS), _dataset(root, ALL_POINTS, cameras="nominal")
    a, b = ds_true[_item(ds_true, 1, (0, 1, 2))], ds_nom[_item(ds_nom, 1, (0, 1, 2))]
    for name in ("points", "normals", "labels", "centre_offsets", "keypoint_offsets", "T_ref_cam", "T_ref_obj"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_perturbed_poses_move_the_points_of_the_other_views(data):
    root, records = data
    noise = CameraPoseNoise(sigma_t_m=0.01, sigma_rot_rad=0.01)
    exact = _dataset(root, ALL_POINTS)[0]
    noisy = _dataset(root, ALL_POINTS, camera_noise=noise)[0]
    again = _dataset(root, ALL_POINTS, camera_noise=noise)[0]
    assert torch.equal(noisy.points, again.points) and torch.equal(noisy.T_ref_cam, again.T_ref_cam)
    np.testing.assert_allclose(noisy.T_ref_cam[0].numpy(), np.eye(4), atol=1e-6)
    assert torch.equal(noisy.T_ref_cam_true, exact.T_ref_cam_true) and torch.equal(noisy.T_ref_obj, exact.T_ref_obj)
    np.testing.assert_array_equal(_points_of_view(noisy, 0), _points_of_view(exact, 0))
    for i in (1, 2):
        given, true = (x.T_ref_cam[i].numpy().astype(np.float64) for x in (noisy, exact))
        T_i = given @ np.linalg.inv(true)  # exact's given poses are its true ones
        p = _points_of_view(exact, i).astype(np.float64)
        np.testing.assert_allclose(_points_of_view(noisy, i), (T_i @ np.c_[p, np.ones(len(p))].T).T[:, :3], atol=1e-5)
        assert not np.allclose(T_i, np.eye(4), atol=1e-4)
    np.testing.assert_array_equal(noisy.images.numpy(), exact.images.numpy())


# -- randomness ---------------------------------------------------------------------------------


def _same(a, b) -> bool:
    return all(torch.equal(getattr(a, n), getattr(b, n)) for n in ("points", "images", "labels", "keypoint_offsets"))


def test_samples_are_deterministic_under_seed_and_epoch(data):
    root, _ = data
    cfg = LoaderConfig(points_per_view=300, augment=AugmentConfig())
    noise = CameraPoseNoise(sigma_t_m=0.005)
    ds = _dataset(root, cfg, view_lists=[(0, 1, 2), (1, 2, 0)], camera_noise=noise)
    a = ds[1]
    assert a.points.shape == (900, 3) and a.keypoint_offsets.shape == (900, 8, 3)
    assert _same(a, ds[1])
    # The same item in a dataset of another make-up gives the same sample.
    other = _dataset(root, cfg, view_lists=[(1, 2, 0)], scene_ids=[1, 0], camera_noise=noise)
    assert _same(a, other[other.items.index(ds.items[1])])
    assert not _same(a, _dataset(root, replace(cfg, seed=1), view_lists=[(0, 1, 2), (1, 2, 0)], camera_noise=noise)[1])
    ds.set_epoch(1)
    b = ds[1]
    assert not torch.equal(a.points, b.points) and not torch.equal(a.images, b.images)
    ds.set_epoch(0)
    assert _same(a, ds[1])


def test_augmentation_changes_only_the_colours(data):
    root, records = data
    plain = _dataset(root, LoaderConfig(points_per_view=400))[0]
    strong = AugmentConfig(p_color_jitter=1, p_sharpen=1, p_motion_blur=1, p_gaussian_blur=1, p_gaussian_noise=1)
    aug = _dataset(root, LoaderConfig(points_per_view=400, augment=strong))[0]
    for name in ("points", "normals", "labels", "pixel_uv", "centre_offsets", "T_ref_cam"):
        assert torch.equal(getattr(plain, name), getattr(aug, name)), name
    image_0 = (plain.images.numpy()[0] * 255).round().astype(np.uint8).transpose(1, 2, 0)
    np.testing.assert_array_equal(image_0, records[0].rgb[0])
    assert (aug.images - plain.images).abs().mean() > 0.01
    v, u = aug.pixel_uv[:, 1], aug.pixel_uv[:, 0]
    assert torch.equal(aug.rgb_points, aug.images[aug.view_index, :, v, u])
    with pytest.raises(ValueError, match="augment must be None for the test split"):
        _dataset(root, LoaderConfig(augment=strong), split="test")


def test_max_depth_drops_far_points(data):
    root, _ = data
    near = _dataset(root, replace(ALL_POINTS, max_depth_m=0.6))[0]
    far = _dataset(root, ALL_POINTS)[0]
    assert _points_of_view(near, 0)[:, 2].max() <= 0.6 < _points_of_view(far, 0)[:, 2].max()


# -- models argument, batching, errors ----------------------------------------------------------


def test_object_models_and_keypoint_dict_give_the_same_sample(data):
    root, _ = data
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    models = [
        ObjectModel(
            obj_id=k, name=f"obj{k}", mesh=mesh, points=mesh.vertices, keypoints=kp, diameter_m=0.1, symmetric=False
        )
        for k, kp in KEYPOINTS.items()
    ]
    cfg = LoaderConfig(points_per_view=200)
    a = MultiViewDataset(root, "train", models, [(0, 1, 2)], cfg)[0]
    b = MultiViewDataset(root, "train", KEYPOINTS, [(0, 1, 2)], cfg)[0]
    assert _same(a, b) and torch.equal(a.centre_offsets, b.centre_offsets)


def test_dataloader_with_the_view_count_sampler_and_collate(data):
    root, _ = data
    lists = training_view_lists(3, [1, 2, 3])
    ds = MultiViewDataset(root, "train", KEYPOINTS, lists, LoaderConfig(points_per_view=64))
    assert len(ds) == 2 * (3 + 6 + 3) and ds.item_view_counts == sorted(ds.item_view_counts)
    sampler = ViewCountBatchSampler(ds.item_view_counts, batch_sizes={1: 3, 2: 2, 3: 2}, seed=3)
    loader = DataLoader(ds, batch_sampler=sampler, collate_fn=collate_multiview, num_workers=0)
    seen = []
    for batch in loader:
        B, V = len(batch.scene_ids), len(batch.view_lists[0])
        assert {len(vl) for vl in batch.view_lists} == {V} and B == sampler.batch_sizes[V]
        assert batch.points.shape == (B, 64 * V, 3) and batch.keypoint_offsets.shape == (B, 64 * V, 8, 3)
        assert batch.images.shape == (B, V, 3, INTR.height, INTR.width) and batch.T_ref_cam.shape == (B, V, 4, 4)
        K = batch.obj_ids.shape[1]
        assert batch.T_ref_obj.shape == (B, K, 4, 4) and batch.visible.shape == (B, K)
        for b, sid in enumerate(batch.scene_ids):
            n_obj = 5 if sid == 0 else 3
            assert (batch.obj_ids[b, n_obj:] == 0).all() and not batch.visible[b, n_obj:].any()
            assert torch.equal(batch.T_ref_obj[b, n_obj:], torch.eye(4).expand(K - n_obj, 4, 4))
            assert batch.instance[b].max() < n_obj
        seen.append(V)
    assert {v: seen.count(v) for v in (1, 2, 3)} == {v: sampler.batches_per_view_count for v in (1, 2, 3)}
    moved = batch.to("cpu")
    assert torch.equal(moved.points, batch.points) and moved.scene_ids == batch.scene_ids


def test_collate_refuses_mixed_view_counts(data):
    root, _ = data
    ds = _dataset(root, LoaderConfig(points_per_view=50), view_lists=[(0, 1), (0, 1, 2)])
    with pytest.raises(ValueError, match="share one view count"):
        collate_multiview([ds[0], ds[len(ds) - 1]])
    with pytest.raises(ValueError, match="at least one"):
        collate_multiview([])


def test_bad_arguments_are_rejected(data):
    root, records = data
    with pytest.raises(ValueError, match=r"keypoints lack obj_ids \[9\]"):
        without_9 = {k: v for k, v in KEYPOINTS.items() if k != 9}
        build_sample(records[0], (0,), without_9, ALL_POINTS, sample_seed_sequence(0, 0, 0, (0,)))
    with pytest.raises(ValueError, match="distinct camera indices in 0..2"):
        _dataset(root, ALL_POINTS, view_lists=[(0, 3)])[0]
    with pytest.raises(ValueError, match="distinct camera indices"):
        _dataset(root, ALL_POINTS, view_lists=[(0, 0)])
    with pytest.raises(ValueError, match="other split"):
        _dataset(root, ALL_POINTS, scene_ids=[9])
    with pytest.raises(ValueError, match=r"scene_ids \[3\] are not scenes of .*: 2 train and 1 test scenes"):
        _dataset(root, ALL_POINTS, scene_ids=[3])
    with pytest.raises(ValueError, match="split must be"):
        _dataset(root, ALL_POINTS, split="val")
    with pytest.raises(ValueError, match="view_lists\\[2\\] must hold lists of 2 views"):
        MultiViewDataset(root, "train", KEYPOINTS, {2: [(0, 1, 2)]}, ALL_POINTS)
    with pytest.raises(ValueError, match="obj_ids must be ints >= 1"):
        keypoints_by_obj_id({0: np.zeros((9, 3))})
    with pytest.raises(ValueError, match=r"shape \(9, 3\)"):
        keypoints_by_obj_id({1: np.zeros((8, 3))})
    with pytest.raises(ValueError, match="cameras must be 'true' or 'nominal'"):
        MultiViewDataset(root, "train", KEYPOINTS, [(0, 1, 2)], ALL_POINTS, cameras="believed")
    with pytest.raises(ValueError, match="points_per_view"):
        LoaderConfig(points_per_view=0)
    with pytest.raises(ValueError, match="sigma_t_m"):
        CameraPoseNoise(sigma_t_m=-1.0)


def test_budgeted_sample_matches_the_scene_read_independently(data):
    """A sample with a point budget against references computed here from the scene on disk:
    the full normal map (normals_from_depth), the masks pixel by pixel, the images by torch."""
    root, _ = data
    view_list = (2, 0, 1)
    ds = _dataset(root, LoaderConfig(points_per_view=150), view_lists=[view_list])
    s = ds[_item(ds, 1, view_list)]
    scene = fmt.load_scene(fmt.scene_dir(root, 1), scene_id=1)
    cams = np.asarray(view_list)[s.view_index.numpy()]
    u, v = s.pixel_uv[:, 0].numpy(), s.pixel_uv[:, 1].numpy()
    expected_images = torch.from_numpy(scene.rgb[list(view_list)]).permute(0, 3, 1, 2).float() / 255.0
    assert s.images.is_contiguous() and s.images.dtype == torch.float32
    assert torch.equal(s.images, expected_images)
    labels = np.zeros(len(u), dtype=np.int64)
    for i in range(len(u)):
        hit = [k for k in range(len(scene.obj_ids)) if scene.masks_visib[cams[i], k, v[i], u[i]]]
        labels[i] = label_of_obj_id(scene.obj_ids[hit[0]]) if hit else 0
    np.testing.assert_array_equal(s.labels.numpy(), labels)
    assert (labels > 0).sum() > 20 and len(np.unique(labels)) > 2  # not a vacuous check
    for i, c in enumerate(view_list):
        sel = s.view_index.numpy() == i
        full = normals_from_depth(scene.depth_m[c], scene.intrinsics)[v[sel], u[sel]]
        assert np.isfinite(full).all()  # only pixels with a normal were drawn
        R_ref_cam = s.T_ref_cam[i, :3, :3].double().numpy()
        np.testing.assert_allclose(s.normals[sel].numpy(), full @ R_ref_cam.T, atol=1e-6)


def test_colour_cloud_is_drawn_apart_from_the_network_points(data):
    """The colour cloud: points of the same fused views (each the back-projection of a pixel
    whose colour it carries), its own draw, and the network's points unchanged by it."""
    root, records = data
    view_list = (1, 0, 2)
    seeds = lambda: sample_seed_sequence(0, 0, 0, view_list)  # noqa: E731
    plain = build_sample(records[0], view_list, KEYPOINTS, LoaderConfig(points_per_view=200), seeds())
    assert plain.colour_points is None and plain.colour_rgb is None
    cfg = LoaderConfig(points_per_view=200, colour_points_per_view=700)
    s = build_sample(records[0], view_list, KEYPOINTS, cfg, seeds())
    assert _same(s, plain) and torch.equal(s.rgb_points, plain.rgb_points)
    assert s.colour_points.shape == (2100, 3) and s.colour_rgb.shape == (2100, 3)
    assert torch.equal(s.colour_points, build_sample(records[0], view_list, KEYPOINTS, cfg, seeds()).colour_points)
    # every colour point is the back-projection of some pixel of the full fused cloud, with its colour
    full = build_sample(records[0], view_list, KEYPOINTS, ALL_POINTS, seeds())
    ref = {tuple(np.round(p, 6)): tuple(np.round(c, 6)) for p, c in zip(full.points.numpy(), full.rgb_points.numpy())}
    hits = [ref.get(tuple(np.round(p, 6))) for p in s.colour_points.numpy()]
    # (the full cloud drops the pixels without a normal, about 6% of them here: the colour cloud keeps them)
    assert sum(h is not None for h in hits) >= 0.9 * len(hits)
    assert all(np.allclose(h, c, atol=1e-6) for h, c in zip(hits, s.colour_rgb.numpy()) if h is not None)
    # not the network's draw
    net = {tuple(np.round(p, 6)) for p in s.points.numpy()}
    assert sum(tuple(np.round(p, 6)) in net for p in s.colour_points.numpy()) < 0.5 * 2100
    batch = collate_multiview([s, s])
    assert batch.colour_points.shape == (2, 2100, 3) and batch.colour_rgb.shape == (2, 2100, 3)
    assert collate_multiview([plain]).colour_points is None
    with pytest.raises(ValueError, match="colour_points or none"):
        collate_multiview([s, plain])
    with pytest.raises(ValueError, match="colour_points_per_view must be an int >= 0"):
        LoaderConfig(colour_points_per_view=-1)
