"""Checkpoints: round trips under ``weights_only=True``, atomic writes, and clear errors.

Independent references: the live objects a checkpoint was made from (parameters, optimiser
moments, scheduler rates, random streams) compared with what comes back; damaged files made
by hand (truncated, garbage, a bare state dict, missing keys).
"""

from __future__ import annotations

import dataclasses
import json
import random

import numpy as np
import pytest
import torch

from mv6d.data.dataset import LoaderConfig, build_sample, collate_multiview
from mv6d.data.seeds import sample_seed_sequence
from mv6d.model.network import MV6DNet
from mv6d.train.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model,
    restore_training_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
    to_plain,
)
from mv6d.train.loss import loss_dict
from mv6d.train.schedule import cyclic_lr_scheduler
from mv6d.train.trainer import TrainConfig
from test_dataset import KEYPOINTS, make_record
from test_train import tiny_model_config


CFG = tiny_model_config()


@pytest.fixture(scope="module")
def batch():
    seeds = sample_seed_sequence(0, 0, 0, (0, 1, 2))
    s = build_sample(make_record(0), (0, 1, 2), KEYPOINTS, LoaderConfig(points_per_view=64), seeds)
    return collate_multiview([s, s])


def _trained(batch, steps: int = 2):
    torch.manual_seed(0)
    model = MV6DNet(CFG)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = cyclic_lr_scheduler(opt, 1e-5, 1e-3, 10)
    for _ in range(steps):
        loss = loss_dict(model(batch), batch)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return model, opt, sched


def test_round_trip_restores_everything(tmp_path, batch):
    model, opt, sched = _trained(batch)
    train_cfg = TrainConfig(data=tmp_path / "data", out=tmp_path / "run", steps=7)
    extra = {"rng": [rng_state()], "note": "x"}
    path = save_checkpoint(tmp_path / "ck" / "latest.pt", model, opt, sched, 2, 0, CFG, train_cfg, extra)
    assert path.is_file()
    data = load_checkpoint(path)
    for name, value in model.state_dict().items():
        assert torch.equal(data["model"][name], value), name
    assert data["step"] == 2 and data["epoch"] == 0 and data["extra"]["note"] == "x"
    assert data["model_config"] == CFG.to_dict()
    assert data["train_config"]["steps"] == 7 and data["train_config"]["data"] == str(tmp_path / "data")
    json.dumps(data["train_config"])  # plain values only

    # optimiser and scheduler continue exactly where they were, whichever is built first
    model2 = MV6DNet(CFG)
    opt2 = torch.optim.Adam(model2.parameters(), lr=1e-3)
    opt2.load_state_dict(data["optimizer"])
    sched2 = cyclic_lr_scheduler(opt2, 1e-5, 1e-3, 10)  # resets the rate to base_lr...
    restore_training_state(data, model2, None, sched2)  # ...which this puts right
    assert opt2.param_groups[0]["lr"] == opt.param_groups[0]["lr"]
    for _ in range(3):
        for m, o, s in ((model, opt, sched), (model2, opt2, sched2)):
            loss = loss_dict(m(batch), batch)["total"]
            o.zero_grad()
            loss.backward()
            o.step()
            s.step()
        assert sched.get_last_lr() == sched2.get_last_lr()
    for (name, a), b in zip(model.named_parameters(), model2.parameters()):
        assert torch.equal(a, b), name


def test_load_model_rebuilds_the_network(tmp_path, batch):
    model, opt, sched = _trained(batch)
    path = save_checkpoint(tmp_path / "latest.pt", model, opt, sched, 2, 0, CFG)
    loaded, cfg = load_model(path, expected_cfg=CFG)
    assert cfg == CFG and not loaded.training
    model.eval()
    with torch.no_grad():
        a, b = model(batch), loaded(batch)
    for x, y in zip(a, b):
        assert (x is None and y is None) or torch.equal(x, y)


def test_load_model_names_the_differing_config_fields(tmp_path, batch):
    model, _, _ = _trained(batch, steps=0)
    path = save_checkpoint(tmp_path / "latest.pt", model, None, None, 0, 0, CFG)
    other = dataclasses.replace(CFG, head_widths=(32,), num_classes=5)
    with pytest.raises(ValueError, match=r"differs in \['num_classes', 'head_widths'\]"):
        load_model(path, expected_cfg=other)


def test_rng_state_round_trip_through_a_checkpoint(tmp_path, batch):
    model, _, _ = _trained(batch, steps=0)
    torch.manual_seed(5)
    np.random.seed(5)
    random.seed(5)
    path = save_checkpoint(tmp_path / "latest.pt", model, None, None, 0, 0, CFG, extra={"rng": rng_state()})
    first = (torch.rand(4), np.random.rand(4), [random.random() for _ in range(4)])
    set_rng_state(load_checkpoint(path)["extra"]["rng"])
    again = (torch.rand(4), np.random.rand(4), [random.random() for _ in range(4)])
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1]) and first[2] == again[2]
    with pytest.raises(ValueError, match="state must come from rng_state"):
        set_rng_state({"torch": torch.get_rng_state()})


def test_writes_are_atomic(tmp_path, batch, monkeypatch):
    model, opt, sched = _trained(batch, steps=1)
    path = save_checkpoint(tmp_path / "latest.pt", model, opt, sched, 1, 0, CFG)
    before = path.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt"]

    def dying_save(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt  # killed mid-write

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, model, opt, sched, 2, 0, CFG)
    assert path.read_bytes() == before  # the old checkpoint is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt"]  # and no temp file is left


def test_written_files_get_the_umask_permissions_not_0600(tmp_path, batch):
    import os
    import stat

    model, opt, sched = _trained(batch, steps=1)
    old = os.umask(0o027)
    try:
        path = save_checkpoint(tmp_path / "latest.pt", model, opt, sched, 1, 0, CFG)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640  # 0666 less the umask, as open() gives


def test_damaged_files_give_errors_that_name_the_file(tmp_path, batch):
    model, opt, sched = _trained(batch, steps=1)
    good = save_checkpoint(tmp_path / "good.pt", model, opt, sched, 1, 0, CFG)
    raw = good.read_bytes()

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.pt cannot be read"):
        load_checkpoint(truncated)
    with pytest.raises(CheckpointError, match=r"truncated\.pt"):
        load_model(truncated)

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(CheckpointError, match=r"garbage\.pt cannot be read"):
        load_checkpoint(garbage)

    bare = tmp_path / "bare.pt"
    torch.save(model.state_dict(), bare)
    with pytest.raises(CheckpointError, match=r"bare\.pt is not an mv6d checkpoint: it lacks the keys \['format'"):
        load_checkpoint(bare)

    with pytest.raises(FileNotFoundError, match=r"missing\.pt does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_weights_that_do_not_fit_are_refused(tmp_path, batch):
    model, opt, sched = _trained(batch, steps=0)
    path = save_checkpoint(tmp_path / "latest.pt", model, opt, sched, 0, 0, CFG)
    data = torch.load(path, weights_only=True)
    dropped = sorted(data["model"])[0]
    del data["model"][dropped]
    data["model"]["stray.weight"] = torch.zeros(1)
    torch.save(data, tmp_path / "missing_key.pt")
    pattern = rf"missing_key\.pt.*missing keys \['{dropped}'\].*unexpected keys \['stray.weight'\]"
    with pytest.raises(CheckpointError, match=pattern):
        load_model(tmp_path / "missing_key.pt")

    data = torch.load(path, weights_only=True)
    name = next(k for k, v in data["model"].items() if v.ndim >= 2)
    data["model"][name] = torch.zeros(*data["model"][name].shape[:-1], data["model"][name].shape[-1] + 1)
    torch.save(data, tmp_path / "misshapen.pt")
    with pytest.raises(CheckpointError, match=r"misshapen\.pt: the weights do not fit"):
        load_model(tmp_path / "misshapen.pt")

    data = torch.load(path, weights_only=True)
    data["model_config"]["num_classes"] = 1
    torch.save(data, tmp_path / "bad_config.pt")
    with pytest.raises(CheckpointError, match=r"bad_config\.pt: the stored model config is invalid"):
        load_model(tmp_path / "bad_config.pt")


class _Arbitrary:
    """Not a plain value: a weights_only load must refuse to unpickle it."""


def test_arbitrary_objects_are_not_unpickled(tmp_path, batch):
    model, _, _ = _trained(batch, steps=0)
    path = save_checkpoint(tmp_path / "latest.pt", model, None, None, 0, 0, CFG, extra={"object": _Arbitrary()})
    with pytest.raises(CheckpointError, match=r"latest\.pt cannot be read"):
        load_checkpoint(path)


def test_to_plain_and_argument_errors(tmp_path, batch):
    plain = to_plain(TrainConfig(data=tmp_path, view_counts=(1, 2)))
    assert plain["data"] == str(tmp_path) and plain["view_counts"] == [1, 2] and plain["loss"]["seg_weight"] == 1.0
    model, _, _ = _trained(batch, steps=0)
    with pytest.raises(ValueError, match="step must be an int >= 0"):
        save_checkpoint(tmp_path / "x.pt", model, None, None, -1, 0, CFG)
    with pytest.raises(ValueError, match="model_cfg must be a ModelConfig"):
        save_checkpoint(tmp_path / "x.pt", model, None, None, 0, 0, CFG.to_dict())


def test_the_inference_budget_is_a_setting_of_the_checkpoint(tmp_path, batch):
    import subprocess
    import sys

    from mv6d.data.objects import model_info
    from mv6d.train.checkpoint import set_inference_points
    from workbench.pipeline import ScenePipeline

    model, opt, sched = _trained(batch, steps=1)
    path = save_checkpoint(tmp_path / "latest.pt", model, opt, sched, 1, 0, CFG)
    assert load_model(path)[1].inference_points == CFG.points_per_view  # default: the training budget
    before = load_checkpoint(path)
    script = [sys.executable, "scripts/set_inference_points.py", str(path), "--points", "96"]
    done = subprocess.run(script, capture_output=True, text=True, check=True)
    assert "96 points per view at inference" in done.stdout
    loaded, cfg = load_model(path, expected_cfg=CFG)  # still the same network for --init-from / --resume
    assert cfg.inference_points == 96 and cfg.points_per_view == CFG.points_per_view
    after = load_checkpoint(path)
    assert after["step"] == before["step"] and all(torch.equal(after["model"][k], v) for k, v in before["model"].items())
    from mv6d.data.models import load_object_models

    info = model_info(load_object_models())
    assert ScenePipeline(loaded, info).loader_cfg.points_per_view == 96  # the workbench runs with it
    with pytest.raises(CheckpointError, match="inference_points_per_view must be an int >= 1"):
        set_inference_points(path, 0)
    assert load_model(path)[1].inference_points == 96  # nothing written by the refused change
    set_inference_points(path, None)
    assert load_model(path)[1].inference_points == CFG.points_per_view
