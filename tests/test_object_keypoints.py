"""The object keypoint network: crops, the network's invariances, training, inference, checkpoints.

Independent references: the ground-truth poses of the synthetic scenes (keypoints transformed
here in numpy), an oracle object network that knows the true keypoints (the pipeline must then
recover every pose even when the point-wise keypoint votes are garbage), and the network's own
outputs on permuted or repeated points.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from mv6d.cli.train_objects import train_objects
from mv6d.data.dataset import LoaderConfig, build_sample
from mv6d.data.seeds import sample_seed_sequence
from mv6d.data.objects import CLASS_OBJ_IDS, label_of_obj_id
from mv6d.geometry.se3 import transform_points
from mv6d.pose.voting import InferenceConfig, poses_from_predictions
from mv6d.model.config import ModelConfig, ObjectNetConfig, model_config_from_dict
from mv6d.model.network import MV6DNet
from mv6d.model.object_keypoints import ObjectKeypointNet, crop_object
from mv6d.train.checkpoint import attach_object_net, load_checkpoint, load_model, restore_training_state, save_checkpoint
from mv6d.train.object_crops import CropJitter, ObjectCropSet, batch_of_crops, crops_of_sample, draw_crop
from mv6d.data.models import load_object_models
from mv6d.train.object_trainer import ObjectTrainConfig, build_crop_set, crop_dataset, evaluate_object_net, train_object_net
from test_dataset import KEYPOINTS, SHAPES, make_record
from test_inference import MODEL_KEYPOINTS, MODEL_POINTS, OBJECTS, RADII, add_m, make_scene, oracle_predictions
from test_train import tiny_model_config, write_tiny_dataset

REPO = Path(__file__).resolve().parent.parent
SMALL = ObjectNetConfig(num_points=32, point_widths=(16,), global_widths=(32,), head_widths=(32,))


def _radius(shape) -> float:
    return float(getattr(shape, "radius_m", None) or np.linalg.norm(shape.half_m))


@pytest.fixture(scope="module")
def sample():
    rec = make_record(0)
    views = (0, 1, 2)
    return build_sample(rec, views, KEYPOINTS, LoaderConfig(points_per_view=600), sample_seed_sequence(0, 0, 0, views))


def test_crop_object_draws_without_replacement_and_pads_by_repetition():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    rgb, normals = rng.uniform(size=(50, 3)), rng.normal(size=(50, 3))
    centre = np.array([0.1, -0.2, 0.3])
    xyz, feats = crop_object(pts, rgb, normals, centre, 20, rng)
    assert xyz.shape == (20, 3) and feats.shape == (20, 6) and xyz.dtype == np.float32
    rows = {tuple(np.round(p, 5)) for p in pts - centre}
    drawn = [tuple(np.round(p, 5)) for p in xyz.astype(np.float64)]
    assert len(set(drawn)) == 20 and set(drawn) <= rows  # distinct points of the object
    xyz, _ = crop_object(pts[:7], rgb[:7], normals[:7], centre, 20, rng)
    assert {tuple(np.round(p, 5)) for p in xyz.astype(np.float64)} == {tuple(np.round(p, 5)) for p in pts[:7] - centre}
    with pytest.raises(ValueError, match="at least one point"):
        crop_object(pts[:0], rgb[:0], normals[:0], centre, 20, rng)


def test_crops_of_sample_hold_the_true_keypoints_and_only_nearby_leaks(sample):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    crops = crops_of_sample(sample, radii, min_points=10)
    instance = sample.instance.numpy()
    expected = [k for k in range(len(sample.obj_ids)) if (instance == k).sum() >= 10]
    assert len(crops) == len(expected) > 0
    for m, k in enumerate(expected):
        obj_id = int(sample.obj_ids[k])
        assert crops.class_index[m] == label_of_obj_id(obj_id) - 1
        true_kp = transform_points(sample.T_ref_obj[k].double().numpy(), KEYPOINTS[obj_id])
        np.testing.assert_allclose(crops.keypoints[m], true_kp, atol=1e-5)
        own = crops.points[crops.start[m] : crops.start[m + 1]]
        np.testing.assert_allclose(own, sample.points.numpy()[instance == k])
        near = crops.near_points[crops.near_start[m] : crops.near_start[m + 1]]
        assert (np.linalg.norm(near - true_kp[-1], axis=1) <= radii[obj_id] + 1e-6).all()
        assert not (np.isin(near.view("f4,f4,f4"), own.view("f4,f4,f4"))).any()


def test_crop_set_saves_loads_and_concatenates(tmp_path, sample):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    one = crops_of_sample(sample, radii)
    both = ObjectCropSet.concatenate([one, one])
    both.save(tmp_path / "c.npz")
    back = ObjectCropSet.load(tmp_path / "c.npz")
    assert len(back) == 2 * len(one)
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    for m in range(len(one)):  # crop m and crop m + M are the same object
        a = draw_crop(back, m, 16, rng_a, None)
        b = draw_crop(back, m + len(one), 16, rng_b, None)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_draw_crop_targets_point_at_the_true_keypoints(sample):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    crops = crops_of_sample(sample, radii)
    rng = np.random.default_rng(0)
    for jitter in (None, CropJitter(centre_sigma_m=0.01, keep_min=0.5, leak_max=0.3)):
        xyz, feats, targets = draw_crop(crops, 0, 64, rng, jitter)
        # xyz + target is the same for every point: the keypoints relative to the crop centre
        kp_rel = xyz[:, None, :] + targets
        np.testing.assert_allclose(kp_rel - kp_rel[0], 0, atol=1e-5)
        centre_error = kp_rel[0, -1]  # true centre minus crop centre
        if jitter is None:
            np.testing.assert_allclose(centre_error, 0, atol=1e-6)
        else:
            assert 0 < np.linalg.norm(centre_error) < 0.1


def test_cut_jitter_removes_one_side_of_a_plane():
    from scipy.optimize import linprog

    from mv6d.train.object_crops import _cut_side

    rng = np.random.default_rng(4)
    pts = rng.normal(size=(300, 3)) * [0.05, 0.03, 0.02]
    shares = []
    for _ in range(20):
        keep = _cut_side(pts, rng, 0.5)
        removed = ~keep
        shares.append(removed.mean())
        assert removed.mean() <= 0.5 + 1 / len(pts) and keep.sum() >= len(pts) // 2
        if removed.sum() < 2:
            continue
        # independently: a separating plane w.x >= b + 1 (kept), w.x <= b - 1 (removed) exists
        a_ub = np.vstack([-np.c_[pts[keep], -np.ones(keep.sum())], np.c_[pts[removed], -np.ones(removed.sum())]])
        b_ub = -np.ones(len(pts))
        assert linprog(np.zeros(4), A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 4).status == 0
    assert 0.1 < np.mean(shares) < 0.4  # uniform in [0, 0.5]: mean 0.25
    # uniform dropping alone is not separable like that (negative control)
    dropped = rng.random(len(pts)) < 0.7
    a_ub = np.vstack([-np.c_[pts[dropped], -np.ones(dropped.sum())], np.c_[pts[~dropped], -np.ones((~dropped).sum())]])
    assert linprog(np.zeros(4), A_ub=a_ub, b_ub=-np.ones(len(pts)), bounds=[(None, None)] * 4).status == 2
    with pytest.raises(ValueError, match="cut_prob"):
        CropJitter(cut_prob=1.5)


def test_cut_jitter_off_leaves_the_draws_unchanged(sample):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    crops = crops_of_sample(sample, radii)
    plain = draw_crop(crops, 0, 64, np.random.default_rng(1), CropJitter())
    off = draw_crop(crops, 0, 64, np.random.default_rng(1), CropJitter(cut_prob=0.0, cut_max=0.3))
    cut = draw_crop(crops, 0, 64, np.random.default_rng(1), CropJitter(cut_prob=1.0))
    for a, b in zip(plain, off):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(plain[0], cut[0])


def test_network_is_invariant_to_point_order_and_repeated_points():
    torch.manual_seed(0)
    net = ObjectKeypointNet(SMALL).eval()
    xyz, feats = torch.randn(2, 20, 3) * 0.05, torch.rand(2, 20, 6)
    cls = torch.tensor([0, 3])
    with torch.no_grad():
        votes = net(xyz, feats, cls)
        assert votes.shape == (2, 20, 9, 3)
        perm = torch.randperm(20)
        np.testing.assert_allclose(net(xyz[:, perm], feats[:, perm], cls), votes[:, perm], atol=1e-5)
        cyc = torch.arange(35) % 20  # the inference's padding of shorter crops
        np.testing.assert_allclose(net(xyz[:, cyc], feats[:, cyc], cls)[:, :20], votes, atol=1e-5)
        kp = ObjectKeypointNet.keypoints_from_votes(xyz, votes)
        np.testing.assert_allclose(kp, (xyz[:, :, None] + votes).mean(1), atol=1e-6)
    with pytest.raises(ValueError, match="class_index must lie in 0..10"):
        net(xyz, feats, torch.tensor([0, 11]))
    with pytest.raises(ValueError, match="features must be"):
        net(xyz, feats[..., :3], cls)


@pytest.mark.parametrize("amp", ["none", "bf16"])
def test_training_lowers_the_vote_error(sample, amp):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    crops = crops_of_sample(sample, radii)
    torch.manual_seed(0)
    net = ObjectKeypointNet(SMALL)
    before = evaluate_object_net(net, crops, KEYPOINTS, jitter=None)
    rows = train_object_net(net, crops, ObjectTrainConfig(epochs=150, batch_size=8, lr=3e-3, amp=amp), jitter=None, progress=False)
    after = evaluate_object_net(net, crops, KEYPOINTS, jitter=None)
    assert len(rows) == 150 and rows[-1]["loss_mm"] < 0.3 * rows[0]["loss_mm"]
    assert after["l1_mm"] < 0.3 * before["l1_mm"]
    assert after["centre_median_mm"] < 0.5 * before["centre_median_mm"]
    assert {p.dtype for p in net.parameters()} == {torch.float32}  # bf16 only inside the products
    with pytest.raises(ValueError, match="ObjectTrainConfig.amp must be 'none' or 'bf16', got 'fp16'"):
        ObjectTrainConfig(amp="fp16")


class OracleObjectNet(ObjectKeypointNet):
    """Votes for the true keypoints of the class it is told (it knows the scene)."""

    def __init__(self, scene, centres):
        super().__init__(ObjectNetConfig())
        self.scene, self.centres, self.classes = scene, centres, []

    def forward(self, xyz, features, class_index):
        out = []
        for b, c in enumerate(class_index.tolist()):
            self.classes.append(c)
            k = [o.obj_id for o in OBJECTS].index(CLASS_OBJ_IDS[c])
            kp_rel = torch.as_tensor(self.scene.keypoints_ref[k] - self.centres[k], dtype=xyz.dtype)
            out.append(kp_rel[None] - xyz[b][:, None, :])
        return torch.stack(out)


def test_inference_takes_the_object_networks_votes():
    scene = make_scene(np.random.default_rng(4))
    labels, logits, c_off, k_off = oracle_predictions(scene)
    garbage = np.random.default_rng(5).uniform(-0.2, 0.2, k_off.shape)  # point-wise votes are useless
    pts = torch.as_tensor(scene.points)
    feats = torch.zeros(len(pts), 6, dtype=torch.float64)
    centres = scene.keypoints_ref[:, -1]
    without = poses_from_predictions(pts, logits, c_off, garbage, MODEL_KEYPOINTS, InferenceConfig(), RADII)
    net = OracleObjectNet(scene, centres)
    with_net = poses_from_predictions(
        pts, logits, c_off, garbage, MODEL_KEYPOINTS, InferenceConfig(object_net_passes=1), RADII,
        object_net=net, point_features=feats,
    )
    assert sorted(net.classes) == sorted(label_of_obj_id(o.obj_id) - 1 for o in OBJECTS)
    for k, obj in enumerate(OBJECTS):
        o = with_net.objects[obj.obj_id]
        assert o.found
        assert add_m(o.T_ref_obj, scene.T_ref_obj[k], MODEL_POINTS[obj.obj_id]) < 1e-4
        np.testing.assert_allclose(o.keypoint_votes, np.broadcast_to(scene.keypoints_ref[k, :8], o.keypoint_votes.shape), atol=1e-6)
        assert o.keypoint_inliers.all() and o.keypoint_inliers.shape == (9, o.refined_mask.sum())
        np.testing.assert_allclose(o.keypoints, scene.keypoints_ref[k], atol=1e-6)
        assert add_m(without.objects[obj.obj_id].T_ref_obj, scene.T_ref_obj[k], MODEL_POINTS[obj.obj_id]) > 0.01
    with pytest.raises(ValueError, match="point_features"):
        poses_from_predictions(pts, logits, c_off, k_off, MODEL_KEYPOINTS, InferenceConfig(), RADII, object_net=net)


def test_config_with_an_object_net_round_trips_and_loads_as_its_preset(tmp_path):
    cfg = dataclasses.replace(tiny_model_config(), object_net=SMALL)
    back = model_config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and isinstance(back.object_net, ObjectNetConfig)
    assert model_config_from_dict(tiny_model_config().to_dict()).object_net is None
    with pytest.raises(ValueError, match="object_net has unknown keys"):
        model_config_from_dict({**cfg.to_dict(), "object_net": {"widths": 3}})
    with pytest.raises(ValueError, match="ModelConfig.object_net must be"):
        ModelConfig(object_net={"num_points": 3})
    torch.manual_seed(0)
    model = MV6DNet(cfg)
    path = save_checkpoint(tmp_path / "c.pt", model, None, None, 0, 0, cfg)
    loaded, got = load_model(path, expected_cfg=tiny_model_config())  # the add-on is not compared
    assert got.object_net == SMALL and isinstance(loaded.object_net, ObjectKeypointNet)
    for (name, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        torch.testing.assert_close(a, b, msg=name)


def test_train_objects_cli_writes_a_checkpoint_the_pipeline_uses(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", scene_ids=(0, 1, 2, 9))
    cfg = tiny_model_config()
    torch.manual_seed(0)
    base = save_checkpoint(tmp_path / "base.pt", MV6DNet(cfg), None, None, 7, 1, cfg)
    out = tmp_path / "objects"
    assert train_objects(checkpoint=base, data=data, out=out, epochs=2, batch_size=4, test_scenes=1, eval_every=1,
                         cut_prob=0.5, progress=False) == 0  # fmt: skip
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert load_checkpoint(out / "checkpoint.pt")["extra"]["object_net"]["jitter"]["cut_prob"] == 0.5
    assert [r["epoch"] for r in rows] == [1, 2] and all("test_rot_median_deg" in r for r in rows)
    assert (out / "crops_train.npz").is_file() and (out / "crops_test.npz").is_file()
    assert (out / "training.png").stat().st_size > 10_000
    model, got = load_model(out / "checkpoint.pt", expected_cfg=cfg)
    assert got.object_net is not None and model.object_net is not None
    base_model, _ = load_model(base)
    for name, value in base_model.state_dict().items():  # the point-wise network is unchanged
        torch.testing.assert_close(model.state_dict()[name], value, msg=name)
    with pytest.raises(SystemExit, match="mv6d train-objects"):
        train_objects(checkpoint=tmp_path / "missing.pt", data=data, out=out, progress=False)
    with pytest.raises(SystemExit, match="mv6d train-objects: CropJitter needs 0 <= cut_prob"):
        train_objects(checkpoint=base, data=data, out=out, cut_prob=2.0, progress=False)
    with pytest.raises(SystemExit, match="--workers >= 0"):
        train_objects(checkpoint=base, data=data, out=out, workers=-1, progress=False)


def test_attach_keeps_the_base_checkpoint_and_a_point_wise_resume_ignores_the_add_on(tmp_path):
    cfg = tiny_model_config()
    torch.manual_seed(0)
    model = MV6DNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    base = save_checkpoint(tmp_path / "base.pt", model, opt, None, 5, 2, cfg, extra={"note": "x"})
    net = ObjectKeypointNet(SMALL)
    out = attach_object_net(base, tmp_path / "with.pt", net, SMALL, {"epoch": 3})
    data, before = load_checkpoint(out), load_checkpoint(base)
    assert data["step"] == 5 and data["epoch"] == 2 and data["optimizer"] == before["optimizer"]
    assert data["extra"]["note"] == "x" and data["extra"]["object_net"] == {"epoch": 3}
    loaded, got = load_model(out)
    assert got.object_net == SMALL
    for name, value in net.state_dict().items():
        torch.testing.assert_close(loaded.object_net.state_dict()[name], value, msg=name)
    fresh = MV6DNet(cfg)  # what `mv6d train --resume` builds from config.json
    restore_training_state(data, fresh)
    for name, value in model.state_dict().items():
        torch.testing.assert_close(fresh.state_dict()[name], value, msg=name)


def test_a_second_pass_recentres_the_crops_on_the_predicted_centre():
    scene = make_scene(np.random.default_rng(6))
    labels, logits, c_off, _ = oracle_predictions(scene)
    shift = np.array([0.01, -0.005, 0.0])  # every centre vote 1.1 cm off: the voted centres are too
    pts = torch.as_tensor(scene.points)
    feats = torch.zeros(len(pts), 6, dtype=torch.float64)
    centres = scene.keypoints_ref[:, -1]
    net = OracleObjectNet(scene, centres)
    seen = []

    def forward(xyz, features, class_index):
        # An oracle that also knows where the crop is centred: a crop's first point is its
        # object's first point (the inference's even draw starts there).
        seen.append(xyz.clone())
        out = []
        for b, c in enumerate(class_index.tolist()):
            k = [o.obj_id for o in OBJECTS].index(CLASS_OBJ_IDS[c])
            crop_centre = scene.points[np.flatnonzero(scene.instance == k)[0]] - xyz[b, 0].double().numpy()
            kp_rel = torch.as_tensor(scene.keypoints_ref[k] - crop_centre, dtype=xyz.dtype)
            out.append(kp_rel[None] - xyz[b][:, None, :])
        return torch.stack(out)

    net.forward = forward
    trace = poses_from_predictions(
        pts, logits, c_off + shift, np.zeros((len(pts), 8, 3)), MODEL_KEYPOINTS, InferenceConfig(object_net_passes=2),
        RADII, object_net=net, point_features=feats,
    )  # fmt: skip
    assert len(seen) == 2
    for k, obj in enumerate(OBJECTS):
        i = sorted(o.obj_id for o in OBJECTS).index(obj.obj_id)  # crops come in class order
        own = scene.points[scene.instance == k]
        # pass 1 is centred on the voted centre, pass 2 on the true one the oracle predicted
        for xyz, centre in ((seen[0][i], centres[k] + shift), (seen[1][i], centres[k])):
            d, _ = cKDTree(own - centre).query(xyz.double().numpy())
            assert d.max() < 1e-5
        assert add_m(trace.objects[obj.obj_id].T_ref_obj, scene.T_ref_obj[k], MODEL_POINTS[obj.obj_id]) < 1e-4


def test_with_an_object_net_a_few_points_are_enough():
    from test_inference import _drop_and_shrink

    scene = make_scene(np.random.default_rng(7))
    preds = _drop_and_shrink(oracle_predictions(scene), drop=OBJECTS[0].obj_id, keep_three_of=OBJECTS[1].obj_id)
    _, logits, c_off, k_off = preds
    pts = torch.as_tensor(scene.points)
    feats = torch.zeros(len(pts), 6, dtype=torch.float64)
    cfg = InferenceConfig()
    assert cfg.object_net_min_points <= 3 < cfg.min_points
    plain = poses_from_predictions(pts, logits, c_off, k_off, MODEL_KEYPOINTS, cfg, RADII)
    assert not plain.objects[OBJECTS[1].obj_id].found  # 3 points < min_points
    net = OracleObjectNet(scene, scene.keypoints_ref[:, -1])
    with_net = poses_from_predictions(pts, logits, c_off, k_off, MODEL_KEYPOINTS, cfg, RADII, object_net=net, point_features=feats)
    few = with_net.objects[OBJECTS[1].obj_id]
    assert few.found and few.refined_mask.sum() == 3
    assert add_m(few.T_ref_obj, scene.T_ref_obj[1], MODEL_POINTS[OBJECTS[1].obj_id]) < 1e-4
    strict = InferenceConfig(object_net_min_points=4)
    missing = poses_from_predictions(pts, logits, c_off, k_off, MODEL_KEYPOINTS, strict, RADII, object_net=net, point_features=feats)
    assert missing.objects[OBJECTS[1].obj_id].reason == "too few inliers (3 < 4)"


def test_several_draws_average_the_keypoints_of_distinct_crops():
    scene = make_scene(np.random.default_rng(8))  # 400 points per object > num_points
    _, logits, c_off, k_off = oracle_predictions(scene)
    pts = torch.as_tensor(scene.points)
    feats = torch.zeros(len(pts), 6, dtype=torch.float64)
    net = OracleObjectNet(scene, scene.keypoints_ref[:, -1])
    seen = []

    def forward(xyz, features, class_index):
        # Keypoints that depend on the crop: all 9 at the crop's mean point.
        seen.append(xyz.clone())
        return xyz.mean(dim=1, keepdim=True)[:, :, None, :].expand(-1, -1, 9, -1) - xyz[:, :, None, :]

    net.forward = forward
    traces = {
        d: poses_from_predictions(
            pts, logits, c_off, k_off, MODEL_KEYPOINTS, InferenceConfig(object_net_passes=1, object_net_draws=d),
            RADII, object_net=net, point_features=feats,
        )  # fmt: skip
        for d in (1, 3)
    }
    one, three = seen
    P = net.cfg.num_points
    assert one.shape == (len(OBJECTS), P, 3) and three.shape == (3 * len(OBJECTS), P, 3)
    order = sorted(o.obj_id for o in OBJECTS)  # crops come in class order, draws of an object together
    for k, obj in enumerate(OBJECTS):
        i = order.index(obj.obj_id)
        centre = traces[1].objects[obj.obj_id].centre
        own = scene.points[scene.instance == k] - centre
        crops = three[3 * i : 3 * i + 3].double().numpy()
        torch.testing.assert_close(three[3 * i], one[i])  # the first draw is the single draw
        for crop in crops:  # each crop: P distinct points of the object
            d, j = cKDTree(own).query(crop)
            assert d.max() < 1e-6 and len(set(j.tolist())) == P
        assert not np.allclose(crops[1], crops[2])
        expected = centre + crops.mean(axis=1).mean(axis=0)
        np.testing.assert_allclose(traces[3].objects[obj.obj_id].keypoints, np.tile(expected, (9, 1)), atol=1e-6)
        np.testing.assert_allclose(traces[1].objects[obj.obj_id].keypoints[0], centre + crops[0].mean(axis=0), atol=1e-6)
    again = poses_from_predictions(
        pts, logits, c_off, k_off, MODEL_KEYPOINTS, InferenceConfig(object_net_passes=1, object_net_draws=3),
        RADII, object_net=net, point_features=feats,
    )  # fmt: skip
    torch.testing.assert_close(seen[-1], three)  # a fixed seed: the same crops every call
    for obj in OBJECTS:
        np.testing.assert_array_equal(again.objects[obj.obj_id].keypoints, traces[3].objects[obj.obj_id].keypoints)
    with pytest.raises(ValueError, match="object_net_draws"):
        InferenceConfig(object_net_draws=0)


def test_crop_subset_keeps_each_crops_points_and_surroundings(sample):
    radii = {s.obj_id: _radius(s) for s in SHAPES}
    one = crops_of_sample(sample, radii)
    both = ObjectCropSet.concatenate([one, one])
    ids = [len(one) + 1, 0, len(one) - 1]
    sub = both.subset(ids)
    assert len(sub) == 3 and both.subset(np.arange(len(both))) is both
    for new, old in enumerate(ids):
        for name in ("class_index", "keypoints", "radius_m", "scene_ids"):
            np.testing.assert_array_equal(getattr(sub, name)[new], getattr(both, name)[old])
        np.testing.assert_array_equal(sub.points[sub.start[new] : sub.start[new + 1]], both.points[both.start[old] : both.start[old + 1]])
        np.testing.assert_array_equal(
            sub.near_features[sub.near_start[new] : sub.near_start[new + 1]],
            both.near_features[both.near_start[old] : both.near_start[old + 1]],
        )
    assert len(both.subset([])) == 0


def test_train_objects_extends_its_crop_cache_and_warm_starts(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", scene_ids=(0, 1, 2, 9))
    cfg = tiny_model_config()
    torch.manual_seed(0)
    base = save_checkpoint(tmp_path / "base.pt", MV6DNet(cfg), None, None, 7, 1, cfg)
    out = tmp_path / "objects"
    kw = dict(data=data, out=out, epochs=1, batch_size=4, test_scenes=0, progress=False)
    assert train_objects(checkpoint=base, scenes=1, **kw) == 0
    first = ObjectCropSet.load(out / "crops_train.npz")
    assert set(first.scene_ids.tolist()) == {0}
    assert train_objects(checkpoint=base, scenes=2, **kw) == 0
    grown = ObjectCropSet.load(out / "crops_train.npz")
    assert set(grown.scene_ids.tolist()) == {0, 1}
    kept = grown.subset(np.flatnonzero(grown.scene_ids == 0))  # scene 0 was not rebuilt
    np.testing.assert_array_equal(kept.points, first.points)
    # A second root adds its own cached crops, and the run counts both roots' scenes.
    other = write_tiny_dataset(tmp_path / "other", scene_ids=(3, 4, 9))
    assert train_objects(checkpoint=base, scenes=2, extra_data=(other,), **kw) == 0
    extra = ObjectCropSet.load(out / "crops_train_1.npz")
    assert set(extra.scene_ids.tolist()) == {3, 4}
    assert load_checkpoint(out / "checkpoint.pt")["extra"]["object_net"]["train_scenes"] == 4
    with pytest.raises(SystemExit, match="has no training scenes"):
        empty = write_tiny_dataset(tmp_path / "empty", scene_ids=(9,))
        train_objects(checkpoint=base, extra_data=(empty,), **kw)
    with pytest.raises(SystemExit, match="--warm-start needs an object_net"):
        train_objects(checkpoint=base, warm_start=True, **kw)
    trained = out / "checkpoint.pt"
    shutil.copy(trained, tmp_path / "trained.pt")
    assert train_objects(checkpoint=tmp_path / "trained.pt", warm_start=True, lr=1e-12, out=tmp_path / "warm",
                         **{k: v for k, v in kw.items() if k != "out"}) == 0  # fmt: skip
    before, _ = load_model(tmp_path / "trained.pt")
    after, _ = load_model(tmp_path / "warm" / "checkpoint.pt")
    for name, value in before.object_net.named_parameters():  # a vanishing rate keeps the weights
        torch.testing.assert_close(dict(after.object_net.named_parameters())[name], value, msg=name)


def test_copy_object_nets_script_moves_both_add_ons_and_keeps_the_target(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("copy_object_nets", REPO / "scripts" / "copy_object_nets.py")
    script = importlib.util.module_from_spec(spec)
    sys.modules["copy_object_nets"] = script  # its dataclass looks the module up while being built
    spec.loader.exec_module(script)
    cfg = tiny_model_config()
    torch.manual_seed(1)
    source = save_checkpoint(tmp_path / "source.pt", MV6DNet(cfg), None, None, 9, 0, cfg)
    coarse, refiner = ObjectKeypointNet(SMALL), ObjectKeypointNet(SMALL)
    attach_object_net(source, source, coarse, SMALL, {"epoch": 3})
    attach_object_net(source, source, refiner, SMALL, {"epoch": 2}, part="object_refiner")
    plain = save_checkpoint(tmp_path / "plain.pt", MV6DNet(cfg), None, None, 0, 0, cfg)
    with pytest.raises(SystemExit, match="has no object networks to copy"):
        script.main(script.Args(source=plain, target=source, out=tmp_path / "x.pt"))
    target_model = MV6DNet(cfg)
    target = save_checkpoint(tmp_path / "target.pt", target_model, None, None, 4, 1, cfg, extra={"note": "t"})
    out = script.main(script.Args(source=source, target=target, out=tmp_path / "out.pt"))
    data = load_checkpoint(out)
    assert data["step"] == 4 and data["extra"]["note"] == "t"
    assert data["extra"]["object_refiner"]["epoch"] == 2 and data["extra"]["object_net"]["copied_from"] == str(source)
    loaded, got = load_model(out)
    assert got.object_net == SMALL and got.object_refiner == SMALL
    for net, part in ((coarse, loaded.object_net), (refiner, loaded.object_refiner)):
        for name, value in net.state_dict().items():
            torch.testing.assert_close(part.state_dict()[name], value, msg=name)
    for name, value in target_model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value, msg=name)


def test_crops_cut_in_worker_processes_equal_those_of_the_main_process(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", scene_ids=(0, 1, 2))
    models = load_object_models(data / "models")
    radius = {m.obj_id: m.diameter_m / 2 for m in models}
    dataset = crop_dataset(data, "train", [0, 1, 2], models, points_per_view=400, seed=0)
    serial = build_crop_set(dataset, radius, progress=False)
    parallel = build_crop_set(dataset, radius, progress=False, workers=2)
    assert len(serial) > 0 and sorted(set(serial.scene_ids.tolist())) == [0, 1, 2]
    for field in dataclasses.fields(ObjectCropSet):
        np.testing.assert_array_equal(getattr(parallel, field.name), getattr(serial, field.name), err_msg=field.name)
    with pytest.raises(ValueError, match="workers must be an int >= 0"):
        build_crop_set(dataset, radius, progress=False, workers=-1)
