"""Training crops of the object keypoint network (``mv6d.model.object_keypoints``).

A crop is one object of one multi-view sample: its points (the ground-truth segmentation of the
sample's fused cloud, i.e. exactly the points the network would segment if it were perfect), its
class and its 9 ground-truth keypoints in the sample's reference frame. At inference the crop
comes from the predicted segmentation and the voted centre instead, so training redraws every
crop each time it is read: the centre is jittered by the centre-voting error, a random share of
the points is dropped, and points of the surroundings (background or other objects within the
object's radius) are mixed in, as a real segmentation leaks at object borders.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mv6d.data.dataset import MultiViewSample
from mv6d.data.objects import CLASS_OBJ_IDS, label_of_obj_id
from mv6d.model.object_keypoints import crop_object

__all__ = ["CropJitter", "ObjectCropSet", "crops_of_sample", "draw_crop"]


@dataclass(frozen=True)
class CropJitter:
    """How a training crop is perturbed to look like an inference crop."""

    centre_sigma_m: float = 0.008
    """Standard deviation of each coordinate of the crop centre's error, metres (the voted
    centres of the shipped network are off by a median 12.6 mm in 3D)."""
    keep_min: float = 0.7
    """Keep a uniform share in [keep_min, 1] of the object's points."""
    leak_max: float = 0.15
    """Add surrounding points up to this share of the crop (uniform in [0, leak_max])."""
    cut_prob: float = 0.0
    """Probability that a crop also loses a PART: every point on one side of a plane of random
    direction, a uniform share in [0, cut_max] of them, as when the segmentation of a short
    training run gives a face of the object to another class (uniform dropping keeps the shape).
    0.5 left FixCam accuracy unchanged behind both a two-hour and the shipped point-wise network
    (docs/experiments.md, "What did not help")."""
    cut_max: float = 0.5
    """Largest share of the points a cut removes."""

    def __post_init__(self) -> None:
        if not (self.centre_sigma_m >= 0 and 0 < self.keep_min <= 1 and 0 <= self.leak_max < 1):
            raise ValueError(
                "CropJitter needs centre_sigma_m >= 0, 0 < keep_min <= 1 and 0 <= leak_max < 1, got "
                f"{self.centre_sigma_m}, {self.keep_min}, {self.leak_max}"
            )
        if not (0 <= self.cut_prob <= 1 and 0 <= self.cut_max < 1):
            raise ValueError(f"CropJitter needs 0 <= cut_prob <= 1 and 0 <= cut_max < 1, got {self.cut_prob}, {self.cut_max}")


@dataclass
class ObjectCropSet:
    """Object crops of many samples, stored flat (``M`` objects, ``Q`` points in all)."""

    class_index: np.ndarray
    """``(M,)`` int64 class ``label - 1`` (0..10)."""
    keypoints: np.ndarray
    """``(M, 9, 3)`` float32 ground-truth keypoints (8 + centre) in the sample's frame, metres."""
    radius_m: np.ndarray
    """``(M,)`` float32 object radius, metres (the leak radius)."""
    start: np.ndarray
    """``(M + 1,)`` int64: object ``m`` owns points ``start[m]:start[m + 1]`` of ``points``."""
    points: np.ndarray
    """``(Q, 3)`` float32 object points, metres."""
    features: np.ndarray
    """``(Q, 6)`` float32 RGB and normals of ``points``."""
    near_start: np.ndarray
    """``(M + 1,)`` int64: the surroundings of object ``m`` are ``near_*[near_start[m]:near_start[m + 1]]``."""
    near_points: np.ndarray
    """``(R, 3)`` float32 points of other labels within the radius of each object's centre."""
    near_features: np.ndarray
    """``(R, 6)`` float32."""
    scene_ids: np.ndarray
    """``(M,)`` int64 scene of each crop."""

    def __len__(self) -> int:
        return len(self.class_index)

    @staticmethod
    def concatenate(parts: Sequence[ObjectCropSet]) -> ObjectCropSet:
        """One set holding every crop of ``parts`` in order."""
        if not parts:
            raise ValueError("concatenate needs at least one ObjectCropSet")

        def offsets(name: str) -> np.ndarray:
            out, base = [np.zeros(1, dtype=np.int64)], 0
            for p in parts:
                s = getattr(p, name)
                out.append(s[1:] + base)
                base += int(s[-1])
            return np.concatenate(out)

        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return ObjectCropSet(
            class_index=cat("class_index"), keypoints=cat("keypoints"), radius_m=cat("radius_m"),
            start=offsets("start"), points=cat("points"), features=cat("features"),
            near_start=offsets("near_start"), near_points=cat("near_points"),
            near_features=cat("near_features"), scene_ids=cat("scene_ids"),
        )  # fmt: skip

    def subset(self, ids: Sequence[int] | np.ndarray) -> ObjectCropSet:
        """The crops ``ids`` (in that order), with their points and surroundings."""
        ids = np.asarray(ids, dtype=np.int64)
        if len(ids) == len(self) and np.array_equal(ids, np.arange(len(self))):
            return self

        def gather(start: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
            counts = start[ids + 1] - start[ids]
            rows = np.concatenate([np.arange(start[m], start[m + 1]) for m in ids]) if len(ids) else np.zeros(0, np.int64)
            new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
            return (new_start, *(a[rows] for a in arrays))

        start, points, features = gather(self.start, self.points, self.features)
        near_start, near_points, near_features = gather(self.near_start, self.near_points, self.near_features)
        return ObjectCropSet(
            class_index=self.class_index[ids], keypoints=self.keypoints[ids], radius_m=self.radius_m[ids],
            start=start, points=points, features=features, near_start=near_start,
            near_points=near_points, near_features=near_features, scene_ids=self.scene_ids[ids],
        )  # fmt: skip

    def save(self, path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.__dataclass_fields__})

    @staticmethod
    def load(path) -> ObjectCropSet:
        with np.load(path) as data:
            return ObjectCropSet(**{k: data[k] for k in ObjectCropSet.__dataclass_fields__})


def crops_of_sample(
    sample: MultiViewSample, radius_m: Mapping[int, float], min_points: int = 10,
    classes: Sequence[int] = CLASS_OBJ_IDS,
) -> ObjectCropSet:
    """The ground-truth crops of one sample's objects with at least ``min_points`` points; the
    class of a crop is its object's position in ``classes`` (the network's class list)."""
    points = sample.points.numpy()
    features = np.concatenate([sample.rgb_points.numpy(), sample.normals.numpy()], axis=1)
    instance = sample.instance.numpy()
    T = sample.T_ref_obj.numpy().astype(np.float64)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("cls", "kp", "r", "p", "f", "np", "nf", "n", "nn")}
    for k, obj_id in enumerate(sample.obj_ids.tolist()):
        mine = instance == k
        if int(mine.sum()) < min_points:
            continue
        # The keypoints come from the offsets of any of the object's points: point + offset.
        i = int(np.flatnonzero(mine)[0])
        kp = np.concatenate(
            [points[i] + sample.keypoint_offsets[i].numpy(), (points[i] + sample.centre_offsets[i].numpy())[None]]
        )
        r = float(radius_m[int(obj_id)])
        near = ~mine & (np.linalg.norm(points - T[k, :3, 3], axis=1) <= r)
        parts["cls"].append(np.int64(label_of_obj_id(obj_id, classes) - 1))
        parts["kp"].append(kp.astype(np.float32))
        parts["r"].append(np.float32(r))
        parts["p"].append(points[mine])
        parts["f"].append(features[mine])
        parts["n"].append(int(mine.sum()))
        parts["np"].append(points[near])
        parts["nf"].append(features[near])
        parts["nn"].append(int(near.sum()))
    m = len(parts["cls"])
    empty3, empty6 = np.zeros((0, 3), np.float32), np.zeros((0, 6), np.float32)
    return ObjectCropSet(
        class_index=np.asarray(parts["cls"], dtype=np.int64),
        keypoints=np.asarray(parts["kp"], dtype=np.float32).reshape(m, 9, 3),
        radius_m=np.asarray(parts["r"], dtype=np.float32),
        start=np.concatenate([[0], np.cumsum(parts["n"], dtype=np.int64)]).astype(np.int64),
        points=np.concatenate(parts["p"]).astype(np.float32) if m else empty3,
        features=np.concatenate(parts["f"]).astype(np.float32) if m else empty6,
        near_start=np.concatenate([[0], np.cumsum(parts["nn"], dtype=np.int64)]).astype(np.int64),
        near_points=np.concatenate(parts["np"]).astype(np.float32) if m else empty3,
        near_features=np.concatenate(parts["nf"]).astype(np.float32) if m else empty6,
        scene_ids=np.full(m, sample.scene_id, dtype=np.int64),
    )


def draw_crop(
    crops: ObjectCropSet, m: int, num_points: int, rng: np.random.Generator, jitter: CropJitter | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crop ``m`` drawn for the network: ``xyz (P, 3)``, ``features (P, 6)`` and the per-point
    targets ``keypoint_j - point`` ``(P, 9, 3)``, all relative to the (jittered) centre.

    Without ``jitter`` the crop is centred on the true centre and holds only the object's points.
    """
    pts = crops.points[crops.start[m] : crops.start[m + 1]]
    feats = crops.features[crops.start[m] : crops.start[m + 1]]
    centre = crops.keypoints[m, -1].astype(np.float64)
    if jitter is not None:
        keep = rng.random(len(pts)) < rng.uniform(jitter.keep_min, 1.0)
        if jitter.cut_prob > 0 and rng.random() < jitter.cut_prob:  # no draw at all without cuts
            keep &= _cut_side(pts, rng, jitter.cut_max)
        if keep.sum() >= 3:
            pts, feats = pts[keep], feats[keep]
        near = slice(crops.near_start[m], crops.near_start[m + 1])
        n_near = len(crops.near_points[near])
        n_leak = min(n_near, int(rng.uniform(0, jitter.leak_max) * len(pts)))
        if n_leak:
            pick = rng.choice(n_near, n_leak, replace=False)
            pts = np.concatenate([pts, crops.near_points[near][pick]])
            feats = np.concatenate([feats, crops.near_features[near][pick]])
        centre = centre + rng.normal(0.0, jitter.centre_sigma_m, 3)
    xyz, f = crop_object(pts, feats[:, :3], feats[:, 3:], centre, num_points, rng)
    targets = (crops.keypoints[m][None, :, :] - centre).astype(np.float32) - xyz[:, None, :]
    return xyz, f, targets


def _cut_side(pts: np.ndarray, rng: np.random.Generator, cut_max: float) -> np.ndarray:
    """``(n,)`` bool: False for the points on one side of a random plane, a uniform share in
    ``[0, cut_max]`` of ``pts (n, 3)``."""
    direction = rng.normal(size=3)
    along = pts @ (direction / max(np.linalg.norm(direction), 1e-12))
    return along >= np.quantile(along, rng.uniform(0.0, cut_max))


def batch_of_crops(
    crops: ObjectCropSet, ids: Sequence[int], num_points: int, rng: np.random.Generator, jitter: CropJitter | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``xyz (B, P, 3)``, ``features (B, P, 6)``, ``class_index (B,)`` and targets ``(B, P, 9, 3)``."""
    drawn = [draw_crop(crops, int(m), num_points, rng, jitter) for m in ids]
    xyz, feats, targets = (torch.from_numpy(np.stack(a)) for a in zip(*drawn))
    return xyz, feats, torch.from_numpy(crops.class_index[np.asarray(ids)]), targets
