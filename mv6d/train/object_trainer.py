"""Training of the object keypoint network on ground-truth crops (``mv6d train-objects``).

The point-wise network stays frozen and untouched: the object network learns from crops of the
training scenes (``mv6d.train.object_crops``) and is then stored INSIDE a copy of the point-wise
checkpoint (``MV6DNet.object_net``, its config in ``ModelConfig.object_net``), so that one file
still holds the whole model.

Loss: L1 between the per-point votes and their targets ``keypoint_j - point``, averaged over the
crop's points, its 9 keypoints and the 3 coordinates (the point-wise loss of PVN3D, on one
object). Evaluation on held-out crops: each keypoint is the mean of its votes, the pose is the
least-squares fit of the model keypoints to them, and the report gives the median rotation error,
the share under 15 degrees and the median centre error.

The refiner (``MV6DNet.object_refiner``) trains on the same crops seen from a pose estimate
(``to_pose_frame``): the true rotation turned by a random rotation of ``refine_sigma_deg`` and
the true centre moved by ``refine_centre_sigma_m``, i.e. the errors the object network leaves.
It is evaluated behind the object network, as inference runs it.
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from mv6d.data.augment import AugmentConfig
from mv6d.data.dataset import LoaderConfig, MultiViewDataset
from mv6d.data.objects import CLASS_OBJ_IDS
from mv6d.data.layouts import open_dataset
from mv6d.data.models import ObjectModel
from mv6d.model.object_keypoints import ObjectKeypointNet, refine_keypoints, to_pose_frame
from mv6d.geometry.se3 import rotation_angle_rad
from mv6d.pose.fit import fit_rigid_transform
from mv6d.train.object_crops import CropJitter, ObjectCropSet, batch_of_crops, crops_of_sample

__all__ = [
    "ObjectTrainConfig", "build_crop_set", "crop_dataset", "crop_rotations", "crop_view_lists",
    "evaluate_object_net", "plot_object_training", "train_object_net",
]  # fmt: skip


@dataclass(frozen=True)
class ObjectTrainConfig:
    """Optimisation of the object keypoint network."""

    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    """Adam's rate at the start; cosine decay to 1% of it over all epochs."""
    weight_decay: float = 0.0
    seed: int = 0
    refine_sigma_deg: float = 20.0
    """Refiner training: the estimate's rotation error is about a random axis, by an angle
    ``|N(0, sigma)|`` (at most 90 degrees); the object network leaves a median 17 degrees."""
    refine_centre_sigma_m: float = 0.006
    """Refiner training: standard deviation of each coordinate of the estimate's centre error
    (the object network leaves a median 6 mm in 3D)."""
    amp: Literal["none", "bf16"] = "none"
    """``"bf16"``: the network's forward under CPU autocast (bfloat16 matrix products; the weights,
    the optimiser and the loss stay float32). Faster where the CPU has native bf16."""

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ObjectTrainConfig.{name} must be an int >= 1, got {value!r}")
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ValueError(f"ObjectTrainConfig needs lr > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}")
        if self.amp not in ("none", "bf16"):
            raise ValueError(f"ObjectTrainConfig.amp must be 'none' or 'bf16', got {self.amp!r}")
        if not (self.refine_sigma_deg >= 0 and self.refine_centre_sigma_m >= 0):
            raise ValueError(
                "ObjectTrainConfig needs refine_sigma_deg >= 0 and refine_centre_sigma_m >= 0, got "
                f"{self.refine_sigma_deg}, {self.refine_centre_sigma_m}"
            )


def crop_rotations(
    crops: ObjectCropSet, model_keypoints: Mapping[int, np.ndarray], classes: Sequence[int] = CLASS_OBJ_IDS
) -> np.ndarray:
    """``(M, 3, 3)`` true rotation of every crop: the fit of its class's model keypoints to its
    ground-truth keypoints (exact, as those are the transformed model keypoints); class ``c`` is
    obj_id ``classes[c]`` (the network's class list)."""
    return np.stack(
        [
            fit_rigid_transform(model_keypoints[classes[int(c)]], kp.astype(np.float64))[0]
            for c, kp in zip(crops.class_index, crops.keypoints)
        ]
    ).reshape(-1, 3, 3)


def _estimate_like(
    rotations: np.ndarray, centres: np.ndarray, cfg: ObjectTrainConfig, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotations ``(B, 3, 3)`` and centres ``(B, 3)`` perturbed like the object network's estimates."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=(len(rotations), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.minimum(np.abs(rng.normal(0.0, math.radians(cfg.refine_sigma_deg), len(rotations))), math.pi / 2)
    R = rotations @ Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
    c = centres + rng.normal(0.0, cfg.refine_centre_sigma_m, centres.shape)
    return torch.as_tensor(R, dtype=torch.float32), torch.as_tensor(c, dtype=torch.float32)


def crop_view_lists(num_cameras: int) -> list[tuple[int, ...]]:
    """The view lists whose samples give crops: every single view, then one list of each larger
    count (``(0, 1)``, ``(0, 1, 2)``, ...), so that crops of 1..V fused views are seen."""
    return [(c,) for c in range(num_cameras)] + [tuple(range(v)) for v in range(2, num_cameras + 1)]


def crop_dataset(
    data: Path, split: str, scene_ids: Sequence[int], models: Sequence[ObjectModel], points_per_view: int, seed: int,
    classes: Sequence[int] = CLASS_OBJ_IDS,
) -> MultiViewDataset:
    """The samples whose ground-truth crops train (``split="train"``, RGB augmented) or test the
    object network: :func:`crop_view_lists` of every scene, ``points_per_view`` and ``classes``
    as the network's."""
    num_cameras = open_dataset(data).num_views(scene_ids[0])
    loader = LoaderConfig(
        points_per_view=points_per_view, augment=AugmentConfig() if split == "train" else None, seed=seed,
        class_obj_ids=tuple(classes),
    )
    return MultiViewDataset(data, split, models, crop_view_lists(num_cameras), loader, scene_ids=scene_ids)


def build_crop_set(
    dataset: MultiViewDataset, radius_m: Mapping[int, float], progress: bool = True, workers: int = 0
) -> ObjectCropSet:
    """The ground-truth crops of every item of ``dataset`` (its current epoch's draws), in item
    order, with the classes of the dataset's ``LoaderConfig``. ``workers > 0`` cuts them in that
    many loader processes; every item's draws come from its own seeds, so the crops are the same
    as with ``workers = 0`` (the main process)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an int >= 0, got {workers!r}")
    # batch_size=None hands each item to collate_fn alone: the worker builds and cuts it.
    cut = functools.partial(crops_of_sample, radius_m=dict(radius_m), classes=dataset.cfg.class_obj_ids)
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=workers, collate_fn=cut)
    parts = list(tqdm(loader, total=len(dataset), desc="crops", unit="sample", disable=not progress))
    return ObjectCropSet.concatenate(parts)


@torch.no_grad()
def evaluate_object_net(
    net: ObjectKeypointNet,
    crops: ObjectCropSet,
    model_keypoints: Mapping[int, np.ndarray],
    jitter: CropJitter | None = CropJitter(),
    seed: int = 1,
    batch_size: int = 128,
    refiner: ObjectKeypointNet | None = None,
    refine_steps: int = 2,
    classes: Sequence[int] = CLASS_OBJ_IDS,
) -> dict[str, float]:
    """Keypoint L1 and the fitted poses' errors on ``crops`` (drawn once with ``jitter`` and
    ``seed``), after ``net`` and, where given, ``refine_steps`` steps of ``refiner``.

    Returns:
        ``{"l1_mm", "rot_median_deg", "rot_under_15", "centre_median_mm", "count"}``; with a
        refiner also ``"coarse_rot_median_deg"`` (the object network's alone).
    """
    nets = [net] if refiner is None else [net, refiner]
    was = [m.training for m in nets]
    for m in nets:
        m.eval()
    rng = np.random.default_rng(seed)
    P = net.cfg.num_points
    l1, rot, coarse_rot, centre = [], [], [], []

    R_true = crop_rotations(crops, model_keypoints, classes)

    def rotation_errors(kp: np.ndarray, ids: list[int]) -> list[float]:
        out = []
        for b, m in enumerate(ids):
            try:
                R_est, _ = fit_rigid_transform(model_keypoints[classes[int(crops.class_index[m])]], kp[b])
            except ValueError:  # collapsed keypoints: as wrong as a rotation gets
                out.append(180.0)
            else:
                out.append(math.degrees(float(rotation_angle_rad(R_est, R_true[m]))))
        return out

    for lo in range(0, len(crops), batch_size):
        ids = list(range(lo, min(lo + batch_size, len(crops))))
        xyz, feats, cls, targets = batch_of_crops(crops, ids, P, rng, jitter)
        kp = ObjectKeypointNet.keypoints_from_votes(xyz, net(xyz, feats, cls))
        true = (xyz[:, :, None, :] + targets)[:, 0]  # the same for every point
        if refiner is not None:
            coarse_rot += rotation_errors(kp.double().numpy(), ids)
            model_kp = torch.stack(
                [torch.tensor(np.array(model_keypoints[classes[int(crops.class_index[m])]]), dtype=xyz.dtype) for m in ids]
            )
            for _ in range(refine_steps):
                kp = refine_keypoints(refiner, xyz, feats, cls, kp, model_kp)
        l1.append((kp - true).abs().mean(dim=(1, 2)).numpy())
        rot += rotation_errors(kp.double().numpy(), ids)
        centre += np.linalg.norm((kp[:, -1] - true[:, -1]).double().numpy(), axis=1).tolist()
    for m, w in zip(nets, was):
        m.train(w)
    rot_a = np.asarray(rot)
    result = {
        "l1_mm": float(np.concatenate(l1).mean() * 1e3),
        "rot_median_deg": float(np.median(rot_a)),
        "rot_under_15": float((rot_a < 15).mean()),
        "centre_median_mm": float(np.median(centre) * 1e3),
        "count": float(len(crops)),
    }
    if refiner is not None:
        result["coarse_rot_median_deg"] = float(np.median(coarse_rot))
    return result


def train_object_net(
    net: ObjectKeypointNet,
    train: ObjectCropSet,
    cfg: ObjectTrainConfig,
    jitter: CropJitter = CropJitter(),
    on_epoch=None,
    progress: bool = True,
    rotations: np.ndarray | None = None,
) -> list[dict[str, float]]:
    """Train ``net`` in place; ``on_epoch(epoch, net, log_row)`` is called after every epoch.

    With ``rotations`` (``(M, 3, 3)``, :func:`crop_rotations` of ``train``) ``net`` is trained as
    a refiner: each crop is seen from a perturbed true pose (module docstring).

    Returns:
        One row per epoch: ``{"epoch", "loss_mm", "lr", "seconds"}``.
    """
    if len(train) == 0:
        raise ValueError("the training crop set is empty")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(train) / cfg.batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs * steps_per_epoch, eta_min=cfg.lr * 0.01)
    P = net.cfg.num_points
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if cfg.amp == "bf16" else contextlib.nullcontext()
    rows = []
    net.train()
    for epoch in range(cfg.epochs):
        start, losses = time.perf_counter(), []
        order = rng.permutation(len(train))
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
        for s in bar:
            ids = order[s * cfg.batch_size : (s + 1) * cfg.batch_size]
            if len(ids) < 2:  # batch norm needs two crops
                continue
            xyz, feats, cls, targets = batch_of_crops(train, ids, P, rng, jitter)
            if rotations is not None:
                keypoints = targets[:, 0] + xyz[:, 0, None, :]  # (B, 9, 3) relative to the crop centre
                R, c = _estimate_like(rotations[ids], keypoints[:, -1].numpy(), cfg, rng)
                xyz, feats = to_pose_frame(xyz, feats, R, c)
                targets = ((keypoints - c[:, None, :]) @ R)[:, None] - xyz[:, :, None, :]
            with autocast:
                votes = net(xyz, feats, cls)
            loss = (votes.float() - targets).abs().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
            bar.set_postfix(loss_mm=f"{losses[-1] * 1e3:.1f}")
        row = {
            "epoch": epoch + 1,
            "loss_mm": float(np.mean(losses) * 1e3),
            "lr": float(sched.get_last_lr()[0]),
            "seconds": time.perf_counter() - start,
        }
        rows.append(row)
        if on_epoch is not None:
            on_epoch(epoch + 1, net, row)
    net.eval()
    return rows


def plot_object_training(rows: Sequence[Mapping[str, float]], path: Path) -> Path:
    """Write the per-epoch training loss and held-out vote error (mm, left) and the held-out
    rotation error (median, degrees, and the share under 15 degrees, right) as a PNG; for a
    refiner also the object network's own rotation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    epochs = [r["epoch"] for r in rows]
    left.plot(epochs, [r["loss_mm"] for r in rows], label="training loss (jittered crops)")
    tested = [r for r in rows if "test_rot_median_deg" in r]
    if tested:
        te = [r["epoch"] for r in tested]
        left.plot(te, [r["test_l1_mm"] for r in tested], "o-", label="held-out crops")
        right.plot(te, [r["test_rot_median_deg"] for r in tested], "o-", color="C2", label="median rotation error")
        if all("test_coarse_rot_median_deg" in r for r in tested):  # a refiner behind the object network
            right.plot(te, [r["test_coarse_rot_median_deg"] for r in tested], "x:", color="C7", label="object network alone")
        twin = right.twinx()
        twin.plot(te, [100 * r["test_rot_under_15"] for r in tested], "s--", color="C3", label="< 15 deg")
        twin.set_ylabel("held-out crops under 15 deg (%)", color="C3")
        right.legend(loc="upper center", fontsize=8)
    refiner = bool(tested) and "test_coarse_rot_median_deg" in tested[0]
    left.set(xlabel="epoch", ylabel="keypoint L1 (mm)", title=f"object {'refiner' if refiner else 'keypoint network'}: keypoint error")
    right.set(xlabel="epoch", ylabel="median rotation error (deg)", title="held-out crops: fitted rotation")
    left.legend(fontsize=8)
    left.grid(alpha=0.3)
    right.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
