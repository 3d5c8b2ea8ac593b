"""Training loop on a tiny synthetic dataset: resolved configs, exact resume, files, overfitting.

The dataset: ray-cast spheres and boxes (``test_dataset``'s scenes) written with ``save_scene``,
plus a BOP models folder of the same shapes, so that the training targets, the inference and the
metrics all use the shapes' own keypoints and points. Independent references: an uninterrupted
run for the resumed one, the ground-truth poses for the overfitted network's ADD.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import tyro

from mv6d.cli.train import train as cli_train
from mv6d.data import format as fmt
from mv6d.data.dataset import ConcatMultiViewDataset, LoaderConfig, MultiViewDataset
from mv6d.data.models import load_object_models, save_model_ply
from mv6d.geometry.se3 import make_transform, rotvec_to_matrix
from mv6d.pose.voting import InferenceConfig
from mv6d.model.config import MODEL_PRESETS, ModelConfig, SetAbstractionConfig, model_config, model_config_from_dict
from mv6d.model.network import MV6DNet
from mv6d.train.checkpoint import load_checkpoint, load_model
from mv6d.train.loss import LOSS_KEYS, LossConfig
from mv6d.train.schedule import cyclic_lr_scheduler, triangular2_lr
from mv6d.train.trainer import CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME, TrainConfig, dataset_view_counts, evaluate, resolve_config, train
from mv6d.data.objects import model_info
from test_dataset import POSES, SHAPES, Box, Sphere, make_record, ring_cameras

TINY_SHAPES = SHAPES[1:4]
"""The big ball (obj 1), the box (obj 2) and a small ball (obj 5): all seen by every camera."""


def tiny_model_config() -> ModelConfig:
    """A network small enough for hundreds of CPU steps in a test (about 80k parameters)."""
    return dataclasses.replace(
        model_config("cpu"),
        points_per_view=128,
        image_scale=0.5,
        sa_levels=(
            SetAbstractionConfig(1 / 4, (0.04,), (8,), ((16, 16),)),
            SetAbstractionConfig(1 / 4, (0.1,), (8,), ((32, 32),)),
        ),
        fp_mlps=((32,), (32,)),
        resnet_widths=(8, 16, 16, 16),
        resnet_dilated=True,  # output stride 8: batch norm sees enough values per channel
        psp_pool_sizes=(1, 2),
        psp_branch_width=8,
        psp_bottleneck_width=16,
        psp_up_widths=(16,),
        rgb_feature_width=16,
        fusion_point_width=32,
        fusion_global_widths=(32, 64),
        head_widths=(64,),
    )


def write_models(folder: Path, shapes=TINY_SHAPES, only_shapes: bool = False) -> None:
    """A BOP models folder of all 11 obj_ids: the given shapes, small balls for the others
    (``only_shapes``: the shapes alone, with their own obj_ids)."""
    folder.mkdir(parents=True, exist_ok=True)
    by_id = {s.obj_id: s for s in shapes}
    info, keypoints = {}, {}
    for obj_id in sorted(by_id) if only_shapes else range(1, 12):
        shape = by_id.get(obj_id, Sphere(obj_id, 0.02))
        if isinstance(shape, Sphere):
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=shape.radius_m)
        else:
            mesh = trimesh.creation.box(extents=2 * np.asarray(shape.half_m))
        mesh.visual.vertex_colors = np.tile([128, 128, 128, 255], (len(mesh.vertices), 1)).astype(np.uint8)
        save_model_ply(folder / f"obj_{obj_id:06d}.ply", mesh)
        points, _ = trimesh.sample.sample_surface(mesh, 400, seed=obj_id)
        np.savetxt(folder / f"obj_{obj_id:06d}_points.xyz", points * 1000.0)
        keypoints[str(obj_id)] = (shape.keypoints() * 1000.0).tolist()
        info[str(obj_id)] = {"diameter": float(np.ptp(points, axis=0).max() * 1000.0)}
    fmt.dump_json(folder / "models_info.json", info)
    fmt.dump_json(folder / "keypoints.json", keypoints)


def write_tiny_dataset(
    root: Path, scene_ids=(0, 1), rig: str = "fixcam", shapes=TINY_SHAPES, poses=POSES[1:4], cameras=None,
    only_shapes: bool = False,
) -> Path:
    """Scenes of ``shapes`` (each scene moves them a little), models, split and rig files.

    ``cameras``: ``(V, 4, 4)`` camera poses of every scene; None: ``ring_cameras(3)``.
    ``only_shapes``: the models folder holds the shapes alone (else all 11 MV-YCB ids).
    """
    root.mkdir(parents=True, exist_ok=True)
    for sid in scene_ids:
        moved = np.array(poses, dtype=np.float64)
        moved[:, 0, 3] += 0.01 * (sid % 3)
        moved[:, 1, 3] -= 0.01 * (sid % 2)
        record = make_record(sid, shapes=shapes, poses=moved, T_world_cam=cameras)
        fmt.save_scene(fmt.scene_dir(root, sid), record)
    fmt.save_split_json(root)
    fmt.dump_json(root / "dataset_info.json", {"generator": "test", "rig": rig})
    write_models(root / "models", shapes, only_shapes)
    return root


def write_tiny_pbr(root: Path, arrangements=2, shapes=TINY_SHAPES, poses=POSES[1:4], camera=None) -> Path:
    """A ``train_pbr`` chunk of ``arrangements`` arrangements of ``shapes`` (moved as in
    :func:`write_tiny_dataset`), each seen by 25 cameras within 2 degrees of ``camera`` (a BOP
    root: ``train_pbr/000000/`` and a models folder of the shapes alone)."""
    from mv6d.data.bop_writer import write_pbr_chunk
    from mv6d.data.layouts import PBR_VIEWS

    camera = ring_cameras(3, distance_m=0.4)[1] if camera is None else camera
    turns = np.radians(np.linspace(-2.0, 2.0, PBR_VIEWS))
    target = np.array([0.0, 0.0, 0.03])
    cameras = []
    for a in turns:  # turned about the vertical through the target
        turn = make_transform(rotvec_to_matrix([0.0, 0.0, a]), target - rotvec_to_matrix([0.0, 0.0, a]) @ target)
        cameras.append(turn @ camera)
    records = []
    for sid in range(arrangements):
        moved = np.array(poses, dtype=np.float64)
        moved[:, 0, 3] += 0.01 * (sid % 3)
        moved[:, 1, 3] -= 0.01 * (sid % 2)
        records.append(make_record(sid, shapes=shapes, poses=moved, T_world_cam=np.stack(cameras)))
    write_pbr_chunk(root / "train_pbr", 0, records)
    write_models(root / "models", shapes, only_shapes=True)
    return root


# -- shared fixtures ----------------------------------------------------------------------------



@pytest.fixture
def tiny_presets(monkeypatch):
    """Register the tiny networks as presets the trainer can name."""
    monkeypatch.setitem(MODEL_PRESETS, "tiny", tiny_model_config())
    # random centroid sampling draws from the global torch stream in training: an exact resume
    # must restore it
    random_sampling = dataclasses.replace(tiny_model_config(), points_per_view=64, sampling="random")
    monkeypatch.setitem(MODEL_PRESETS, "tiny-random", random_sampling)


@pytest.fixture(scope="module")
def three_view_data(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("fixcam"))


def _metrics(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / METRICS_NAME).read_text().splitlines()]


# -- learning-rate schedule ---------------------------------------------------------------------


@pytest.mark.parametrize("cycle_steps", [2, 7, 10])
def test_scheduler_follows_the_triangular2_closed_form(cycle_steps):
    base, peak = 1e-5, 1e-3
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    sched = cyclic_lr_scheduler(opt, base, peak, cycle_steps)
    for step in range(5 * cycle_steps):
        expected = triangular2_lr(step, base, peak, cycle_steps)
        assert opt.param_groups[0]["lr"] == pytest.approx(expected, rel=1e-9, abs=1e-15)
        opt.step()
        sched.step()
    # known points of the closed form: half cycle h
    h = cycle_steps / 2
    if h == int(h):
        h = int(h)
        assert triangular2_lr(0, base, peak, cycle_steps) == base
        assert triangular2_lr(h, base, peak, cycle_steps) == pytest.approx(peak)
        assert triangular2_lr(2 * h, base, peak, cycle_steps) == pytest.approx(base)
        assert triangular2_lr(3 * h, base, peak, cycle_steps) == pytest.approx(base + (peak - base) / 2)
        assert triangular2_lr(5 * h, base, peak, cycle_steps) == pytest.approx(base + (peak - base) / 4)


def test_triangular2_by_smiths_definition():
    """Smith (2017): within cycle c the rate rises linearly, peaks (max - base) / 2^(c-1) above base."""
    base, peak, cycle = 0.1, 1.1, 8
    for c in range(1, 5):
        start = (c - 1) * cycle
        height = (peak - base) / 2 ** (c - 1)
        for i in range(cycle + 1):
            expected = base + height * (i / 4 if i <= 4 else (8 - i) / 4)
            assert triangular2_lr(start + i, base, peak, cycle) == pytest.approx(expected, abs=1e-12)


def test_scheduler_state_round_trips_through_torch_save(tmp_path):
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    sched = cyclic_lr_scheduler(opt, 1e-4, 1e-2, 6)
    for _ in range(4):
        opt.step()
        sched.step()
    torch.save(sched.state_dict(), tmp_path / "s.pt")
    opt2 = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    sched2 = cyclic_lr_scheduler(opt2, 1e-4, 1e-2, 6)
    sched2.load_state_dict(torch.load(tmp_path / "s.pt", weights_only=True))
    for _ in range(10):
        opt.step()
        sched.step()
        opt2.step()
        sched2.step()
        assert sched2.get_last_lr() == sched.get_last_lr()


def test_schedule_errors():
    with pytest.raises(ValueError, match="cycle_steps must be an int >= 2"):
        triangular2_lr(0, 1e-5, 1e-3, 1)
    with pytest.raises(ValueError, match="max_lr must be >= base_lr"):
        triangular2_lr(0, 1e-3, 1e-5, 10)
    with pytest.raises(ValueError, match="step must be an int >= 0"):
        triangular2_lr(-1, 1e-5, 1e-3, 10)
    with pytest.raises(ValueError, match="base_lr must be a finite number > 0"):
        cyclic_lr_scheduler(torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))]), 0.0, 1e-3, 10)


# -- configuration ------------------------------------------------------------------------------


def test_resolve_config_reads_the_rig(three_view_data, tmp_path):
    cfg = resolve_config(TrainConfig(data=three_view_data, out=tmp_path, model="cpu", steps=30))
    assert cfg.view_counts == (3,)
    assert cfg.points_per_view == model_config("cpu").points_per_view
    assert cfg.cycle_steps == 10 and cfg.models_dir == three_view_data / "models"
    # A dataset without its own models folder reads the project's: no path of this clone recorded.
    bare = tmp_path / "bare"
    shutil.copytree(three_view_data, bare, ignore=shutil.ignore_patterns("models"))
    assert resolve_config(TrainConfig(data=bare, out=tmp_path, model="cpu", steps=30)).models_dir is None
    moving = tmp_path / "moving"
    shutil.copytree(three_view_data, moving)
    fmt.dump_json(moving / "dataset_info.json", {"rig": "movingcam"})
    assert dataset_view_counts(moving) == (1, 2, 3)
    explicit = resolve_config(TrainConfig(data=moving, view_counts=(2, 1), points_per_view=77, cycle_steps=8))
    assert explicit.view_counts == (1, 2) and explicit.points_per_view == 77 and explicit.cycle_steps == 8
    fmt.dump_json(moving / "dataset_info.json", {"rig": "spincam"})
    with pytest.raises(ValueError, match="names rig 'spincam'.*give TrainConfig.view_counts explicitly"):
        resolve_config(TrainConfig(data=moving))
    (moving / "dataset_info.json").unlink()
    with pytest.raises(ValueError, match="dataset_info.json is missing"):
        resolve_config(TrainConfig(data=moving))
    assert resolve_config(TrainConfig(data=moving, view_counts=(3,))).view_counts == (3,)


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match=r"TrainConfig.model must be one of the presets \['cpu', 'paper'\]"):
        TrainConfig(model="huge")
    with pytest.raises(ValueError, match="TrainConfig.steps must be an int >= 1"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="TrainConfig.max_lr must be >= base_lr"):
        TrainConfig(base_lr=1e-2, max_lr=1e-3)
    with pytest.raises(ValueError, match="TrainConfig.view_counts must be a non-empty tuple"):
        TrainConfig(view_counts=())
    with pytest.raises(ValueError, match="TrainConfig.amp must be"):
        TrainConfig(amp="fp8")
    with pytest.raises(ValueError, match="TrainConfig.camera_poses must be 'true' or 'nominal'"):
        TrainConfig(camera_poses="noisy")
    with pytest.raises(ValueError, match=r"data folder .*nowhere does not exist"):
        resolve_config(TrainConfig(data=tmp_path / "nowhere"))
    with pytest.raises(ValueError, match="is not a dataset root: no split.json"):
        resolve_config(TrainConfig(data=tmp_path))


# -- the loop: files, exact resume --------------------------------------------------------------


def _resume_config(data: Path, out: Path, **kw) -> TrainConfig:
    settings = dict(
        data=data, out=out, model="tiny-random", steps=7, cycle_steps=4, max_lr=1e-2, base_batch_size=2,
        eval_every=4, eval_scenes=1, eval_split="train", checkpoint_every=100, log_every=1, num_workers=0,
        progress=False, seed=1,
    )  # fmt: skip
    return TrainConfig(**{**settings, **kw})


def test_resume_continues_exactly(three_view_data, tmp_path, tiny_presets, monkeypatch):
    # 2 scenes x 3 rotations = 6 items, batches of 2: 3 steps per epoch, so resuming after
    # step 4 re-enters epoch 1 at position 1 and then crosses into epoch 2.
    straight = _resume_config(three_view_data, tmp_path / "straight", num_workers=1)
    ckpt = train(straight)
    assert ckpt == straight.out / CHECKPOINT_NAME

    split = _resume_config(three_view_data, tmp_path / "split")
    train(dataclasses.replace(split, steps=4))
    assert load_checkpoint(split.out / CHECKPOINT_NAME)["step"] == 4
    drift = dataclasses.replace(split, out=tmp_path / "drift")
    shutil.copytree(split.out, drift.out)
    with open(split.out / METRICS_NAME, "a") as f:  # a line logged after the checkpoint by a run that died
        f.write(json.dumps({"kind": "train", "step": 5, "total": -1.0}) + "\n")
    train(split, resume=True)

    a, b = load_checkpoint(straight.out / CHECKPOINT_NAME), load_checkpoint(split.out / CHECKPOINT_NAME)
    assert a["step"] == b["step"] == 7 and a["epoch"] == b["epoch"] == 2
    for name, value in a["model"].items():
        assert torch.equal(value, b["model"][name]), name
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.equal(sa["exp_avg"], sb["exp_avg"]) and torch.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])
    assert a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"] == 7
    # The logs agree line by line, evaluations included; the stale step-5 line is gone.
    rows = lambda out: [{k: v for k, v in r.items() if k != "steps_per_s"} for r in _metrics(out)]  # noqa: E731
    assert rows(straight.out) == rows(split.out)
    steps = [(r["kind"], r["step"]) for r in rows(split.out)]
    expected = [("train", s) for s in range(1, 5)] + [("eval", 4)] + [("train", s) for s in range(5, 8)] + [("eval", 7)]
    assert steps == expected
    assert set(rows(split.out)[4]["views"]) == {"3"}  # one report per view count

    # Negative control: resumed without the random states, the run drifts.
    monkeypatch.setattr("mv6d.train.trainer.set_rng_state", lambda state: None)
    train(drift, resume=True)
    c = load_checkpoint(drift.out / CHECKPOINT_NAME)
    assert not all(torch.equal(v, c["model"][k]) for k, v in a["model"].items())


def test_run_files_and_refusals(three_view_data, tmp_path, tiny_presets):
    cfg = dataclasses.replace(_resume_config(three_view_data, tmp_path / "run"), steps=2, eval_every=0, log_every=5)
    train(cfg)
    assert sorted(p.name for p in cfg.out.iterdir()) == [CONFIG_NAME, CHECKPOINT_NAME, METRICS_NAME]
    config = json.loads((cfg.out / CONFIG_NAME).read_text())
    assert config["train_config"]["view_counts"] == [3] and config["train_config"]["points_per_view"] == 64
    assert model_config_from_dict(config["model_config"]) == MODEL_PRESETS["tiny-random"]
    assert config["steps_per_epoch"] == 3
    rows = _metrics(cfg.out)
    assert [r["step"] for r in rows] == [2]  # log_every 5, but the last step is always logged
    assert set(LOSS_KEYS) <= set(rows[0]) and rows[0]["lr"] > 0
    model, model_cfg = load_model(cfg.out / CHECKPOINT_NAME, expected_cfg=MODEL_PRESETS["tiny-random"])
    assert not model.training

    with pytest.raises(ValueError, match="already exists: pass resume=True"):
        train(cfg)
    with pytest.raises(ValueError, match="cannot resume: .* does not exist"):
        train(dataclasses.replace(cfg, out=tmp_path / "empty"), resume=True)
    with pytest.raises(ValueError, match=r"the training config differs in \['max_lr', 'seed'\]"):
        train(dataclasses.replace(cfg, seed=5, max_lr=2e-2, steps=3), resume=True)
    # a checkpoint written before a config field existed resumes as if it held the default
    data = torch.load(cfg.out / CHECKPOINT_NAME, weights_only=True)
    del data["train_config"]["camera_poses"]
    del data["train_config"]["loss"]["class_balance"]  # nested configs too
    torch.save(data, cfg.out / CHECKPOINT_NAME)
    # a finished run resumed with the same steps has nothing to do
    assert train(cfg, resume=True) == cfg.out / CHECKPOINT_NAME
    assert load_checkpoint(cfg.out / CHECKPOINT_NAME)["step"] == 2
    # a nested field that differs from the stored value still refuses
    balanced = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, class_balance=0.5))
    with pytest.raises(ValueError, match=r"the training config differs in \['loss'\]"):
        train(balanced, resume=True)


def test_extra_data_joins_the_training_set(three_view_data, tmp_path, tiny_presets):
    other = tmp_path / "other"
    shutil.copytree(three_view_data, other)
    cfg = dataclasses.replace(_resume_config(three_view_data, tmp_path / "run"), steps=2, eval_every=0)
    train(dataclasses.replace(cfg, extra_data=(other,)))
    config = json.loads((cfg.out / CONFIG_NAME).read_text())
    assert config["steps_per_epoch"] == 6  # twice the 3 steps of one root
    assert config["train_config"]["extra_data"] == [str(other)]

    # The second root's items are its own scenes, drawn with another seed.
    models = load_object_models(three_view_data / "models")
    loader = LoaderConfig(points_per_view=64, seed=1)
    parts = [MultiViewDataset(root, "train", models, [(0, 1, 2)], dataclasses.replace(loader, seed=1 + i))
             for i, root in enumerate((three_view_data, other))]  # fmt: skip
    joined = ConcatMultiViewDataset(parts)
    assert len(joined) == 2 * len(parts[0]) and joined.item_view_counts == 2 * parts[0].item_view_counts
    joined.set_epoch(3)
    assert parts[0].epoch == parts[1].epoch == 3
    first, second = joined[0], joined[len(parts[0])]
    assert first.scene_id == second.scene_id
    assert not torch.equal(first.points, second.points)

    # A root of another rig is refused, naming both.
    scene = fmt.scene_dir(other, fmt.load_split_json(other)["train"][0])
    cameras = json.loads((scene / "scene_camera.json").read_text())
    (scene / "scene_camera.json").write_text(json.dumps(dict(list(cameras.items())[:2])))
    with pytest.raises(ValueError, match=r"extra data folder .*other has 2 cameras per scene, .* has 3"):
        resolve_config(dataclasses.replace(cfg, extra_data=(other,)))
    with pytest.raises(ValueError, match="extra data folder .*nowhere does not exist"):
        resolve_config(dataclasses.replace(cfg, extra_data=(tmp_path / "nowhere",)))


def test_init_from_starts_a_new_run_from_a_checkpoints_weights(three_view_data, tmp_path, tiny_presets, capsys):
    first = dataclasses.replace(_resume_config(three_view_data, tmp_path / "first"), steps=2, eval_every=0)
    train(first)
    start = load_checkpoint(first.out / CHECKPOINT_NAME)

    # zero steps of the new run would be its initial weights: check them through a 1-step run
    # at a negligible rate, so the weights move only by Adam's first tiny step
    tuned = dataclasses.replace(first, out=tmp_path / "tuned", init_from=first.out / CHECKPOINT_NAME,
                                steps=1, base_lr=1e-12, max_lr=1e-12)  # fmt: skip
    train(tuned)
    after = load_checkpoint(tuned.out / CHECKPOINT_NAME)
    assert after["step"] == 1 and after["scheduler"]["last_epoch"] == 1  # a fresh step count and schedule
    weights = [name for name, v in start["model"].items() if v.is_floating_point() and "running_" not in name]
    moved = [name for name in weights if not torch.allclose(start["model"][name], after["model"][name], atol=1e-6)]
    assert weights and moved == []  # (batch-norm statistics do move in a training step)
    # negative control: a random start differs from the first run's weights
    fresh = dataclasses.replace(tuned, out=tmp_path / "fresh", init_from=None, seed=7)
    train(fresh)
    other = load_checkpoint(fresh.out / CHECKPOINT_NAME)["model"]
    assert any(not torch.allclose(start["model"][name], other[name], atol=1e-6) for name in weights)

    # another network, or no file: one clear line from the CLI
    with pytest.raises(SystemExit, match="holds a model config that differs"):
        cli_train(config="tiny", data=three_view_data, out=tmp_path / "c", init_from=first.out / CHECKPOINT_NAME)
    with pytest.raises(SystemExit, match="--init-from checkpoint .*missing.pt does not exist"):
        cli_train(config="tiny-random", data=three_view_data, out=tmp_path / "c", init_from=tmp_path / "missing.pt")


def test_image_seg_loss_adds_a_head_that_learns_and_resumes(three_view_data, tmp_path, tiny_presets):
    cfg = dataclasses.replace(
        _resume_config(three_view_data, tmp_path / "aux"), steps=6, eval_every=0,
        loss=LossConfig(keypoint_weight=0.0, image_seg_weight=1.0),
    )  # fmt: skip
    train(dataclasses.replace(cfg, steps=3))
    train(cfg, resume=True)  # the head's weights and Adam state resume with the rest
    rows = _metrics(cfg.out)
    assert [r["step"] for r in rows] == list(range(1, 7))
    first, last = rows[0]["image_seg"], rows[-1]["image_seg"]
    assert all(math.isfinite(r["image_seg"]) for r in rows) and last < 0.9 * first, (first, last)
    stored = json.loads((cfg.out / CONFIG_NAME).read_text())
    assert stored["model_config"]["image_seg_head"] is True
    assert stored["train_config"]["loss"]["image_seg_weight"] == 1.0
    # still the preset's network for loading and inference (the head is a training aid)
    model, model_cfg = load_model(cfg.out / CHECKPOINT_NAME, expected_cfg=MODEL_PRESETS["tiny-random"])
    assert model_cfg.image_seg_head and model.image_seg is not None
    # a run without the term resumes or starts from it: the head is dropped; and back again
    with pytest.raises(ValueError, match="image_seg_weight"):
        train(dataclasses.replace(cfg, steps=7, loss=LossConfig(keypoint_weight=0.0)), resume=True)
    plain = dataclasses.replace(cfg, out=tmp_path / "plain", steps=1, loss=LossConfig(), init_from=cfg.out / CHECKPOINT_NAME)
    train(plain)
    assert "image_seg.weight" not in load_checkpoint(plain.out / CHECKPOINT_NAME)["model"]
    again = dataclasses.replace(cfg, out=tmp_path / "again", steps=1, init_from=plain.out / CHECKPOINT_NAME)
    train(again)
    assert "image_seg.weight" in load_checkpoint(again.out / CHECKPOINT_NAME)["model"]


def test_image_only_stage_trains_the_cnn_alone_and_seeds_a_full_run(three_view_data, tmp_path, tiny_presets):
    cfg = dataclasses.replace(
        _resume_config(three_view_data, tmp_path / "img"), steps=4, eval_every=4, image_only=True,
        loss=LossConfig(image_seg_weight=1.0),
    )  # fmt: skip
    train(cfg)
    rows = _metrics(cfg.out)
    assert [r["kind"] for r in rows] == ["train"] * 4  # no evaluation of a network without trained heads
    assert set(rows[0]) == {"kind", "step", "lr", "total", "image_seg", "steps_per_s"}
    assert rows[-1]["image_seg"] < rows[0]["image_seg"]
    # only the CNN and the head moved: every other weight is still the seeded initial one
    torch.manual_seed(cfg.seed)
    initial = MV6DNet(dataclasses.replace(MODEL_PRESETS["tiny-random"], image_seg_head=True)).state_dict()
    trained = load_checkpoint(cfg.out / CHECKPOINT_NAME)["model"]
    moved = {k.split(".", 1)[0] for k, v in trained.items() if v.is_floating_point() and not torch.equal(v, initial[k])}
    assert moved == {"cnn", "image_seg"}
    # the second stage starts the whole network from it
    full = dataclasses.replace(cfg, out=tmp_path / "full", image_only=False, init_from=cfg.out / CHECKPOINT_NAME,
                               steps=1, eval_every=0, base_lr=1e-12, max_lr=1e-12)  # fmt: skip
    train(full)
    after = load_checkpoint(full.out / CHECKPOINT_NAME)["model"]
    cnn = [k for k, v in trained.items() if k.startswith("cnn.") and v.is_floating_point() and "running_" not in k]
    assert cnn and all(torch.allclose(after[k], trained[k], atol=1e-6) for k in cnn)
    assert {"seg", "centre", "keypoints", "image_seg"} <= set(_metrics(full.out)[0])
    with pytest.raises(ValueError, match="needs loss.image_seg_weight > 0"):
        dataclasses.replace(cfg, loss=LossConfig())


def test_cli_checks_its_arguments(three_view_data, tmp_path, tiny_presets, capsys):
    presets = r"\['cpu', 'paper', 'tiny', 'tiny-random'\]"
    with pytest.raises(SystemExit, match=rf"unknown config 'huge'; choose one of {presets}"):
        cli_train(config="huge", data=three_view_data, out=tmp_path / "a")
    with pytest.raises(SystemExit, match="data folder .*nowhere does not exist"):
        cli_train(config="tiny", data=tmp_path / "nowhere", out=tmp_path / "a")
    with pytest.raises(SystemExit, match="cannot resume, .*latest.pt does not exist"):
        cli_train(config="tiny", data=three_view_data, out=tmp_path / "a", resume=True)
    with pytest.raises(SystemExit, match="TrainConfig.steps must be an int >= 1"):
        cli_train(config="tiny", data=three_view_data, out=tmp_path / "a", steps=0)
    # tyro parses the signature; one step runs end to end
    args = ["--config", "tiny-random", "--data", str(three_view_data), "--out", str(tmp_path / "b"), "--steps", "1",
            "--eval-every", "0", "--num-workers", "0", "--no-progress", "--view-counts", "3", "--keypoint-weight", "0",
            "--image-seg-weight", "0.5", "--class-balance", "0.5"]  # fmt: skip
    assert tyro.cli(cli_train, args=args) == 0
    assert f"checkpoint: {tmp_path / 'b' / CHECKPOINT_NAME}" in capsys.readouterr().out
    stored = json.loads((tmp_path / "b" / "config.json").read_text())["train_config"]
    assert stored["loss"]["keypoint_weight"] == 0.0 and stored["loss"]["centre_weight"] == 12.0
    assert stored["loss"]["image_seg_weight"] == 0.5 and stored["loss"]["class_balance"] == 0.5
    image_args = ["--config", "tiny-random", "--data", str(three_view_data), "--out", str(tmp_path / "i"), "--steps", "1",
                  "--num-workers", "0", "--no-progress", "--image-only", "--image-seg-weight", "1"]  # fmt: skip
    assert tyro.cli(cli_train, args=image_args) == 0
    assert json.loads((tmp_path / "i" / "config.json").read_text())["train_config"]["image_only"] is True
    with pytest.raises(SystemExit, match="needs loss.image_seg_weight > 0"):
        cli_train(config="tiny", data=three_view_data, out=tmp_path / "a", image_only=True)
    with pytest.raises(SystemExit, match="LossConfig.seg_weight must be a finite number >= 0"):
        cli_train(config="tiny", data=three_view_data, out=tmp_path / "a", seg_weight=-1.0)
    with pytest.raises(SystemExit, match="already exists; pass --resume"):
        tyro.cli(cli_train, args=args)


def test_evaluate_needs_one_view_list_per_scene_and_view_count(three_view_data):
    models = load_object_models(three_view_data / "models")
    lists = [(0, 1, 2), (1, 2, 0)]
    rotations = MultiViewDataset(three_view_data, "train", models, lists, LoaderConfig(points_per_view=64))
    with pytest.raises(ValueError, match=r"scene 0 with two view lists of 3 views \(\(0, 1, 2\) and \(1, 2, 0\)\)"):
        evaluate(MV6DNet(tiny_model_config()), rotations, model_info(models), InferenceConfig())


# -- overfitting --------------------------------------------------------------------------------

OVERFIT_SHAPES = (Sphere(13, 0.05), Box(16, (0.04, 0.03, 0.025)), Sphere(21, 0.04))
"""Three objects with YCB-V ids outside the MV-YCB ones (bowl, wood block, foam brick there)."""
OVERFIT_POSES = np.stack(
    [
        make_transform(np.eye(3), [0.0, 0.0, 0.05]),
        make_transform(rotvec_to_matrix([0.0, 0.0, 0.5]), [0.12, 0.02, 0.025]),
        make_transform(rotvec_to_matrix([0.3, 0.2, 0.1]), [-0.10, 0.08, 0.04]),
    ]
)


def test_overfits_two_scenes(tmp_path, tiny_presets, monkeypatch, capsys):
    """A few hundred steps on the two arrangements of a ``train_pbr`` chunk of a 3-object set with
    other BOP ids, given only as a BOP models folder: the loss collapses and ADD < 1 cm on them;
    ``mv6d eval`` and ``launch.py --export`` then need no flag but the data, and ``--symmetric``
    picks which objects ADD(-S) scores with ADD-S.

    One-view samples, the 25 cameras within 2 degrees of each other: with cameras far apart the
    keypoint offsets of a ball depend on which camera is the reference, which a tiny network
    learns far more slowly.
    """
    data = write_tiny_pbr(tmp_path / "data", shapes=OVERFIT_SHAPES, poses=OVERFIT_POSES)
    monkeypatch.setitem(MODEL_PRESETS, "tiny-512", dataclasses.replace(tiny_model_config(), points_per_view=512))
    steps = 400
    cfg = TrainConfig(
        data=data, out=tmp_path / "run", model="tiny-512", steps=steps, base_lr=1e-4, max_lr=1e-2, cycle_steps=steps,
        augment=False, eval_every=0, checkpoint_every=steps, log_every=1, num_workers=0, progress=False,
        view_counts=(1,),
    )  # fmt: skip
    train(cfg)
    totals = [r["total"] for r in _metrics(cfg.out)]
    assert len(totals) == steps
    final = float(np.mean(totals[-10:]))
    assert final < 0.2 and final < 0.02 * totals[0], (totals[0], final)

    model, model_cfg = load_model(cfg.out / CHECKPOINT_NAME)
    assert model_cfg.classes == (13, 16, 21) and model_cfg.num_classes == 4  # the class head fits the set
    models = load_object_models(data / "models")
    loader = LoaderConfig(points_per_view=512, seed=7, class_obj_ids=model_cfg.classes)
    scenes = MultiViewDataset(data, "train", models, [(0,)], loader)
    reports = evaluate(model, scenes, model_info(models), InferenceConfig())
    (report, results), = reports.values()
    assert len(results) == 6  # 2 scenes x 3 objects, each estimated
    add_mm = {(r.scene_id, r.obj_id): round(r.errors.add_m * 1e3, 1) for r in results}
    assert max(add_mm.values()) < 10.0, add_mm
    assert report.all.add_or_adds_below_pct == 100.0

    # mv6d eval: the checkpoint and the data are all it needs; the symmetry rule is recorded.
    from mv6d.cli.eval import eval_checkpoint
    from mv6d.eval.document import EvalDocument

    docs = {}
    for rule in ("bop", "posecnn", "16"):
        out = tmp_path / f"eval_{rule}.json"
        given = {} if rule == "bop" else {"symmetric": rule}  # bop: the default
        assert eval_checkpoint(cfg.out / CHECKPOINT_NAME, data, split="train", views="1", json=out, progress=False, **given) == 0
        docs[rule] = EvalDocument.load(out)
    assert [docs[r].symmetric_rule for r in docs] == ["bop", "posecnn", "ids 16"]
    for rule, symmetric in (("bop", set()), ("posecnn", {13, 16, 21}), ("16", {16})):  # unnamed: by YCB-V id
        objects = docs[rule].runs[0].objects
        assert len(objects) == 6
        for o in objects:
            assert o.add_or_adds_m == (o.adds_m if o.obj_id in symmetric else o.add_m), (rule, o.obj_id)
    assert any(o.add_m != o.adds_m for o in docs["bop"].runs[0].objects)  # the rules do differ here
    with pytest.raises(SystemExit, match="symmetric must be one of"):
        eval_checkpoint(cfg.out / CHECKPOINT_NAME, data, split="train", views="1", symmetric="round", progress=False)
    with pytest.raises(SystemExit, match=r"symmetric obj_ids \[4\] are not in the object set \[13, 16, 21\]"):
        eval_checkpoint(cfg.out / CHECKPOINT_NAME, data, split="train", views="1", symmetric="4", progress=False)

    # launch.py --export draws the scene with the dataset's own models and no other flag.
    from workbench.launcher import main as launch

    png = tmp_path / "overlay.png"
    assert launch(["--data", str(data), "--scene", "0", "--checkpoint", str(cfg.out / CHECKPOINT_NAME),
                   "--export", str(png)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert png.is_file() and "wrote" in printed
    assert "bop-pbr: train_pbr/ (train): 2 pbr scenes" in printed  # eval and launch say what they found
    # Models whose keypoints differ from those the checkpoint was trained with are refused.
    moved = tmp_path / "moved"
    shutil.copytree(data, moved)
    table = json.loads((moved / "models" / "keypoints.json").read_text())
    table["16"][0][0] += 5.0  # mm
    (moved / "models" / "keypoints.json").write_text(json.dumps(table))
    with pytest.raises(SystemExit, match=r"trained with other keypoints for obj_id 16 \(obj_000016, by 5.00 mm\)"):
        eval_checkpoint(cfg.out / CHECKPOINT_NAME, moved, split="train", views="1", progress=False)

    # A dataset of objects the checkpoint does not know is refused in one message naming them.
    other = write_tiny_dataset(tmp_path / "other", shapes=TINY_SHAPES, cameras=ring_cameras(3, distance_m=0.4)[1:2])
    with pytest.raises(SystemExit, match=r"trained on objects the models lack: obj_id 13 \(obj_000013\), 16"):
        eval_checkpoint(cfg.out / CHECKPOINT_NAME, other, split="train", views="1", progress=False)
    write_models(other / "models", OVERFIT_SHAPES + TINY_SHAPES, only_shapes=True)
    refused = tmp_path / "refused.json"
    with pytest.raises(SystemExit, match=r"objects the checkpoint or the models do not know: obj_id 1 \(scene 0\), 2 \(scene 0\), 5 \(scene 0\); the checkpoint's classes are \(13, 16, 21\)"):
        eval_checkpoint(cfg.out / CHECKPOINT_NAME, other, split="train", views="1", json=refused, progress=False)
    assert not refused.exists()  # nothing written


def test_bf16_autocast_trains_on_the_cpu(three_view_data, tmp_path, tiny_presets):
    base = dataclasses.replace(_resume_config(three_view_data, tmp_path / "fp32"), steps=3, eval_every=0)
    train(base)
    bf16 = dataclasses.replace(base, out=tmp_path / "bf16", amp="bf16")
    train(bf16)
    plain, mixed = _metrics(base.out), _metrics(bf16.out)
    assert [r["step"] for r in mixed] == [1, 2, 3]
    # the same batches and initial weights: bf16 products round differently, but only a little
    first_plain, first_mixed = plain[0]["total"], mixed[0]["total"]
    assert first_mixed != first_plain and math.isclose(first_mixed, first_plain, rel_tol=0.05), (first_plain, first_mixed)
    assert all(math.isfinite(r["total"]) for r in mixed)
    stored = load_checkpoint(bf16.out / CHECKPOINT_NAME)["model"].values()
    assert {v.dtype for v in stored if v.is_floating_point()} == {torch.float32}  # float32 weights
    # a float32 run may go on under bf16 (precision is not part of the run's state)
    train(dataclasses.replace(base, steps=5, amp="bf16"), resume=True)
    assert [r["step"] for r in _metrics(base.out)] == [1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="amp='fp16' needs CUDA; on the CPU use 'bf16'"):
        train(dataclasses.replace(base, out=tmp_path / "fp16", amp="fp16", device="cpu"))


def test_many_camera_scenes_draw_their_partner_views_every_epoch(tmp_path):
    from mv6d.train.trainer import view_lists_for

    lists, redraw = view_lists_for(3, (1, 2, 3))  # MovingCam-like: every combination, as the paper
    assert not redraw and sum(len(v) for v in lists.values()) == 3 + 6 + 3
    lists, redraw = view_lists_for(25, (1, 2, 3, 4))  # a PBR arrangement: one list per reference camera
    assert redraw and {v: len(ls) for v, ls in lists.items()} == {1: 25, 2: 25, 3: 25, 4: 25}
    assert [ls[0][0] for ls in lists.values()] == [0, 0, 0, 0] and lists[3][24] == (24, 0, 1)

    data = write_tiny_pbr(tmp_path / "pbr", arrangements=1)
    models = load_object_models(data / "models")
    loader = LoaderConfig(points_per_view=64, seed=0, class_obj_ids=(1, 2, 5))
    dataset = MultiViewDataset(data, "train", models, {3: [(4, 5, 6)]}, loader, redraw_partners=True)
    drawn = []
    for epoch in range(4):
        dataset.set_epoch(epoch)
        drawn.append(dataset[0].view_list)
    assert all(v[0] == 4 and len(set(v)) == 3 for v in drawn)  # the reference stays
    assert len(set(drawn)) > 1  # the partners change with the epoch
    dataset.set_epoch(1)
    assert dataset[0].view_list == drawn[1]  # and are the same for the same epoch
