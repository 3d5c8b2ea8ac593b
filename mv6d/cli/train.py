"""``mv6d train``: train MV6D on an MV-YCB dataset, or resume a run (one or many processes)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal


def train(
    config: str = "cpu",
    data: Path = Path("data/mv-ycb-fixcam"),
    extra_data: tuple[Path, ...] = (),
    layout: Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"] | None = None,
    anchor_obj_id: int | None = None,
    out: Path = Path("runs/fixcam"),
    steps: int = 10000,
    resume: bool = False,
    base_lr: float = 1e-5,
    max_lr: float = 1e-3,
    cycle_steps: int | None = None,
    batch_size: int = 2,
    view_counts: tuple[int, ...] | None = None,
    points_per_view: int | None = None,
    augment: bool = True,
    keypoint_weight: float = 12.0,
    seg_weight: float = 1.0,
    centre_weight: float = 12.0,
    class_balance: float = 0.0,
    image_seg_weight: float = 0.0,
    image_only: bool = False,
    camera_poses: Literal["true", "nominal"] = "true",
    models: Path | None = None,
    eval_every: int = 1000,
    eval_scenes: int = 4,
    checkpoint_every: int = 1000,
    log_every: int = 50,
    num_workers: int = 2,
    seed: int = 0,
    init_from: Path | None = None,
    amp: Literal["none", "bf16", "fp16"] = "none",
    device: str = "auto",
    progress: bool = True,
) -> int:
    """Train the network; OUT gets config.json, latest.pt (every --checkpoint-every steps) and
    metrics.jsonl (losses, and ADD-S / ADD(-S) AUC on a few test scenes every --eval-every steps).

    Several GPUs: ``torchrun --nproc_per_node G -m mv6d train ...`` (the batch size is per process).
    On a small shared CPU, ``OMP_NUM_THREADS=1`` with ``--num-workers 1`` tends to be fastest.

    Args:
        config: Network preset: "paper" (the paper's sizes, for GPUs) or "cpu" (small).
        data: Dataset root: written by ``mv6d generate``, or a BOP root (train_pbr/, test/, ...).
        layout: The layout of DATA and EXTRA_DATA (mv6d/data/layouts.py); default: recognised.
        anchor_obj_id: For bop-video scenes without world camera poses (cam_R_w2c / cam_t_w2c):
            the obj_id of a static object whose frame is the world.
        extra_data: More dataset roots of the same rig whose training scenes join DATA's (e.g.
            the same rig rendered with the other texture set); evaluation reads DATA only.
        out: Run folder; it must not hold a checkpoint unless --resume is given.
        steps: Optimiser steps of the whole run (a resumed run may raise it).
        resume: Continue the run in OUT exactly where its checkpoint stopped.
        base_lr: Lowest learning rate of the triangular2 cycles.
        max_lr: Peak learning rate of the first cycle (halved every cycle).
        cycle_steps: Steps of one full learning-rate cycle; default: a third of the run.
        batch_size: Samples per batch of the largest view count (smaller counts get more).
        view_counts: View counts to train on; default: from the dataset's rig (FixCam and
            WiggleCam: all cameras; MovingCam: 1 up to all).
        points_per_view: Points drawn per view; default: the preset's.
        augment: RGB augmentation of the training images.
        keypoint_weight: Weight of the point-wise keypoint-offset loss (the paper: 12; 0 trains
            segmentation and centres only, enough where an object network gives the keypoints).
        seg_weight: Weight of the segmentation (focal) loss (the paper: 1).
        centre_weight: Weight of the centre-offset loss (the paper: 12).
        class_balance: Exponent beta of the segmentation loss's class weights (n_c / n)^-beta,
            from each batch's point counts, mean weight 1 (not in the paper; 0: unweighted, 0.5:
            inverse square root of the class frequency).
        image_seg_weight: Weight of an auxiliary per-pixel segmentation loss on the CNN's maps
            (not in the paper; 0: off). A non-zero weight adds a 1 x 1 convolution head that
            inference ignores.
        image_only: Train the CNN and its image-segmentation head alone (needs
            --image-seg-weight > 0; one process, no evaluation): the first stage of a
            two-stage CPU schedule, whose second stage starts from it with --init-from.
        camera_poses: Camera poses given to the network: the true ones, or the scenes' nominal
            ones (WiggleCam: the poses a user believes in).
        models: Object models folder; default: DATA/models, else the project's assets/models.
        eval_every: Evaluate every this many steps (0: never).
        eval_scenes: Test scenes used by each evaluation.
        checkpoint_every: Write OUT/latest.pt every this many steps.
        log_every: Append the losses to metrics.jsonl every this many steps.
        num_workers: Data-loader worker processes per training process.
        seed: Seed of the weights, the batch order and the samples' random draws.
        init_from: Start from this checkpoint's weights (fine-tuning; a fresh optimiser, schedule
            and step count). Its network must be the --config preset.
        amp: Mixed precision: none, bf16 (CUDA or CPU) or fp16 (CUDA only).
        device: auto (CUDA where available), cpu, cuda or cuda:N.
        progress: Show a progress bar.

    Returns:
        0 once the run has reached --steps.
    """
    from mv6d.model.config import MODEL_PRESETS
    from mv6d.train.loss import LossConfig
    from mv6d.train.trainer import CHECKPOINT_NAME, TrainConfig, resolve_config
    from mv6d.train.trainer import train as run_training

    # Checks that need no training, so that a wrong argument fails at once with a clear message.
    if config not in MODEL_PRESETS:
        raise SystemExit(f"mv6d train: unknown config {config!r}; choose one of {sorted(MODEL_PRESETS)}")
    if not Path(data).is_dir():
        raise SystemExit(f"mv6d train: data folder {data} does not exist (write one with `mv6d generate`)")
    for extra in extra_data:
        if not Path(extra).is_dir():
            raise SystemExit(f"mv6d train: extra data folder {extra} does not exist")
    checkpoint = Path(out) / CHECKPOINT_NAME
    if resume and not checkpoint.is_file():
        raise SystemExit(f"mv6d train: cannot resume, {checkpoint} does not exist")
    if init_from is not None and not Path(init_from).is_file():
        raise SystemExit(f"mv6d train: --init-from checkpoint {init_from} does not exist")
    if not resume and checkpoint.exists():
        raise SystemExit(
            f"mv6d train: {checkpoint} already exists; pass --resume to continue that run or choose another --out"
        )
    try:
        cfg = TrainConfig(
            data=Path(data), extra_data=tuple(Path(p) for p in extra_data), out=Path(out), model=config, steps=steps, base_lr=base_lr, max_lr=max_lr,
            cycle_steps=cycle_steps, base_batch_size=batch_size, view_counts=view_counts, layout=layout, anchor_obj_id=anchor_obj_id,
            points_per_view=points_per_view, augment=augment, camera_poses=camera_poses, models_dir=models,
            eval_every=eval_every, eval_scenes=eval_scenes, checkpoint_every=checkpoint_every, log_every=log_every,
            num_workers=num_workers, seed=seed, init_from=None if init_from is None else Path(init_from),
            amp=amp, device=device, progress=progress, image_only=image_only,
            loss=LossConfig(
                keypoint_weight=keypoint_weight, seg_weight=seg_weight, centre_weight=centre_weight,
                class_balance=class_balance, image_seg_weight=image_seg_weight,
            ),
        )  # fmt: skip
        resolved = resolve_config(cfg)  # data layout and rig
        if init_from is not None and not resume:
            from mv6d.data.models import load_object_models
            from mv6d.train.checkpoint import load_model
            from mv6d.train.trainer import network_config_for

            # unreadable, or another network (preset or object set)
            obj_ids = [m.obj_id for m in load_object_models(resolved.models_dir)]
            load_model(init_from, expected_cfg=network_config_for(config, obj_ids))
    except ValueError as exc:
        raise SystemExit(f"mv6d train: {exc}") from None
    path = run_training(cfg, resume=resume)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, one line, not one per process
        print(f"checkpoint: {path}")
    return 0
