"""Near-symmetric poses told apart by colour (mv6d.pose.appearance), against brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from mv6d.data.objects import model_info
from mv6d.model.config import ObjectNetConfig
from mv6d.model.object_keypoints import ObjectKeypointNet, pick_colour_twins
from mv6d.pose.appearance import (
    appearance_model,
    candidate_rotations,
    colour_agreement,
    colour_agreements,
    near_symmetries,
    share_of_cloud,
    twin_poses,
)
from mv6d.data.dataset import LoaderConfig
from mv6d.pipeline import inference_loader
from mv6d.pose.voting import InferenceConfig


def _striped_can(sections: int = 96) -> trimesh.Trimesh:
    """A can (axis z) whose colour goes round its side: red on one half, blue on the other, and
    a green wedge, so that every turn about the axis shows a different pattern."""
    mesh = trimesh.creation.cylinder(radius=0.035, height=0.1, sections=sections)
    angle = np.arctan2(mesh.vertices[:, 1], mesh.vertices[:, 0])
    rgb = np.where((angle > 0)[:, None], [220, 30, 30], [30, 30, 220])
    rgb[(angle > -0.6) & (angle < 0.3)] = [30, 220, 30]
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[rgb, np.full(len(rgb), 255)].astype(np.uint8))
    return mesh


def _brute_displacement(points: np.ndarray, S: np.ndarray, centre: np.ndarray) -> float:
    moved = (points - centre) @ S.T + centre
    nearest = [np.sqrt(((part[:, None] - points[None]) ** 2).sum(-1)).min(axis=1) for part in np.array_split(moved, 8)]
    return float(np.concatenate(nearest).mean())


def test_candidate_rotations_are_distinct_proper_rotations():
    mats = candidate_rotations()
    assert np.allclose(mats @ mats.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(mats), 1.0)
    flat = np.round(mats.reshape(len(mats), -1), 6)
    assert len(np.unique(flat, axis=0)) == len(mats)
    assert not any(np.allclose(m, np.eye(3)) for m in mats)
    # 23 box turns + 11 steps of 30 degrees about each axis, less the 9 turns in both sets
    assert len(mats) == 23 + 33 - 9


def test_near_symmetries_of_a_can_and_of_an_irregular_object():
    can = trimesh.creation.cylinder(radius=0.035, height=0.1, sections=96)
    pts = trimesh.sample.sample_surface_even(can, 4000, seed=1)[0]
    centre, syms = near_symmetries(pts, 0.03 * 0.12, max_points=4000)
    assert np.allclose(syms[0], np.eye(3)) and np.allclose(centre, pts.mean(axis=0))
    # every kept turn really moves the surface less than the tolerance (brute force) ...
    for S in syms[1:]:
        assert _brute_displacement(pts, S, centre) < 0.03 * 0.12
    # ... and the 11 turns about the axis plus the half turns about the cross axes are kept
    about_z = [S for S in syms[1:] if np.allclose(S @ [0, 0, 1.0], [0, 0, 1.0], atol=0.02)]  # the sampled axis
    assert len(about_z) == 11
    assert any(np.allclose(S @ [0, 0, 1.0], [0, 0, -1.0], atol=0.02) for S in syms)
    # an L-shaped object has none
    box_a = trimesh.creation.box((0.1, 0.02, 0.02))
    box_b = trimesh.creation.box((0.02, 0.06, 0.02))
    box_b.apply_translation((0.04, 0.04, 0.0))
    ell = trimesh.util.concatenate([box_a, box_b])
    ell_pts = trimesh.sample.sample_surface_even(ell, 4000, seed=1)[0]
    _, ell_syms = near_symmetries(ell_pts, 0.03 * 0.12)
    assert len(ell_syms) == 1


def test_colour_agreement_prefers_the_true_pose_and_ignores_light_level():
    mesh = _striped_can()
    pts = trimesh.sample.sample_surface_even(mesh, 1500, seed=2)[0]
    app = appearance_model(mesh, pts, 0.12)
    assert app is not None and len(app.symmetries) > 10
    R_true = Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix()
    t_true = np.array([0.1, -0.05, 0.7])
    # the observed side: the model's surface samples facing +x, with their colours
    facing = app.surface[:, 0] > 0.0
    observed = app.surface[facing] @ R_true.T + t_true
    rgb = app.colours[facing]
    true = colour_agreement(observed, rgb, R_true, t_true, app)
    assert true > 0.95
    dim = colour_agreement(observed, 0.4 * rgb + 0.1, R_true, t_true, app)
    assert dim == pytest.approx(true, abs=1e-9)
    Rs, ts = twin_poses(R_true, t_true, app)
    assert np.allclose(Rs[0], R_true) and np.allclose(ts[0], t_true)
    twins = [colour_agreement(observed, rgb, R, t, app) for R, t in zip(Rs[1:], ts[1:])]
    assert max(twins) < true - 0.1  # by more than the default margin
    # a pose that leaves the points off the surface scores -inf
    assert colour_agreement(observed, rgb, R_true, t_true + 0.5, app) == float("-inf")


def test_colour_agreements_match_brute_force_pearson():
    """Every pose's score against brute-force nearest samples and numpy's correlation, with noisy
    colours, points off the surface, a channel constant on the observed side and a pose with too
    few matches."""
    mesh = _striped_can()
    pts = trimesh.sample.sample_surface_even(mesh, 1500, seed=2)[0]
    app = appearance_model(mesh, pts, 0.12, samples=3000)  # few, for the brute force
    rng = np.random.default_rng(5)
    facing = app.surface[:, 0] > 0.0
    local = app.surface[facing][::3] + rng.normal(0, 0.003, (int(facing.sum() + 2) // 3, 3))
    local[:40] += 0.05  # off the surface
    rgb = np.clip(app.colours[facing][::3] + rng.normal(0, 0.05, local.shape), 0, 1)
    rgb[:, 1] = 0.5  # green constant: counts 0
    R0 = Rotation.from_euler("xyz", [10, 50, -20], degrees=True).as_matrix()
    t0 = np.array([0.05, 0.02, 0.6])
    observed = local @ R0.T + t0
    Rs, ts = twin_poses(R0, t0, app)
    Rs, ts = np.concatenate([Rs, R0[None]]), np.concatenate([ts, t0[None] + 0.3])  # the last: no matches
    got = colour_agreements(observed, rgb, Rs, ts, app)
    for k, (R, t) in enumerate(zip(Rs, ts)):
        q = (observed - t) @ R
        d = np.sqrt(((q[:, None, :] - app.surface[None]) ** 2).sum(-1))
        on = d.min(axis=1) <= 0.01
        if on.sum() < 20:
            assert got[k] == float("-inf")
            continue
        b = app.colours[d.argmin(axis=1)[on]]
        r = [np.corrcoef(rgb[on, c], b[:, c])[0, 1] if rgb[on, c].std() > 0 and b[:, c].std() > 0 else 0.0 for c in range(3)]
        assert got[k] == pytest.approx(np.mean(r), abs=1e-9)
    assert np.isfinite(got[:-1]).all() and got[-1] == float("-inf")


def test_appearance_model_needs_colours():
    plain = trimesh.creation.box((0.05, 0.05, 0.1))
    pts = trimesh.sample.sample_surface_even(plain, 500, seed=0)[0]
    assert appearance_model(plain, pts, 0.12) is None  # trimesh's default grey: nothing to compare


def test_pick_colour_twins_turns_a_flipped_estimate_back():
    mesh = _striped_can()
    pts = trimesh.sample.sample_surface_even(mesh, 1500, seed=3)[0]
    app = appearance_model(mesh, pts, 0.12)
    model_kp = np.concatenate([pts[np.linspace(0, len(pts) - 1, 8).astype(int)], [pts.mean(axis=0)]])
    R_true = Rotation.from_euler("xyz", [10, 70, -20], degrees=True).as_matrix()
    t_true = np.array([0.0, 0.1, 0.6])
    facing = app.surface[:, 1] > 0.0
    observed = torch.as_tensor(app.surface[facing] @ R_true.T + t_true, dtype=torch.float32)
    colours = torch.as_tensor(app.colours[facing], dtype=torch.float32)
    # the estimate: the true pose turned 120 degrees about the can's axis
    turned = Rotation.from_rotvec([0, 0, np.radians(120)]).as_matrix()
    R_est = R_true @ turned
    t_est = t_true + R_true @ app.centre - R_est @ app.centre
    est_kp = torch.as_tensor(model_kp @ R_est.T + t_est, dtype=torch.float32)[None]
    refiner = ObjectKeypointNet(ObjectNetConfig(num_points=32, num_classes=1))
    crop = observed[:32][None]
    feats = torch.cat([colours[:32], torch.zeros(32, 3)], dim=1)[None]
    cls = torch.zeros(1, dtype=torch.int64)
    mk = torch.as_tensor(model_kp, dtype=torch.float32)[None]
    args = (refiner, crop, feats, cls, est_kp, mk, [observed], [colours])
    # no refiner steps: the twins are scored as they are, the best ones again
    still = dict(twin_steps=0, final_steps=0, finalist_steps=0)
    truth = torch.as_tensor(model_kp @ R_true.T + t_true, dtype=torch.float32)
    for finalists in (1, 5, 100):
        out = pick_colour_twins(*args, [app], margin=0.1, finalists=finalists, **still)
        # (the turns are about the principal axis of the sampled surface: within a millimetre of z)
        assert torch.allclose(out[0], truth, atol=1e-3)
    # without an appearance model, or with a margin no twin can clear, nothing changes
    assert torch.equal(pick_colour_twins(*args, [None], margin=0.1, **still), est_kp)
    assert torch.equal(pick_colour_twins(*args, [app], margin=2.5, **still), est_kp)


def test_model_info_takes_colours_from_looks():
    mesh = _striped_can()
    pts = trimesh.sample.sample_surface_even(mesh, 500, seed=4)[0]

    class Model:  # the fields model_info reads
        def __init__(self, obj_id, m):
            self.obj_id, self.name, self.mesh, self.points = obj_id, f"obj_{obj_id:06d}", m, pts
            self.keypoints, self.diameter_m, self.symmetric = np.zeros((9, 3)), 0.12, False

    plain = trimesh.creation.cylinder(radius=0.035, height=0.1, sections=96)
    info = model_info([Model(1, plain), Model(2, plain)])
    assert info.appearance == {}
    info = model_info([Model(1, plain), Model(2, plain)], looks=[Model(1, mesh), Model(7, mesh)])
    assert set(info.appearance) == {1}  # object 7 is not in the set


@pytest.mark.parametrize("field, value", [
    ("twin_margin", -0.1), ("twin_margin", float("nan")), ("twin_refine_steps", -1), ("colour_twins", 1),
    ("twin_finalists", 0), ("twin_finalist_steps", -1), ("colour_points_per_view", -5), ("colour_points_per_view", 2.5),
])
def test_inference_config_checks_the_twin_settings(field, value):
    with pytest.raises(ValueError, match=field):
        InferenceConfig(**{field: value})


def test_share_of_cloud_matches_brute_force():
    rng = np.random.default_rng(5)
    points = rng.uniform(-0.1, 0.1, (300, 3))
    cloud = rng.uniform(-0.12, 0.12, (4000, 3))
    members = [np.arange(0, 100), np.arange(80, 180), np.array([], dtype=np.int64), np.arange(250, 300)]
    gate = 0.015
    shares = share_of_cloud(cloud, points, members, gate)
    owner = np.full(300, -1)
    for i, m in enumerate(members):  # an index of two objects belongs to the first
        for j in m:
            if owner[j] < 0:
                owner[j] = i
    d = np.linalg.norm(cloud[:, None, :] - points[None], axis=2)
    nearest = d.argmin(axis=1)
    expect = np.where(d.min(axis=1) <= gate, owner[nearest], -1)
    assert len(shares) == 4 and len(shares[2]) == 0
    for i, share in enumerate(shares):
        assert np.array_equal(share, np.flatnonzero(expect == i))
    assert sum(map(len, shares)) > 100  # the case is not empty
    assert [len(x) for x in share_of_cloud(cloud[:0], points, members)] == [0, 0, 0, 0]
    with pytest.raises(ValueError, match="gate_m"):
        share_of_cloud(cloud, points, members, 0.0)
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        share_of_cloud(cloud[:, :2], points, members)


def test_folded_point_mlp_matches_the_convolutions():
    """In eval mode the object network folds each 1x1 conv + batch norm into one linear layer:
    the same votes as the layers it replaces, to float rounding."""
    net = ObjectKeypointNet(ObjectNetConfig(num_points=64, num_classes=3))
    g = torch.Generator().manual_seed(0)
    for m in net.modules():  # statistics and affine parameters away from the identity
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.uniform_(-0.2, 0.2, generator=g)
    xyz = torch.randn(7, 64, 3, generator=g) * 0.03
    feats = torch.rand(7, 64, 6, generator=g)
    cls = torch.randint(0, 3, (7,), generator=g)
    net.eval()
    with torch.no_grad():
        folded = net(xyz, feats, cls)
        x = torch.cat([xyz * 10.0, feats], dim=-1).transpose(1, 2)
        pooled = net.point_mlp(x).amax(dim=2, keepdim=True)  # the conv layers, in eval mode
        onehot = torch.nn.functional.one_hot(cls, 3).float()[:, :, None]
        reference = net.head(torch.cat([pooled, onehot], dim=1)).reshape(7, 1, -1, 3) / 10.0 - xyz[:, :, None, :]
    assert torch.allclose(folded, reference, atol=1e-5)
    net.train()  # training runs the layers themselves (batch statistics)
    assert not torch.allclose(net(xyz, feats, cls), folded, atol=1e-3)


def test_the_run_chain_adds_the_colour_cloud_only_where_the_check_runs():
    loader = LoaderConfig(points_per_view=100)
    assert inference_loader(loader, InferenceConfig(), True).colour_points_per_view == 20000
    assert inference_loader(loader, InferenceConfig(colour_points_per_view=50), True).colour_points_per_view == 50
    assert inference_loader(loader, InferenceConfig(colour_twins=False), True).colour_points_per_view == 0
    assert inference_loader(loader, InferenceConfig(), False).colour_points_per_view == 0
    assert inference_loader(loader, InferenceConfig(), True).points_per_view == 100
