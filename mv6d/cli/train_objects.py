"""``mv6d train-objects``: train the object keypoint network (or its refiner) of a trained
point-wise checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from mv6d.assets import SHIPPED_CHECKPOINT


def train_objects(
    checkpoint: Path = SHIPPED_CHECKPOINT,
    data: Path = Path("data/mv-ycb-movingcam"),
    extra_data: tuple[Path, ...] = (),
    out: Path = Path("runs/objects"),
    epochs: int = 30,
    batch_size: int = 64,
    lr: float = 1e-3,
    scenes: int | None = None,
    test_scenes: int = 30,
    eval_every: int = 5,
    models: Path | None = None,
    threads: int | None = None,
    workers: int = 2,
    seed: int = 0,
    warm_start: bool = False,
    refiner: bool = False,
    keep_min: float = 0.7,
    leak_max: float = 0.15,
    cut_prob: float = 0.0,
    amp: Literal["none", "bf16"] = "none",
    anchor_obj_id: int | None = None,
    progress: bool = True,
) -> int:
    """Train an object keypoint network (``mv6d.model.object_keypoints``) on ground-truth crops
    of DATA's training scenes and write OUT/checkpoint.pt: CHECKPOINT unchanged (point-wise
    weights, optimiser and scheduler states), plus the object network, which replaces the point-wise keypoint votes at
    inference. OUT also gets the crops (crops_train.npz, crops_test.npz; a cached file is
    extended with the crops of the scenes it lacks) and metrics.jsonl (loss per epoch; on the test crops, the fitted rotations' median
    error and share under 15 degrees every --eval-every epochs) and training.png (their curves).
    The checkpoint is written
    atomically after every epoch.

    Args:
        checkpoint: A trained point-wise checkpoint (``mv6d train``); its object network, if any,
            is replaced.
        data: Dataset root written by ``mv6d generate`` (its training scenes give the crops).
        extra_data: More dataset roots whose training scenes give crops too (e.g. the same rig
            rendered with the other texture set; their crops are cached as crops_train_1.npz,
            ...); the test crops come from DATA.
        out: Output folder.
        epochs: Passes over the training crops (each pass redraws every crop).
        batch_size: Crops per step.
        lr: Adam's initial rate (cosine decay to 1% over the run).
        scenes: Use only the first this many training scenes; default: all.
        test_scenes: Test scenes whose crops measure the rotation error (0: none).
        eval_every: Evaluate on the test crops every this many epochs (and after the last).
        models: Object models folder; default: DATA/models, else the project's assets/models.
        threads: torch CPU threads; default: torch's choice.
        workers: Processes that cut the crops (0: the main process); the crops are the same
            for any number.
        seed: Seed of the crop draws and the initial weights.
        warm_start: Start from CHECKPOINT's network (its config and weights) instead of new
            weights, e.g. to go on training it on more scenes.
        refiner: Train the refiner network (``MV6DNet.object_refiner``) behind CHECKPOINT's
            object network instead of the object network itself.
        keep_min: Crop jitter: keep a uniform share in [keep_min, 1] of an object's points.
        leak_max: Crop jitter: add surrounding points up to this share of the crop.
        cut_prob: Crop jitter: probability that a crop loses every point on one side of a random
            plane (up to half of them), as a weak segmentation gives a face to another class.
        amp: ``bf16``: train under CPU bfloat16 autocast (faster where the CPU has native bf16).
        anchor_obj_id: For bop-video scenes without world camera poses (cam_R_w2c / cam_t_w2c):
            the obj_id of a static object whose frame is the world.
        progress: Show progress bars.
    """
    import json
    from dataclasses import asdict

    import numpy as np
    import torch

    from mv6d.data.layouts import open_dataset
    from mv6d.data.models import load_object_models
    from mv6d.model.config import ObjectNetConfig
    from mv6d.model.object_keypoints import ObjectKeypointNet
    from mv6d.train.checkpoint import CheckpointError, attach_object_net, load_model
    from mv6d.train.object_crops import CropJitter, ObjectCropSet
    from mv6d.train.object_trainer import (
        ObjectTrainConfig,
        build_crop_set,
        crop_dataset,
        crop_rotations,
        evaluate_object_net,
        plot_object_training,
        train_object_net,
    )

    try:
        base_model, cfg = load_model(checkpoint)
        train_cfg = ObjectTrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, amp=amp)
        jitter = CropJitter(keep_min=keep_min, leak_max=leak_max, cut_prob=cut_prob)
        roots = (Path(data), *(Path(p) for p in extra_data))
        opened = [open_dataset(root, anchor_obj_id=anchor_obj_id) for root in roots]
        splits = [{s: d.scene_ids(s) for s in ("train", "test")} for d in opened]
        for root, root_split in zip(roots, splits):
            if not root_split["train"]:
                raise ValueError(f"{root} has no training scenes")
        split = splits[0]
        if eval_every < 1 or test_scenes < 0 or workers < 0 or (scenes is not None and scenes < 1):
            raise ValueError("--eval-every must be >= 1, --test-scenes >= 0, --workers >= 0 and --scenes >= 1")
        if refiner and cfg.object_net is None:
            raise ValueError(f"--refiner trains behind an object network, and {checkpoint} has none (train it first)")
    except (ValueError, FileNotFoundError, CheckpointError) as exc:
        raise SystemExit(f"mv6d train-objects: {exc}") from None
    if threads is not None:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    obj_models = load_object_models(models if models is not None else opened[0].models_dir)
    unknown = sorted(set(cfg.classes) - {m.obj_id for m in obj_models})
    if unknown:
        raise SystemExit(f"mv6d train-objects: the models lack obj_ids {unknown} of the network's classes {cfg.classes}")
    radius = {m.obj_id: m.diameter_m / 2 for m in obj_models}
    keypoints = {m.obj_id: m.keypoints for m in obj_models}
    out.mkdir(parents=True, exist_ok=True)

    def crops(which: str, ids: list[int], root_index: int = 0) -> ObjectCropSet:
        path = out / f"crops_{which}{f'_{root_index}' if root_index else ''}.npz"
        cached = ObjectCropSet.load(path) if path.is_file() else None
        have = set() if cached is None else set(cached.scene_ids.tolist())
        missing = [i for i in ids if i not in have]
        if not missing:
            return cached.subset(np.flatnonzero(np.isin(cached.scene_ids, ids)))
        dataset = crop_dataset(
            roots[root_index], which, missing, obj_models, cfg.points_per_view, seed + root_index, cfg.classes
        )
        built = build_crop_set(dataset, radius, progress=progress, workers=workers)
        result = built if cached is None else ObjectCropSet.concatenate([cached, built])
        result.save(path)
        return result.subset(np.flatnonzero(np.isin(result.scene_ids, ids)))

    train_ids = [s["train"][:scenes] if scenes is not None else s["train"] for s in splits]
    train_crops = ObjectCropSet.concatenate([crops("train", ids, i) for i, ids in enumerate(train_ids)])
    num_train_scenes = sum(len(ids) for ids in train_ids)
    test_crops = crops("test", split["test"][:test_scenes]) if test_scenes and split["test"] else None
    print(f"{len(train_crops)} training crops from {num_train_scenes} scenes"
          + (f", {len(test_crops)} test crops" if test_crops is not None else ""))

    part = "object_refiner" if refiner else "object_net"
    if warm_start:
        if getattr(cfg, part) is None:
            raise SystemExit(f"mv6d train-objects: --warm-start needs an {part} in {checkpoint}, it has none")
        net_cfg, net = getattr(cfg, part), getattr(base_model, part)
    else:
        net_cfg = ObjectNetConfig(num_classes=cfg.num_classes - 1, num_keypoints=cfg.num_keypoints)
        net = ObjectKeypointNet(net_cfg)
    coarse = base_model.object_net if refiner else None  # the refiner is scored behind it
    del base_model
    log_path = out / "metrics.jsonl"
    log_path.write_text("")

    def on_epoch(epoch: int, net: ObjectKeypointNet, row: dict) -> None:
        if test_crops is not None and (epoch % eval_every == 0 or epoch == epochs):
            scores = (
                evaluate_object_net(coarse, test_crops, keypoints, refiner=net, classes=cfg.classes)
                if coarse is not None
                else evaluate_object_net(net, test_crops, keypoints, classes=cfg.classes)
            )
            row.update({f"test_{k}": v for k, v in scores.items()})
        with log_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps({k: round(v, 3) for k, v in row.items()}), flush=True)
        info = {"epoch": epoch, "of_epochs": epochs, "source": str(checkpoint), "data": str(data),
                "extra_data": [str(r) for r in extra_data],
                "train_scenes": num_train_scenes, "train_crops": len(train_crops), "jitter": asdict(jitter), **row}  # fmt: skip
        attach_object_net(checkpoint, out / "checkpoint.pt", net, net_cfg, info, part=part)

    rotations = crop_rotations(train_crops, keypoints, cfg.classes) if refiner else None
    rows = train_object_net(
        net, train_crops, train_cfg, jitter, on_epoch=on_epoch, progress=progress, rotations=rotations
    )
    print(f"curves: {plot_object_training(rows, out / 'training.png')}")
    print(f"checkpoint: {out / 'checkpoint.pt'}")
    return 0

