"""Distributed training on the CPU: two Gloo processes on 127.0.0.1 run the real training loop.

Each process is started with ``torch.multiprocessing.spawn`` and the environment torchrun would
give it (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT). Checked: both ranks end with
bit-identical parameters (DDP averages the gradients), which equal the checkpoint's; only rank 0
writes files, once per checkpoint step; the helpers are identities in a single process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from mv6d.train import distributed as dist_utils

WORLD_SIZE = 2


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, port: int, root: str, out: str, record: str) -> None:
    """One rank: train, then dump this rank's parameters and the checkpoint writes it made."""
    os.environ.update(
        RANK=str(rank), WORLD_SIZE=str(WORLD_SIZE), LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), GLOO_SOCKET_IFNAME="lo",
    )  # fmt: skip
    torch.set_num_threads(1)
    from mv6d.model.config import MODEL_PRESETS
    from mv6d.train import trainer
    from test_train import tiny_model_config

    MODEL_PRESETS["tiny"] = dataclasses.replace(tiny_model_config(), points_per_view=64, sampling="random")
    models, saves = [], []
    build, save = trainer.MV6DNet, trainer.save_checkpoint
    trainer.MV6DNet = lambda cfg: models.append(build(cfg)) or models[-1]
    trainer.save_checkpoint = lambda *args, **kwargs: saves.append(args[4]) or save(*args, **kwargs)
    cfg = trainer.TrainConfig(
        data=Path(root), out=Path(out), model="tiny", steps=4, cycle_steps=4, base_batch_size=1,
        eval_every=0, checkpoint_every=2, log_every=1, num_workers=0, progress=False, seed=3,
    )  # fmt: skip
    trainer.train(cfg)
    assert not torch.distributed.is_initialized()  # train() left the process group
    torch.save(
        {"params": {k: v.detach() for k, v in models[0].named_parameters()}, "saves": saves},
        Path(record) / f"rank{rank}.pt",
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from test_train import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"))


def test_two_gloo_processes_train_identically(dataset, tmp_path):
    out, record = tmp_path / "run", tmp_path / "record"
    record.mkdir()
    mp.spawn(_worker, args=(_free_port(), str(dataset), str(out), str(record)), nprocs=WORLD_SIZE, join=True)

    ranks = [torch.load(record / f"rank{r}.pt", weights_only=True) for r in range(WORLD_SIZE)]
    names = ranks[0]["params"].keys()
    assert names == ranks[1]["params"].keys()
    for name in names:
        assert torch.equal(ranks[0]["params"][name], ranks[1]["params"][name]), name
    # Training moved the weights, and the checkpoint holds the ranks' final parameters.
    ckpt = torch.load(out / "latest.pt", weights_only=True)
    assert ckpt["step"] == 4 and ckpt["extra"]["world_size"] == WORLD_SIZE and len(ckpt["extra"]["rng"]) == WORLD_SIZE
    for name in names:
        assert torch.equal(ckpt["model"][name], ranks[0]["params"][name]), name
    # One write per checkpoint step, all by rank 0; no stray files.
    assert ranks[0]["saves"] == [2, 4] and ranks[1]["saves"] == []
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "latest.pt", "metrics.jsonl"]
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]
    assert json.loads((out / "config.json").read_text())["world_size"] == WORLD_SIZE
    # Each rank drew its own sampling randomness (rank-specific streams).
    assert not torch.equal(ckpt["extra"]["rng"][0]["torch"], ckpt["extra"]["rng"][1]["torch"])


def test_single_process_helpers(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    info = dist_utils.init_distributed("cpu")
    assert (info.rank, info.world_size, info.is_main, info.device) == (0, 1, True, torch.device("cpu"))
    assert not dist_utils.is_distributed() and dist_utils.is_main_process()
    values = {"a": torch.tensor(1.5), "b": 2}
    assert dist_utils.all_reduce_mean(values) == {"a": 1.5, "b": 2.0}
    assert dist_utils.all_gather_object({"x": 1}) == [{"x": 1}]
    dist_utils.barrier()
    dist_utils.cleanup()


def test_environment_errors(monkeypatch):
    monkeypatch.setenv("RANK", "0")
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    with pytest.raises(ValueError, match=r"incomplete: \['RANK'\] are set but \['WORLD_SIZE', 'LOCAL_RANK'\] are not"):
        dist_utils.init_distributed("cpu")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK must be in 0..WORLD_SIZE-1"):
        dist_utils.init_distributed("cpu")
    monkeypatch.setenv("RANK", "one")
    with pytest.raises(ValueError, match="RANK must be an integer"):
        dist_utils.init_distributed("cpu")
    # WORLD_SIZE=1 from torchrun is a single process: no process group
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert dist_utils.init_distributed("cpu").world_size == 1 and not dist_utils.is_distributed()


def test_device_resolution():
    assert dist_utils.resolve_device("cpu") == torch.device("cpu")
    assert dist_utils.resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device must be 'auto', 'cpu', 'cuda' or 'cuda:N'"):
        dist_utils.resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="asks for CUDA, but CUDA is not available"):
            dist_utils.resolve_device("cuda:0")
