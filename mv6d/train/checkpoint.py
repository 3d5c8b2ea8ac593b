"""Training checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values (dicts,
lists, strings, numbers, None), so it loads without unpickling arbitrary objects::

    {"format": "mv6d-checkpoint", "version": 1,
     "model": state_dict, "optimizer": state_dict | None, "scheduler": state_dict | None,
     "step": int, "epoch": int,
     "model_config": ModelConfig.to_dict(), "train_config": dict | None, "extra": dict}

As nanoGPT stores ``model_args`` next to the weights, the model config travels with the weights:
:func:`load_model` rebuilds the network from it. Random-number states go in ``extra`` as tensors
and lists (:func:`rng_state`).
"""

from __future__ import annotations

import dataclasses
import enum
import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mv6d.io import write_atomic
from mv6d.model.config import ADD_ON_FIELDS, INFERENCE_FIELDS, TRAINING_AID_FIELDS, ModelConfig, ObjectNetConfig, model_config_from_dict
from mv6d.model.network import MV6DNet

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "to_plain",
    "unwrap_model",
    "rng_state",
    "set_rng_state",
    "save_checkpoint",
    "load_checkpoint",
    "restore_training_state",
    "attach_object_net",
    "config_differences",
    "load_model",
    "set_inference_points",
    "stored_object_table",
]

CHECKPOINT_FORMAT = "mv6d-checkpoint"
CHECKPOINT_VERSION = 1
_REQUIRED_KEYS = ("format", "version", "model", "optimizer", "scheduler", "step", "epoch", "model_config")


class CheckpointError(ValueError):
    """A file that is not a usable mv6d checkpoint; the message names the file."""


def to_plain(value: Any) -> Any:
    """Dataclasses, paths, tuples and enums as plain dicts, strings and lists (JSON-able, and
    loadable by ``torch.load(weights_only=True)``); tensors are kept."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, enum.Enum):
        return to_plain(value.value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def unwrap_model(model: nn.Module) -> nn.Module:
    """The network inside a ``DistributedDataParallel`` (or ``DataParallel``) wrapper, else itself."""
    if isinstance(model, (nn.parallel.DistributedDataParallel, nn.DataParallel)):
        return model.module
    return model


def rng_state() -> dict[str, Any]:
    """This process's random-number states: torch (CPU and every CUDA device), numpy, Python.

    Returns:
        Plain values and tensors only (see the module docstring), for :func:`set_rng_state`.
    """
    name, keys, pos, has_gauss, cached = np.random.get_state()
    version, words, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": [s for s in torch.cuda.get_rng_state_all()] if torch.cuda.is_available() else [],
        "numpy": {
            "name": str(name),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": int(version), "words": list(words), "gauss": gauss},
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore states saved by :func:`rng_state` (CUDA states only where CUDA is available)."""
    try:
        torch.set_rng_state(state["torch"])
        if torch.cuda.is_available() and state["cuda"]:
            torch.cuda.set_rng_state_all(state["cuda"])
        n = state["numpy"]
        np.random.set_state(
            (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
        )
        p = state["python"]
        random.setstate((p["version"], tuple(p["words"]), p["gauss"]))
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise ValueError(f"state must come from rng_state(), got one that fails with: {exc}") from exc


def save_checkpoint(
    path: Path | str,
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None,
    step: int,
    epoch: int,
    model_cfg: ModelConfig,
    train_cfg: Any = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically: a temporary file in the same folder, then ``os.replace``.

    A reader sees the previous complete file or the new complete file, never a partial one,
    even when the writer is killed mid-write.

    Args:
        path: the checkpoint file (its folder is created).
        model: the network (a DDP wrapper is unwrapped; the bare network's keys are stored).
        optimizer, scheduler: their states, or None.
        step: optimiser steps taken, >= 0.
        epoch: data epoch the next step belongs to, >= 0.
        model_cfg: the network's config (stored as a plain dict).
        train_cfg: training config (a dataclass or mapping, stored with :func:`to_plain`), or None.
        extra: more plain values or tensors (e.g. ``{"rng": ...}``), or None.

    Returns:
        ``path``.
    """
    path = Path(path)
    if not isinstance(model_cfg, ModelConfig):
        raise ValueError(f"model_cfg must be a ModelConfig, got {type(model_cfg).__name__}")
    for name, value in (("step", step), ("epoch", epoch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "model": unwrap_model(model).state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "step": step,
        "epoch": epoch,
        "model_config": model_cfg.to_dict(),
        "train_config": None if train_cfg is None else to_plain(train_cfg),
        "extra": to_plain(dict(extra or {})),
    }
    return _write_atomically(path, payload)


def _write_atomically(path: Path, payload: Mapping[str, Any]) -> Path:
    """``torch.save`` to a temporary file beside ``path``, fsync, then rename over ``path``."""
    return write_atomic(path, lambda f: torch.save(payload, f))


def attach_object_net(
    base: Path | str,
    out: Path | str,
    object_net: nn.Module,
    object_cfg: ObjectNetConfig,
    info: Mapping[str, Any],
    part: str = "object_net",
) -> Path:
    """Write ``out``: the checkpoint ``base`` with an object network added (or replaced), atomically.

    Everything else of ``base`` is kept as it is: the point-wise weights, the optimiser and
    scheduler states (so its point-wise training still resumes), step, epoch and train config.

    Args:
        base: a checkpoint of :func:`save_checkpoint`.
        out: the file to write (may be ``base`` itself).
        object_net: the trained ``ObjectKeypointNet``.
        object_cfg: its config (stored as ``model_config[part]``).
        info: plain values stored as ``extra[part]`` (how it was trained).
        part: which object network: ``"object_net"`` or ``"object_refiner"`` (ADD_ON_FIELDS).
    """
    if part not in ADD_ON_FIELDS:
        raise ValueError(f"part must be one of {ADD_ON_FIELDS}, got {part!r}")
    data = load_checkpoint(base)
    model = {k: v for k, v in data["model"].items() if not k.startswith(f"{part}.")}
    model.update({f"{part}.{k}": v for k, v in object_net.state_dict().items()})
    payload = dict(data)
    payload["model"] = model
    payload["model_config"] = {**data["model_config"], part: dataclasses.asdict(object_cfg)}
    payload["extra"] = {**(data.get("extra") or {}), part: to_plain(dict(info))}
    model_config_from_dict(payload["model_config"])  # the stored config must rebuild
    return _write_atomically(Path(out), payload)


def load_checkpoint(path: Path | str, map_location: str | torch.device | None = "cpu") -> dict[str, Any]:
    """Read and check a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: the checkpoint file.
        map_location: where tensors go (``torch.load``'s argument).

    Returns:
        The stored dict (see the module docstring).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is truncated, corrupt, not a torch file, or not an mv6d
            checkpoint (missing keys, other format or version); the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist (or is not a file)")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds here (zip, unpickling, EOF, runtime errors)
        raise CheckpointError(
            f"checkpoint {path} cannot be read (truncated, corrupt or not a torch file): {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {path} must hold a dict, got {type(data).__name__}")
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} is not an mv6d checkpoint: it lacks the keys {missing} "
            f"(has {sorted(map(str, data))[:8]})"
        )
    if data["format"] != CHECKPOINT_FORMAT or data["version"] != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format {data['format']!r} version {data['version']!r}, "
            f"expected {CHECKPOINT_FORMAT!r} version {CHECKPOINT_VERSION}"
        )
    if not isinstance(data["model"], Mapping) or not isinstance(data["model_config"], Mapping):
        raise CheckpointError(f"checkpoint {path}: 'model' and 'model_config' must be dicts")
    return data


def restore_training_state(
    data: Mapping[str, Any],
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
) -> None:
    """Load a checkpoint's weights, optimiser and scheduler states into live objects.

    The optimiser's learning rates are then set to the scheduler's last ones: building a
    scheduler resets them to its initial value, so without this the first step after a resume
    would use the wrong rate whenever the scheduler was built after the optimiser state was loaded.

    Args:
        data: a dict from :func:`load_checkpoint`.
        model: the network (a DDP wrapper is unwrapped); strict key matching.
        optimizer, scheduler: built like the saved ones, or None to skip them.
    """
    net = unwrap_model(model)
    state = data["model"]
    for part in ADD_ON_FIELDS:
        if getattr(net, part, None) is None:
            # A point-wise run resumed from a checkpoint that carries an object network
            # (mv6d train-objects): the point-wise training does not touch or keep it.
            state = {k: v for k, v in state.items() if not k.startswith(f"{part}.")}
    net.load_state_dict(state)
    if optimizer is not None:
        if data["optimizer"] is None:
            raise ValueError("the checkpoint holds no optimizer state")
        optimizer.load_state_dict(data["optimizer"])
    if scheduler is not None:
        if data["scheduler"] is None:
            raise ValueError("the checkpoint holds no scheduler state")
        scheduler.load_state_dict(data["scheduler"])
        for group, lr in zip(scheduler.optimizer.param_groups, scheduler.get_last_lr()):
            group["lr"] = lr


def config_differences(stored: Any, expected: Any) -> list[str]:
    """Names of the fields in which two dataclass configs of one type differ, in field order."""
    return [f.name for f in dataclasses.fields(expected) if getattr(stored, f.name) != getattr(expected, f.name)]


def load_model(
    path: Path | str,
    expected_cfg: ModelConfig | None = None,
    map_location: str | torch.device = "cpu",
) -> tuple[MV6DNet, ModelConfig]:
    """Rebuild the network of a checkpoint from its stored config and load its weights.

    Args:
        path: a checkpoint of :func:`save_checkpoint`.
        expected_cfg: when given, the stored config must equal it in every field but
            the object networks (``ADD_ON_FIELDS``): they are add-ons of a trained point-wise
            network (``mv6d train-objects``), so a ``cpu`` checkpoint with one is still a ``cpu``
            network; the returned model carries it when the stored config has it. Training aids
            (``TRAINING_AID_FIELDS``) are ignored too.
        map_location: device of the returned network.

    Returns:
        ``(model, cfg)``: the network in eval mode on ``map_location``, and its config.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: unreadable file, a stored config the current code rejects, or weights
            that do not fit the network (missing, unexpected or misshapen keys; named).
        ValueError: the stored config differs from ``expected_cfg`` (the fields are named).
    """
    path = Path(path)
    data = load_checkpoint(path, map_location="cpu")
    try:
        cfg = model_config_from_dict(data["model_config"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: the stored model config is invalid: {exc}") from exc
    if expected_cfg is not None:
        if not isinstance(expected_cfg, ModelConfig):
            raise ValueError(f"expected_cfg must be a ModelConfig or None, got {type(expected_cfg).__name__}")
        ignored = (*ADD_ON_FIELDS, *TRAINING_AID_FIELDS, *INFERENCE_FIELDS)
        differing = [n for n in config_differences(cfg, expected_cfg) if n not in ignored]
        if differing:
            detail = "; ".join(
                f"{n}: stored {getattr(cfg, n)!r}, expected {getattr(expected_cfg, n)!r}" for n in differing
            )
            raise ValueError(f"checkpoint {path} holds a model config that differs in {differing} ({detail})")
    model = MV6DNet(cfg)
    state = data["model"]
    wanted = set(model.state_dict())
    missing, unexpected = sorted(wanted - set(state)), sorted(set(state) - wanted)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {path}: the weights do not fit the network of its config: "
            f"missing keys {missing[:6]}{' ...' if len(missing) > 6 else ''} ({len(missing)}), "
            f"unexpected keys {unexpected[:6]}{' ...' if len(unexpected) > 6 else ''} ({len(unexpected)})"
        )
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # shape mismatches
        raise CheckpointError(f"checkpoint {path}: the weights do not fit the network: {exc}") from exc
    return model.to(map_location).eval(), cfg


def stored_object_table(path: Path | str) -> dict[str, Any] | None:
    """The object table a training run stored with its checkpoint
    (``mv6d.data.objects.object_table``), or None for a checkpoint from before tables were
    stored (the 11 MV-YCB objects are implied)."""
    table = (load_checkpoint(path).get("extra") or {}).get("objects")
    return dict(table) if isinstance(table, Mapping) else None


def set_inference_points(path: Path | str, points_per_view: int | None, out: Path | str | None = None) -> Path:
    """Store the points per view a checkpoint is run with at inference
    (``ModelConfig.inference_points_per_view``; None: the points it was trained with) and write
    it to ``out`` (default: in place, atomically). Weights and training state are kept."""
    data = load_checkpoint(path)
    values = dict(data["model_config"])
    values["inference_points_per_view"] = points_per_view
    try:
        model_config_from_dict(values)  # validated before anything is written
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from exc
    data["model_config"] = values
    return _write_atomically(Path(out if out is not None else path), data)
