"""The MV6D training loop (paper Sec. IV-C), nanoGPT-style: one function that reads top to bottom.

Data: every training scene paired with every view list of the rig's view counts (all
combinations, each in all its cyclic rotations, ``training_view_lists``); each batch holds one
view count, lower counts in bigger batches (``ViewCountBatchSampler``). Optimiser: Adam with the
triangular2 cyclical learning rate, stepped once per optimiser step. Loss: ``mv6d.train.loss``.

Steps, not epochs, index everything: step ``s`` belongs to epoch ``s // steps_per_epoch`` at
position ``s % steps_per_epoch`` of that epoch's batch order, and the batch order, the samples'
random draws and the schedule are pure functions of ``(seed, epoch)`` and ``s``. A checkpoint
(``OUT/latest.pt``) therefore resumes EXACTLY: model, optimiser, scheduler, grad scaler, step,
and the random-number states of every rank are restored, the epoch is re-entered at its
position, and the run continues as if it had never stopped (with the same number of processes;
with another number the data order differs from an uninterrupted run, and a warning says so).

Files in ``OUT``: ``config.json`` (the resolved configs), ``latest.pt`` (written atomically
every ``checkpoint_every`` steps and at the end) and ``metrics.jsonl`` (one JSON object per line:
``{"kind": "train", "step", "lr", losses, "steps_per_s"}`` every ``log_every`` steps (losses
averaged over the ranks, offsets in metres; the rate leaves out evaluations and checkpoints) and
``{"kind": "eval", "step", "views": {V: accuracy}}`` after each evaluation, ADD-S / ADD(-S) AUC
and shares below 2 cm in percent, the median ADD in metres or null when most objects were
missed). Only rank 0 writes.

Distributed: under ``torchrun`` every process trains on its own share of the batches
(``num_replicas``/``rank`` of the sampler) with a ``DistributedDataParallel`` model; the
batch size is per process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import random
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import DataLoader

from mv6d.data.augment import AugmentConfig
from mv6d.data.dataset import ConcatMultiViewDataset, LoaderConfig, MultiViewDataset, collate_multiview
from mv6d.data.generate import dataset_looks
from mv6d.data.layouts import DatasetLayout, open_dataset
from mv6d.data.models import load_object_models
from mv6d.data.objects import ModelInfo, class_obj_ids, model_info, object_table
from mv6d.data.views import ViewCountBatchSampler, training_view_lists
from mv6d.pose.voting import InferenceConfig
from mv6d.io import write_json_atomic, write_text_atomic
from mv6d.metrics import AccuracyReport, ObjectResult, summarize
from mv6d.model.config import ADD_ON_FIELDS, INFERENCE_FIELDS, MODEL_PRESETS, ModelConfig, model_config, model_config_from_dict
from mv6d.model.network import MV6DNet
from mv6d.pipeline import RunSettings, run_scene
from mv6d.train import distributed as dist_utils
from mv6d.train.checkpoint import (
    config_differences,
    load_checkpoint,
    load_model,
    restore_training_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
    to_plain,
    unwrap_model,
)
from mv6d.train.loss import LossConfig, image_seg_loss, loss_dict
from mv6d.train.schedule import cyclic_lr_scheduler

__all__ = [
    "TrainConfig",
    "RESUME_MAY_CHANGE",
    "CHECKPOINT_NAME",
    "METRICS_NAME",
    "CONFIG_NAME",
    "dataset_num_cameras",
    "dataset_view_counts",
    "resolve_config",
    "evaluate",
    "train",
]

CHECKPOINT_NAME = "latest.pt"
LABEL_IMAGE_STRIDE = 8
"""Stride of the label images of the auxiliary image-segmentation loss: 80 x 60 labels for
640 x 480 images, the size of the ``cpu`` preset's PSPNet maps (other sizes are resized)."""
METRICS_NAME = "metrics.jsonl"
CONFIG_NAME = "config.json"

RIG_VIEW_COUNTS: dict[str, str] = {
    "fixcam": "all", "wigglecam": "all", "movingcam": "every",
    "bop-pbr": "every", "bop-video": "every", "bop-multisensor": "all",
}  # fmt: skip
"""How a dataset's view counts follow from its number of cameras V: ``"all"`` trains on V views
only (FixCam, WiggleCam, a multi-sensor rig), ``"every"`` on every count 1..min(V, MAX_VIEW_COUNT)
(MovingCam, paper Sec. IV-C; the views of a PBR arrangement or a video)."""

MAX_VIEW_COUNT = 4
"""Largest default view count of an ``"every"`` dataset (MovingCam has 4 cameras; a PBR
arrangement 25, of which a sample draws 1..4)."""

MAX_VIEW_LISTS = 64
"""More view lists per scene than this (every combination of many cameras) and training keeps one
list per reference camera and view count, its other cameras drawn anew every epoch."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; saved (resolved) in ``config.json`` and checkpoints."""

    data: Path = Path("data/mv-ycb-fixcam")
    """Dataset root of any layout (``mv6d.data.layouts``): an MV-YCB root (``split.json``,
    ``dataset_info.json``, ``train/``, ``test/``) or a BOP root."""
    layout: str | None = None
    """The layout of ``data`` (``mv6d.data.layouts.LAYOUTS``); None recognises it."""
    anchor_obj_id: int | None = None
    """For ``bop-video`` scenes without world camera poses: a static object whose frame is the
    world (``mv6d.data.layouts.open_dataset``)."""
    extra_data: tuple[Path, ...] = ()
    """More dataset roots whose training scenes join ``data``'s (e.g. the same rig rendered with
    the other texture set, so that the network learns the objects rather than one look); each
    needs ``data``'s number of cameras. The periodic evaluation reads ``data`` only."""
    out: Path = Path("runs/fixcam")
    """Run folder for ``config.json``, ``latest.pt`` and ``metrics.jsonl``."""
    model: str = "cpu"
    """Network preset (``MODEL_PRESETS``): ``"paper"`` or ``"cpu"``."""
    steps: int = 10000
    """Optimiser steps of the whole run."""
    base_lr: float = 1e-5
    """Lowest learning rate of the triangular2 cycles (PVN3D: 1e-5)."""
    max_lr: float = 1e-3
    """Peak learning rate of the first cycle (PVN3D: 1e-3); halved every cycle."""
    cycle_steps: int | None = None
    """Steps of one full learning-rate cycle (up and down); None: ``steps // 3`` (three cycles,
    as PVN3D's half cycle of a sixth of the run). A resumed run keeps its stored value."""
    base_batch_size: int = 2
    """Samples per batch of the largest view count, per process; smaller view counts get
    proportionally more (``default_batch_sizes``)."""
    view_counts: tuple[int, ...] | None = None
    """View counts to train on; None: from the rig in ``dataset_info.json`` (FixCam, WiggleCam:
    all cameras; MovingCam: every count 1..cameras)."""
    points_per_view: int | None = None
    """Points drawn per view by the loader; None: the model preset's ``points_per_view``."""
    augment: bool = True
    """RGB augmentation of the training images (paper Sec. IV-B); geometry is never changed."""
    camera_poses: Literal["true", "nominal"] = "true"
    """Camera poses given to the network (training and evaluation): the true ones, or the
    nominal ones of the scenes (WiggleCam; ``MultiViewDataset(cameras=...)``)."""
    models_dir: Path | None = None
    """Object models (keypoints, metric points); None: ``DATA/models`` where it exists, else the
    project's ``assets/models``."""
    loss: LossConfig = LossConfig()
    """Loss weights and focal gamma."""
    image_only: bool = False
    """Train the CNN and its image-segmentation head alone (``loss.image_seg_weight > 0``): each
    step runs the PSPNet on the batch's images and nothing else (2.2-2.4 steps per second on
    one CPU thread, against about 1 for a full step). The first stage of a two-stage CPU
    schedule; the second starts the whole network from it (``init_from``). One process only,
    no periodic evaluation."""
    inference: InferenceConfig = InferenceConfig()
    """Voting and fitting settings of the periodic evaluation."""
    eval_every: int = 1000
    """Evaluate every this many steps and at the end; 0: never."""
    eval_scenes: int = 4
    """Scenes of ``eval_split`` evaluated (the first ones by id), each with the first view list
    of every training view count."""
    eval_split: Literal["test", "train"] = "test"
    """Split the evaluation scenes come from."""
    checkpoint_every: int = 1000
    """Write ``latest.pt`` every this many steps (and always at the end)."""
    log_every: int = 50
    """Append the losses to ``metrics.jsonl`` every this many steps."""
    num_workers: int = 2
    """Data-loader worker processes per training process (0: load in the main process)."""
    seed: int = 0
    """Seed of the initial weights, the batch order and the samples' random draws."""
    init_from: Path | None = None
    """Start a NEW run from this checkpoint's network weights (fine-tuning); the optimiser, the
    schedule and the step start afresh. Its model config must equal the preset's. None: random
    initial weights (seeded)."""
    amp: Literal["none", "bf16", "fp16"] = "none"
    """Mixed precision (autocast): bf16 on CUDA or the CPU, fp16 on CUDA only (with a gradient
    scaler). The weights, the optimiser and the loss stay float32. On a CPU with native bf16
    (AVX512-BF16) a training step of the ``cpu`` preset takes 19-28% less time (docs/experiments.md,
    "bf16 autocast on the CPU"); on one without, bf16 is emulated and slower."""
    device: str = "auto"
    """``"auto"`` (CUDA where available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``."""
    progress: bool = True
    """Show a tqdm progress bar (rank 0)."""

    def __post_init__(self) -> None:
        if self.model not in MODEL_PRESETS:
            raise ValueError(
                f"TrainConfig.model must be one of the presets {sorted(MODEL_PRESETS)}, got {self.model!r}"
            )
        for name, low in (("steps", 1), ("base_batch_size", 1), ("eval_every", 0), ("eval_scenes", 0),
                          ("checkpoint_every", 1), ("log_every", 1), ("num_workers", 0), ("seed", 0)):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrainConfig.{name} must be an int >= {low}, got {value!r}")
        for name in ("base_lr", "max_lr"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0
            ):
                raise ValueError(f"TrainConfig.{name} must be a finite number > 0, got {value!r}")
        if self.max_lr < self.base_lr:
            raise ValueError(f"TrainConfig.max_lr must be >= base_lr, got {self.max_lr} < {self.base_lr}")
        if self.cycle_steps is not None and (
            isinstance(self.cycle_steps, bool) or not isinstance(self.cycle_steps, int) or self.cycle_steps < 2
        ):
            raise ValueError(f"TrainConfig.cycle_steps must be an int >= 2 or None, got {self.cycle_steps!r}")
        if self.view_counts is not None and (
            not self.view_counts
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in self.view_counts)
        ):
            raise ValueError(
                f"TrainConfig.view_counts must be a non-empty tuple of ints >= 1 or None, got {self.view_counts!r}"
            )
        ppv = self.points_per_view
        if ppv is not None and (isinstance(ppv, bool) or not isinstance(ppv, int) or ppv < 1):
            raise ValueError(f"TrainConfig.points_per_view must be an int >= 1 or None, got {self.points_per_view!r}")
        if self.eval_split not in ("test", "train"):
            raise ValueError(f"TrainConfig.eval_split must be 'test' or 'train', got {self.eval_split!r}")
        if self.camera_poses not in ("true", "nominal"):
            raise ValueError(f"TrainConfig.camera_poses must be 'true' or 'nominal', got {self.camera_poses!r}")
        if self.amp not in ("none", "bf16", "fp16"):
            raise ValueError(f"TrainConfig.amp must be 'none', 'bf16' or 'fp16', got {self.amp!r}")
        if not isinstance(self.loss, LossConfig) or not isinstance(self.inference, InferenceConfig):
            raise ValueError("TrainConfig.loss must be a LossConfig and TrainConfig.inference an InferenceConfig")
        if not isinstance(self.image_only, bool):
            raise ValueError(f"TrainConfig.image_only must be a bool, got {self.image_only!r}")
        if self.image_only and not self.loss.image_seg_weight > 0:
            raise ValueError("TrainConfig.image_only trains the image-segmentation loss alone: it needs loss.image_seg_weight > 0")


# ``amp`` goes with ``device`` (fp16 is CUDA-only): precision changes the arithmetic, not the state.
RESUME_MAY_CHANGE: tuple[str, ...] = (
    "data", "extra_data", "out", "models_dir", "steps", "eval_every", "eval_scenes", "eval_split", "checkpoint_every", "log_every",
    "num_workers", "device", "amp", "progress", "inference", "init_from",
)  # fmt: skip
"""TrainConfig fields a resumed run may change; any other difference is refused (it would not
continue the same run)."""


# -- dataset facts ------------------------------------------------------------------------------


def dataset_num_cameras(root: Path | DatasetLayout, layout: str | None = None) -> int:
    """Number of cameras (views) of the dataset's scenes, from its first scene."""
    dataset = open_dataset(root, layout)
    root = dataset.root
    ids = dataset.scene_ids("train") or dataset.scene_ids("test")
    if not ids:
        raise ValueError(f"dataset {root} has no scenes ({dataset.describe()})")
    return dataset.num_views(ids[0])


def dataset_view_counts(root: Path | DatasetLayout, layout: str | None = None) -> tuple[int, ...]:
    """Training view counts of a dataset from its rig (``dataset_info.json``) or BOP layout.

    FixCam, WiggleCam and a multi-sensor rig train on all their cameras at once, MovingCam, PBR
    arrangements and videos on every count from 1 to their cameras (at most ``MAX_VIEW_COUNT``;
    paper Sec. IV-C).

    Raises:
        ValueError: an MV-YCB root without ``dataset_info.json``, or a rig this function does not know.
    """
    dataset = open_dataset(root, layout)
    where = dataset.root / "dataset_info.json" if dataset.layout == "mv-ycb" else dataset.root
    if dataset.layout == "mv-ycb" and not where.is_file():
        raise ValueError(f"{where} is missing: cannot tell the rig; give TrainConfig.view_counts explicitly")
    # a BOP root with several layouts (train_pbr/ and test/ videos) counts as its training layout
    rig = dataset.rig if dataset.layout == "mv-ycb" else dataset.layout.split("+")[0]
    if rig not in RIG_VIEW_COUNTS:
        raise ValueError(
            f"{where} names rig {rig!r}, expected one of {sorted(RIG_VIEW_COUNTS)}; "
            "give TrainConfig.view_counts explicitly"
        )
    cameras = dataset_num_cameras(dataset)
    return (cameras,) if RIG_VIEW_COUNTS[rig] == "all" else tuple(range(1, min(cameras, MAX_VIEW_COUNT) + 1))


def view_lists_for(num_cameras: int, view_counts: Sequence[int]) -> tuple[dict[int, list[tuple[int, ...]]], bool]:
    """The training view lists of a scene of ``num_cameras`` cameras, and whether their partner
    cameras are to be drawn anew every epoch (``MultiViewDataset(redraw_partners=...)``): every
    combination in all its rotations (the paper) while that is at most ``MAX_VIEW_LISTS`` lists,
    else one list per reference camera and count."""
    lists = {v: [] for v in sorted(view_counts)}
    total = sum(math.comb(num_cameras, v) * v for v in view_counts if 1 <= v <= num_cameras)
    if total <= MAX_VIEW_LISTS:
        return training_view_lists(num_cameras, view_counts), False
    training_view_lists(num_cameras, [min(view_counts)])  # the same validation
    for v in lists:
        lists[v] = [tuple((r + i) % num_cameras for i in range(v)) for r in range(num_cameras)]
    return lists, True


def resolve_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with ``view_counts``, ``points_per_view``, ``cycle_steps`` and ``models_dir`` filled in
    (``models_dir`` stays None for the project's own models, so that a checkpoint never records
    this machine's path of them and resumes in another clone).

    Raises:
        ValueError: the data folder or its split.json is missing, or the rig is unknown.
    """
    data = Path(cfg.data)
    dataset = open_dataset(data, cfg.layout, anchor_obj_id=cfg.anchor_obj_id)
    cameras = dataset_num_cameras(dataset)
    for extra in cfg.extra_data:
        if not Path(extra).is_dir():
            raise ValueError(f"extra data folder {extra} does not exist")
        extra_cameras = dataset_num_cameras(open_dataset(extra, cfg.layout, anchor_obj_id=cfg.anchor_obj_id))
        if extra_cameras != cameras:
            raise ValueError(
                f"extra data folder {extra} has {extra_cameras} cameras per scene, "
                f"{data} has {cameras}: the datasets must share one rig"
            )
    models_dir = cfg.models_dir if cfg.models_dir is not None else dataset.models_dir
    return dataclasses.replace(
        cfg,
        view_counts=tuple(sorted(cfg.view_counts)) if cfg.view_counts is not None else dataset_view_counts(dataset),
        points_per_view=cfg.points_per_view or model_config(cfg.model).points_per_view,
        cycle_steps=cfg.cycle_steps if cfg.cycle_steps is not None else max(2, cfg.steps // 3),
        models_dir=None if models_dir is None else Path(models_dir),
        extra_data=tuple(Path(p) for p in cfg.extra_data),
    )


def network_config_for(preset: str, obj_ids: Sequence[int]) -> ModelConfig:
    """The network of ``preset`` with one class per object of the set (obj_ids ascending)."""
    classes = class_obj_ids(obj_ids)
    return dataclasses.replace(model_config(preset), num_classes=len(classes) + 1, class_obj_ids=classes)


# -- evaluation ---------------------------------------------------------------------------------


def evaluate(
    model: torch.nn.Module,
    dataset: MultiViewDataset,
    info: ModelInfo,
    cfg: InferenceConfig,
    autocast: contextlib.AbstractContextManager | None = None,
) -> dict[int, tuple[AccuracyReport, list[ObjectResult]]]:
    """Pose accuracy of ``model`` on every item of ``dataset``, one report per view count.

    Each item runs through the run chain (``mv6d.pipeline.run_scene``) with the dataset's point
    budget, seed and given camera poses, and its counted objects are scored by the project's one
    rule (``mv6d.metrics.scoring``: a visible pixel in a listed view; a missed object counts as a
    failure), as ``mv6d eval`` scores them. Items of one view count share a report
    (``summarize`` needs one result per scene and object, so view counts are not pooled).

    Args:
        model: the network (eval mode is set and restored by the inference).
        dataset: evaluation items: at most one view list per scene and view count (e.g. the
            first list of every count), since a report holds one result per scene and object.
        info: object tables (``mv6d.data.objects.model_info``).
        cfg: voting and fitting settings.
        autocast: a context (e.g. ``torch.autocast``) to run the inference in; None for none.

    Returns:
        ``{view count: (report, results)}`` for the counts with at least one counted object.
    """
    seen: dict[tuple[int, int], tuple[int, ...]] = {}
    for scene_id, view_list in dataset.items:
        key = (len(view_list), scene_id)
        if key in seen:
            raise ValueError(
                f"dataset holds scene {scene_id} with two view lists of {len(view_list)} views "
                f"({seen[key]} and {view_list}); evaluate one view list per scene and view count"
            )
        seen[key] = view_list
    settings = RunSettings(
        loader=dataclasses.replace(dataset.cfg, augment=None, label_image_stride=0),
        cameras=dataset.cameras,
        noise=dataset.camera_noise,
        inference=cfg,
    )
    results: dict[int, list[ObjectResult]] = {}
    for scene_id, view_list in dataset.items:
        scene = dataset.layout.load(scene_id, with_full_masks=False)
        run = run_scene(model, scene, view_list, info, settings, autocast=autocast)
        if run.results:
            results.setdefault(len(view_list), []).extend(run.results)
    return {v: (summarize(r), r) for v, r in sorted(results.items())}


# -- small helpers ------------------------------------------------------------------------------


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop the lines logged after ``step`` (by a run that went on past its last checkpoint)."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a killed run
            continue
        if isinstance(record, dict) and record.get("step", 0) <= step:
            kept.append(line)
    write_text_atomic(path, "".join(line + "\n" for line in kept))


def _append_jsonl(path: Path, record: Mapping[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(to_plain(record)) + "\n")


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _autocast(device: torch.device, amp: str) -> contextlib.AbstractContextManager:
    """The autocast context of ``TrainConfig.amp`` on ``device`` (a null context for ``"none"``)."""
    if amp == "none":
        return contextlib.nullcontext()
    if device.type == "cpu" and amp != "bf16":
        raise ValueError(f"TrainConfig.amp={amp!r} needs CUDA; on the CPU use 'bf16' or 'none'")
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16 if amp == "bf16" else torch.float16)


def _check_resumable(stored: Mapping[str, Any], current: TrainConfig, path: Path) -> None:
    """Refuse to resume a checkpoint of a different run (fields outside ``RESUME_MAY_CHANGE``).

    A field the stored config lacks (written before the field existed) counts as its default, in
    the nested configs too (e.g. ``loss.class_balance`` in a checkpoint older than that option).
    """
    now = to_plain(current)
    defaults = {f.name: to_plain(f.default) for f in dataclasses.fields(TrainConfig)}

    def with_defaults(value: Any, default: Any) -> Any:
        if isinstance(value, dict) and isinstance(default, dict):
            return {**default, **value}
        return value

    was = {k: with_defaults(stored.get(k, defaults[k]), defaults[k]) for k in now}
    differing = [k for k in now if k not in RESUME_MAY_CHANGE and was[k] != now[k]]
    if differing:
        detail = "; ".join(f"{k}: stored {was[k]!r}, now {now[k]!r}" for k in differing)
        raise ValueError(f"cannot resume {path}: the training config differs in {differing} ({detail})")


def _epoch_batches(sampler: ViewCountBatchSampler, epoch: int, position: int) -> list[list[int]]:
    """This rank's batches of ``epoch`` from ``position`` on (a resumed epoch skips the done ones)."""
    sampler.set_epoch(epoch)
    return list(sampler)[position:]


def _batches(
    dataset: ConcatMultiViewDataset, sampler: ViewCountBatchSampler, start_step: int, cfg: TrainConfig
) -> Iterator[Any]:
    """Batches from step ``start_step`` on, epoch after epoch, forever."""
    steps_per_epoch = len(sampler)
    epoch, position = divmod(start_step, steps_per_epoch)
    while True:
        dataset.set_epoch(epoch)
        loader = DataLoader(
            dataset,
            batch_sampler=_epoch_batches(sampler, epoch, position),
            collate_fn=collate_multiview,
            num_workers=cfg.num_workers,
            # A private generator: making the loader's iterator must not draw from the global
            # torch stream, or a resumed run would drift from an uninterrupted one.
            generator=torch.Generator().manual_seed(cfg.seed + epoch),
        )
        yield from loader
        epoch, position = epoch + 1, 0


def _finite_or_none(value: float) -> float | None:
    """JSON has no infinity: a median over mostly missed objects is written as null."""
    return value if math.isfinite(value) else None


def _eval_record(step: int, reports: Mapping[int, tuple[AccuracyReport, list[ObjectResult]]]) -> dict[str, Any]:
    views = {}
    for v, (report, results) in reports.items():
        row = report.all
        views[str(v)] = {
            "adds_auc": row.adds_auc,
            "add_or_adds_auc": row.add_or_adds_auc,
            "adds_below_2cm_pct": row.adds_below_pct,
            "add_or_adds_below_2cm_pct": row.add_or_adds_below_pct,
            "objects": row.count,
            "median_add_m": _finite_or_none(float(np.median([r.errors.add_m for r in results]))),
        }
    return {"kind": "eval", "step": step, "views": views}


# -- the loop -----------------------------------------------------------------------------------


def train(cfg: TrainConfig, resume: bool = False) -> Path:
    """Train MV6D as ``cfg`` says, optionally resuming ``cfg.out/latest.pt``; see the module docstring.

    Args:
        cfg: the run's settings.
        resume: continue the run in ``cfg.out`` from its checkpoint (which must exist); without
            it, ``cfg.out`` must not hold a checkpoint yet (nothing is overwritten by mistake).

    Returns:
        The path of the final checkpoint, ``cfg.out/latest.pt``.
    """
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"cfg must be a TrainConfig, got {type(cfg).__name__}")
    dist = dist_utils.init_distributed(cfg.device)
    if cfg.image_only and dist.world_size > 1:
        dist_utils.cleanup()
        raise ValueError("TrainConfig.image_only runs in one process (it leaves most parameters unused)")
    try:
        return _train(cfg, resume, dist)
    finally:
        dist_utils.cleanup()


def _train(cfg: TrainConfig, resume: bool, dist: dist_utils.DistInfo) -> Path:
    from tqdm import tqdm

    out = Path(cfg.out)
    ckpt_path = out / CHECKPOINT_NAME
    device = dist.device
    if resume and not ckpt_path.is_file():
        raise ValueError(f"cannot resume: {ckpt_path} does not exist")
    if not resume and ckpt_path.exists():
        raise ValueError(
            f"{ckpt_path} already exists: pass resume=True to continue that run, or choose another out folder"
        )

    # resolve the configs (a resumed run keeps its learning-rate cycle)
    ckpt = load_checkpoint(ckpt_path, map_location="cpu") if resume else None
    if ckpt is not None and cfg.cycle_steps is None and ckpt["train_config"]:
        cfg = dataclasses.replace(cfg, cycle_steps=ckpt["train_config"]["cycle_steps"])
    cfg = resolve_config(cfg)
    models = load_object_models(cfg.models_dir)
    info = model_info(models, looks=dataset_looks(cfg.data))
    # The class head is sized from the object set: its obj_ids, ascending, are the classes.
    model_cfg = network_config_for(cfg.model, [m.obj_id for m in models])
    with_image_seg = cfg.loss.image_seg_weight > 0
    if with_image_seg:
        model_cfg = dataclasses.replace(model_cfg, image_seg_head=True)
    if ckpt is not None:
        _check_resumable(ckpt["train_config"] or {}, cfg, ckpt_path)
        differing = [
            n for n in config_differences(model_config_from_dict(ckpt["model_config"]), model_cfg)
            if n not in INFERENCE_FIELDS
        ]  # fmt: skip
        if differing:
            raise ValueError(
                f"cannot resume {ckpt_path}: preset {cfg.model!r} now differs from the stored model "
                f"config in {differing}"
            )

    # data: training items, this rank's share of the batches, evaluation items
    # opened once: a BOP root is indexed by reading every chunk's tables
    datasets = [open_dataset(root, cfg.layout, anchor_obj_id=cfg.anchor_obj_id) for root in (cfg.data, *cfg.extra_data)]
    num_cameras = dataset_num_cameras(datasets[0])
    view_lists, redraw = view_lists_for(num_cameras, cfg.view_counts)
    loader_cfg = LoaderConfig(
        points_per_view=cfg.points_per_view, class_obj_ids=model_cfg.classes,
        augment=AugmentConfig() if cfg.augment else None, seed=cfg.seed,
        label_image_stride=LABEL_IMAGE_STRIDE if with_image_seg else 0,
    )  # fmt: skip
    # Each extra root draws with its own seed: its scene ids repeat the first root's.
    train_set = ConcatMultiViewDataset([
        MultiViewDataset(dataset, "train", models, view_lists,
                         dataclasses.replace(loader_cfg, seed=cfg.seed + i), cameras=cfg.camera_poses,
                         redraw_partners=redraw)
        for i, dataset in enumerate(datasets)
    ])  # fmt: skip
    sampler = ViewCountBatchSampler(
        train_set.item_view_counts, base_batch_size=cfg.base_batch_size, seed=cfg.seed,
        num_replicas=dist.world_size, rank=dist.rank,
    )  # fmt: skip
    steps_per_epoch = len(sampler)
    eval_set = None
    eval_ids = datasets[0].scene_ids(cfg.eval_split)[: cfg.eval_scenes]
    if dist.is_main and cfg.eval_every > 0 and eval_ids and not cfg.image_only:
        eval_set = MultiViewDataset(
            datasets[0], cfg.eval_split, models, [lists[0] for lists in view_lists.values()],
            dataclasses.replace(loader_cfg, augment=None, label_image_stride=0), scene_ids=eval_ids,
            cameras=cfg.camera_poses,
        )  # fmt: skip
    elif dist.is_main and cfg.eval_every > 0 and not cfg.image_only:
        warnings.warn(f"{cfg.data} has no {cfg.eval_split} scenes: the run will not be evaluated", stacklevel=2)

    # model, optimiser, schedule (the same initial weights on every rank)
    _seed_everything(cfg.seed)
    model = MV6DNet(model_cfg).to(device)
    if cfg.init_from is not None and ckpt is None:
        # A resumed run already holds its weights; the initial ones matter only at step 0.
        # Point-wise weights only: an object keypoint network (mv6d train-objects) is not
        # carried into a new point-wise training run.
        # The image-segmentation head is a training aid: kept where both networks have it.
        state = load_model(cfg.init_from, expected_cfg=model_cfg)[0].state_dict()
        state = {k: v for k, v in state.items() if k.split(".", 1)[0] not in ADD_ON_FIELDS}
        if not with_image_seg:
            state = {k: v for k, v in state.items() if not k.startswith("image_seg.")}
        missing, unexpected = model.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith("image_seg.") for k in missing):
            raise ValueError(f"{cfg.init_from}: weights do not fit the network (missing {missing}, unexpected {unexpected})")
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.max_lr)
    scheduler = cyclic_lr_scheduler(optimizer, cfg.base_lr, cfg.max_lr, cfg.cycle_steps)
    scaler = torch.amp.GradScaler("cuda", enabled=device.type == "cuda" and cfg.amp == "fp16")
    autocast = _autocast(device, cfg.amp)
    # Each rank draws its own dropout / sampling randomness from here on.
    _seed_everything(cfg.seed + 1 + dist.rank)

    step = 0
    if ckpt is not None:
        restore_training_state(ckpt, model, optimizer, scheduler)
        extra = ckpt["extra"]
        if scaler.is_enabled() and extra.get("grad_scaler"):
            scaler.load_state_dict(extra["grad_scaler"])
        step = int(ckpt["step"])
        rng = extra.get("rng", [])
        if extra.get("world_size") == dist.world_size and len(rng) == dist.world_size:
            set_rng_state(rng[dist.rank])
        elif dist.is_main:
            warnings.warn(
                f"resuming {ckpt_path} with {dist.world_size} processes instead of {extra.get('world_size')}: "
                "the batches and random draws differ from an uninterrupted run",
                stacklevel=2,
            )
        if extra.get("steps_per_epoch") != steps_per_epoch and dist.is_main:
            warnings.warn(
                f"resuming {ckpt_path}: an epoch now has {steps_per_epoch} steps instead of "
                f"{extra.get('steps_per_epoch')} (other data or process count), so the data order differs",
                stacklevel=2,
            )
    del ckpt
    if dist.world_size > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    net = unwrap_model(model)

    # run files: the resolved configs; metrics logged after the checkpoint are dropped
    if dist.is_main:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / CONFIG_NAME, {
            "train_config": to_plain(cfg), "model_config": model_cfg.to_dict(),
            "world_size": dist.world_size, "steps_per_epoch": steps_per_epoch, "torch": torch.__version__,
        }, indent=2)  # fmt: skip
        _truncate_metrics(out / METRICS_NAME, step)

    def write_checkpoint() -> None:
        # Every rank's random state, so that every rank resumes its own stream.
        states = dist_utils.all_gather_object(rng_state())
        if dist.is_main:
            extra = {
                "rng": states, "world_size": dist.world_size, "steps_per_epoch": steps_per_epoch,
                "objects": object_table(models),  # what inference checks its models against
            }  # fmt: skip
            if scaler.is_enabled():
                extra["grad_scaler"] = scaler.state_dict()
            save_checkpoint(
                ckpt_path, model, optimizer, scheduler, step, step // steps_per_epoch, model_cfg, cfg, extra
            )

    show = dist.is_main and cfg.progress
    bar = tqdm(total=cfg.steps, initial=step, desc="train", dynamic_ncols=True, disable=not show)
    batches = _batches(train_set, sampler, step, cfg)
    model.train()
    tic, tic_step = time.perf_counter(), step
    while step < cfg.steps:
        batch = next(batches).to(device)

        # forward, backward, update (the loss in float32 even under autocast)
        if cfg.image_only:
            with autocast:
                logits = net.image_segmentation(net.image_features(batch.images))
            image_seg = image_seg_loss(logits, batch, cfg.loss.focal_gamma)
            losses = {"total": cfg.loss.image_seg_weight * image_seg, "image_seg": image_seg}
        else:
            with autocast:
                output = model(batch)
            losses = loss_dict(output, batch, cfg.loss)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(losses["total"]).backward()
        scaler.step(optimizer)
        scaler.update()
        lr = scheduler.get_last_lr()[0]  # the rate this step used
        scheduler.step()
        step += 1

        # logging: losses averaged over the ranks
        logged = dist_utils.all_reduce_mean({k: v.detach() for k, v in losses.items()}, device)
        if not math.isfinite(logged["total"]):
            raise FloatingPointError(f"non-finite loss at step {step}: {logged}")
        bar.update(1)
        shown = {"loss": f"{logged['total']:.4f}"}
        for key, label, scale in (("seg", "seg", 1), ("centre", "centre_mm", 1e3), ("keypoints", "kp_mm", 1e3),
                                  ("image_seg", "img_seg", 1)):  # fmt: skip
            if key in logged:
                shown[label] = f"{logged[key] * scale:.4f}" if scale == 1 else f"{logged[key] * scale:.1f}"
        bar.set_postfix(**shown, lr=f"{lr:.2e}", refresh=False)
        if dist.is_main and (step % cfg.log_every == 0 or step == cfg.steps):
            rate = (step - tic_step) / max(time.perf_counter() - tic, 1e-9)
            _append_jsonl(out / METRICS_NAME, {"kind": "train", "step": step, "lr": lr, **logged, "steps_per_s": rate})
            tic, tic_step = time.perf_counter(), step

        # evaluation on a few scenes (rank 0; it leaves the training random streams untouched)
        paused = time.perf_counter()
        if eval_set is not None and (step % cfg.eval_every == 0 or step == cfg.steps):
            with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
                reports = evaluate(net, eval_set, info, cfg.inference, autocast)
            if reports:
                record = _eval_record(step, reports)
                _append_jsonl(out / METRICS_NAME, record)
                summary = ", ".join(
                    f"{v} views: ADD-S AUC {r['adds_auc']:.1f}, ADD(-S) AUC {r['add_or_adds_auc']:.1f}"
                    for v, r in record["views"].items()
                )
                bar.write(f"step {step}: {summary}")

        # checkpoint
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            write_checkpoint()
        tic += time.perf_counter() - paused  # steps_per_s counts training time only
    bar.close()
    batches.close()  # ends the loader (and its workers) mid-epoch
    dist_utils.barrier()  # no rank returns before the checkpoint is on disk
    return ckpt_path
