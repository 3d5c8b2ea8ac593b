"""Training and evaluation samples of MV-YCB scenes: fused multi-view points with their targets.

One item is a ``(scene_id, view_list)`` pair. A sample holds the fused point cloud of the views
in the list, expressed in the REFERENCE frame (the camera frame of the first view of the list),
with per-point RGB, normals, provenance (view and pixel), segmentation labels and offset targets,
plus the images and the poses.

Camera poses: TRUE vs GIVEN. ``T_world_cam`` of a scene are the TRUE poses, the ones that
rendered the images; ``T_world_cam_nominal`` are the poses a user believes in (WiggleCam).
The model is GIVEN either of them, optionally with extra Gaussian noise: ``build_sample`` takes
the given poses explicitly, made by ``mv6d.data.camera_noise.given_camera_poses``. The points are fused with the GIVEN poses, because that is all a deployed system knows:
view ``i``'s points are moved by ``T_ref_cam[i] = inv(G[0]) @ G[i]`` (``G``: given world poses
of the listed views). View 0 is back-projected in its own camera frame and ``T_ref_cam[0]`` is
the identity, so view 0's points are exact whatever the given poses; the errors of the given
poses show as view ``i >= 1``'s points being misplaced against view 0's. The reference frame is
therefore the TRUE frame of the first camera, and the ground truth lives there:
``T_ref_obj = inv(T_world_cam_true[first]) @ T_world_obj``. The targets point from each
(possibly misplaced) point to its object's TRUE keypoints in that frame, so a network learns to
vote for the true pose despite pose errors.

Randomness (subsampling, pose noise, augmentation) is a pure function of
``(seed, epoch, scene_id, view_list)`` (``mv6d.data.seeds``): the same item gives the same sample in any dataset
order, in any worker, and across runs; :meth:`MultiViewDataset.set_epoch` draws new samples.
"""

from __future__ import annotations

import dataclasses

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.utils.data

from mv6d.data.augment import AugmentConfig, augment_rgb
from mv6d.data.camera_noise import CameraPoseNoise, CameraSource, apply_camera_noise, base_camera_poses
from mv6d.data.format import SceneRecord
from mv6d.data.layouts import DatasetLayout, open_dataset
from mv6d.data.models import NUM_KEYPOINTS, ObjectModel
from mv6d.data.objects import CLASS_OBJ_IDS, class_obj_ids, keypoints_by_obj_id, label_of_obj_id
from mv6d.data.seeds import STREAMS, sample_seed_sequence
from mv6d.geometry.fusion import DepthView, fuse_views
from mv6d.geometry.se3 import compose, invert_transform, transform_points, validate_transform

__all__ = [
    "ConcatMultiViewDataset",
    "LoaderConfig",
    "MultiViewSample",
    "MultiViewBatch",
    "build_sample",
    "MultiViewDataset",
    "collate_multiview",
]

@dataclass(frozen=True)
class LoaderConfig:
    """How samples are built from scenes."""

    points_per_view: int | None = 12288
    """Points drawn from each view (padding by repetition where a view has fewer); None keeps
    every valid point (the number of points then varies and batches cannot be stacked)."""
    max_depth_m: float | None = None
    """Drop points farther than this along the optical axis, metres; None keeps all."""
    augment: AugmentConfig | None = None
    """RGB augmentation (training split only); None for none. It changes the images and the
    point colours (taken from the augmented images), never depth or geometry."""
    seed: int = 0
    """Seed of subsampling and augmentation (the camera-pose noise has its own,
    ``CameraPoseNoise.seed``)."""
    label_image_stride: int = 0
    """0: no label images; ``s >= 1``: every sample carries ``label_images``, the segmentation
    label of each view sampled at the centre pixel of every ``s x s`` block (the targets of the
    auxiliary image-segmentation loss, ``LossConfig.image_seg_weight``)."""
    colour_points_per_view: int = 0
    """0: none; ``n >= 1``: every sample also carries a denser colour cloud (``colour_points``,
    ``colour_rgb``) of ``n`` points per view, drawn apart from the network's points, for the
    colour check of near-symmetric poses (``InferenceConfig.colour_points_per_view``; small
    objects get only a few dozen of the network's points)."""
    class_obj_ids: tuple[int, ...] = CLASS_OBJ_IDS
    """The network's classes (``ModelConfig.classes``): label ``c`` is ``class_obj_ids[c - 1]``.
    A scene object outside the list is refused with its obj_id named."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "class_obj_ids", class_obj_ids(self.class_obj_ids))
        if self.points_per_view is not None and (
            isinstance(self.points_per_view, bool) or not isinstance(self.points_per_view, (int, np.integer))
            or self.points_per_view < 1
        ):
            raise ValueError(
                f"LoaderConfig.points_per_view must be an int >= 1 or None, got {self.points_per_view!r}"
            )
        if self.max_depth_m is not None and not self.max_depth_m > 0:
            raise ValueError(f"LoaderConfig.max_depth_m must be > 0 or None, got {self.max_depth_m!r}")
        if self.augment is not None and not isinstance(self.augment, AugmentConfig):
            raise ValueError(
                f"LoaderConfig.augment must be an AugmentConfig or None, got {type(self.augment).__name__}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"LoaderConfig.seed must be an int >= 0, got {self.seed!r}")
        stride = self.label_image_stride
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 0:
            raise ValueError(f"LoaderConfig.label_image_stride must be an int >= 0, got {stride!r}")
        n = self.colour_points_per_view
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"LoaderConfig.colour_points_per_view must be an int >= 0, got {n!r}")


@dataclass
class MultiViewSample:
    """One multi-view sample: ``V`` views, ``N`` points, ``K`` objects of the scene.

    Every 3D quantity is in the reference frame ``ref`` (the TRUE camera frame of the first view
    of ``view_list``), metres.
    """

    points: torch.Tensor
    """``(N, 3)`` float32 fused points (fused with the GIVEN camera poses)."""
    rgb_points: torch.Tensor
    """``(N, 3)`` float32 colour of each point's pixel in ``images``, 0..1."""
    normals: torch.Tensor
    """``(N, 3)`` float32 unit normals, facing the camera that saw the point."""
    view_index: torch.Tensor
    """``(N,)`` int64 index into ``view_list`` of the view that saw each point."""
    pixel_uv: torch.Tensor
    """``(N, 2)`` int64 pixel ``(u, v) = (column, row)`` of each point in its view's image."""
    images: torch.Tensor
    """``(V, 3, H, W)`` float32 RGB images of the listed views, 0..1 (augmented in training)."""
    labels: torch.Tensor
    """``(N,)`` int64 segmentation label: 0 background, else ``label_of_obj_id(obj_id)``; read
    from the visible mask of the point's view at the point's pixel."""
    instance: torch.Tensor
    """``(N,)`` int64 index into ``obj_ids`` of the object each point belongs to, -1 on background."""
    centre_offsets: torch.Tensor
    """``(N, 3)`` float32 target ``centre - point`` (the object's centre, i.e. keypoint 8); 0 on
    background."""
    keypoint_offsets: torch.Tensor
    """``(N, 8, 3)`` float32 targets ``keypoint_j - point``; 0 on background."""
    T_ref_obj: torch.Tensor
    """``(K, 4, 4)`` float32 ground-truth object poses in the reference frame."""
    obj_ids: torch.Tensor
    """``(K,)`` int64 BOP object ids, in the scene's order."""
    visible: torch.Tensor
    """``(K,)`` bool: the object has at least one point in this sample."""
    T_ref_cam: torch.Tensor
    """``(V, 4, 4)`` float32 camera poses GIVEN to the model (true or nominal, perturbed),
    relative to the given pose of the first view (``T_ref_cam[0]`` is the identity)."""
    T_ref_cam_true: torch.Tensor
    """``(V, 4, 4)`` float32 true camera poses in the reference frame."""
    scene_id: int
    """The scene."""
    view_list: tuple[int, ...]
    """Camera indices of the scene's views, the first one defines ``ref``."""
    label_images: torch.Tensor | None = None
    """``(V, H // s, W // s)`` int64 segmentation label of every view at the centre pixel of each
    ``s x s`` block (``s = LoaderConfig.label_image_stride``), labels as ``labels``; None when
    the stride is 0."""
    colour_points: torch.Tensor | None = None
    """``(V * n, 3)`` float32 points of the colour cloud (``LoaderConfig.colour_points_per_view``
    = n), fused like ``points`` but drawn apart from them; None when n is 0."""
    colour_rgb: torch.Tensor | None = None
    """``(V * n, 3)`` float32 their colours, 0..1; None when n is 0."""

    @property
    def num_views(self) -> int:
        return len(self.view_list)

    def ground_truth_poses(self, visible_only: bool = True) -> dict[int, np.ndarray]:
        """``obj_id -> (4, 4)`` float64 ground-truth pose in the reference frame, for the objects
        this sample sees (``visible``), or for every object of the scene."""
        return {
            int(o): self.T_ref_obj[k].double().numpy()
            for k, o in enumerate(self.obj_ids.tolist())
            if bool(self.visible[k]) or not visible_only
        }


@dataclass
class MultiViewBatch:
    """``B`` samples of one view count stacked along a new first axis (see ``MultiViewSample``).

    Point-wise fields are ``(B, N, ...)``, images ``(B, V, 3, H, W)``, camera poses
    ``(B, V, 4, 4)``. Object-wise fields are padded to the largest ``K`` of the batch: padding
    entries have ``obj_ids == 0``, ``visible == False`` and identity ``T_ref_obj``; ``instance``
    indexes this padded object axis.
    """

    points: torch.Tensor
    rgb_points: torch.Tensor
    normals: torch.Tensor
    view_index: torch.Tensor
    pixel_uv: torch.Tensor
    images: torch.Tensor
    labels: torch.Tensor
    instance: torch.Tensor
    centre_offsets: torch.Tensor
    keypoint_offsets: torch.Tensor
    T_ref_obj: torch.Tensor
    obj_ids: torch.Tensor
    visible: torch.Tensor
    T_ref_cam: torch.Tensor
    T_ref_cam_true: torch.Tensor
    scene_ids: list[int]
    view_lists: list[tuple[int, ...]]
    label_images: torch.Tensor | None = None
    """``(B, V, h, w)`` int64, where the samples carry label images; else None."""
    colour_points: torch.Tensor | None = None
    """``(B, M, 3)``, where the samples carry colour clouds; else None."""
    colour_rgb: torch.Tensor | None = None
    """``(B, M, 3)``, where the samples carry colour clouds; else None."""

    def to(self, device: torch.device | str, non_blocking: bool = False) -> MultiViewBatch:
        """A copy with every tensor moved to ``device``."""
        moved = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, torch.Tensor):
                value = value.to(device, non_blocking=non_blocking)
            moved[f.name] = value
        return MultiViewBatch(**moved)


def _check_view_list(view_list: Sequence[int], num_views: int, where: str) -> tuple[int, ...]:
    try:
        views = tuple(int(c) for c in view_list)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where}: view list must be a sequence of camera indices, got {view_list!r}"
        ) from None
    if not views or len(set(views)) != len(views) or min(views) < 0 or max(views) >= num_views:
        raise ValueError(
            f"{where}: view list must hold distinct camera indices in 0..{num_views - 1}, got {views}"
        )
    return views


def _images_tensor(rgb: np.ndarray) -> torch.Tensor:
    """``(V, H, W, 3)`` uint8 images as a contiguous ``(V, 3, H, W)`` float32 tensor in 0..1.

    One strided copy converts and transposes at once, then an in-place division scales.
    """
    images = torch.empty((rgb.shape[0], 3, *rgb.shape[1:3]), dtype=torch.float32)
    return images.copy_(torch.from_numpy(rgb).permute(0, 3, 1, 2)).div_(255.0)


def build_sample(
    scene: SceneRecord,
    view_list: Sequence[int],
    keypoints: Mapping[int, np.ndarray],
    cfg: LoaderConfig,
    seed_sequence: np.random.SeedSequence,
    T_world_cam_given: np.ndarray | None = None,
) -> MultiViewSample:
    """Build the sample of one view list of a scene (see the module docstring for the frames).

    Args:
        scene: the scene, e.g. from ``load_scene`` or ``read_bop_scene_as_multiview``.
        view_list: distinct view indices of ``scene``; the first one defines the reference frame.
        keypoints: ``obj_id -> (9, 3)`` model keypoints (object frame, metres, centre last) of the
            object set, which holds every object of the scene (``keypoints_by_obj_id``).
        cfg: point budget, depth cut, augmentation (applied when set), the classes of the labels.
        seed_sequence: the sample's random stream (``sample_seed_sequence``).
        T_world_cam_given: ``(V, 4, 4)`` camera poses GIVEN to the model for the listed views,
            in list order (``mv6d.data.camera_noise.given_camera_poses``); the points are fused
            with them. None: the true poses.

    Returns:
        The sample. Objects that no point of the sample sees get ``visible = False`` and no
        point with their label; nothing is NaN.
    """
    where = f"scene {scene.scene_id}"
    views = _check_view_list(view_list, scene.num_views, where)
    idx = list(views)
    missing = [int(o) for o in scene.obj_ids if int(o) not in keypoints]
    if missing:
        raise ValueError(f"{where}: keypoints lack obj_ids {missing} of the scene")
    labels_of_objects = np.array([label_of_obj_id(o, cfg.class_obj_ids) for o in scene.obj_ids], dtype=np.int64)

    fuse_stream, _, augment_stream = seed_sequence.spawn(len(STREAMS))  # the noise is the caller's
    T_true = scene.T_world_cam[idx]
    T_given = T_true if T_world_cam_given is None else validate_transform(T_world_cam_given, f"{where}: T_world_cam_given")
    if T_given.shape != (len(idx), 4, 4):
        raise ValueError(f"{where}: T_world_cam_given must have shape ({len(idx)}, 4, 4), got {T_given.shape}")

    if cfg.augment is not None:
        augment_rng = np.random.default_rng(augment_stream)
        rgb = np.stack([augment_rgb(scene.rgb[c], augment_rng, cfg.augment) for c in idx])
    else:
        rgb = scene.rgb[idx]

    depth_views = [
        DepthView(depth=scene.depth_m[c], intrinsics=scene.intrinsics, T_world_cam=T_given[i], rgb=rgb[i])
        for i, c in enumerate(idx)
    ]
    try:
        cloud = fuse_views(
            depth_views,
            points_per_view=cfg.points_per_view,
            seed=int(fuse_stream.generate_state(1)[0]),
            max_depth_m=cfg.max_depth_m,
            with_normals=True,
        )
    except ValueError as exc:
        raise ValueError(f"{where}, view list {views}: {exc}") from exc
    points = cloud.points
    u, v = cloud.pixel_uv[:, 0], cloud.pixel_uv[:, 1]

    # Which object's visible mask covers each point's pixel (_first_object).
    K = len(scene.obj_ids)
    instance = np.full(len(points), -1, dtype=np.int64)
    if K:
        # Gathered straight from the scene's masks: no copy of the (V, K, H, W) mask stack.
        instance = _first_object(scene.masks_visib[np.asarray(idx)[cloud.view_index], :, v, u])  # (N, K) hits
    fg = instance >= 0
    labels = np.zeros(len(points), dtype=np.int64)
    labels[fg] = labels_of_objects[instance[fg]]

    # Ground truth in the TRUE frame of the first camera (module docstring).
    T_ref_world = invert_transform(T_true[0])
    T_ref_obj = compose(T_ref_world, scene.T_world_obj) if K else np.zeros((0, 4, 4))
    model_kp = np.zeros((K, NUM_KEYPOINTS + 1, 3))
    for k, obj_id in enumerate(scene.obj_ids):
        model_kp[k] = keypoints[int(obj_id)]
    kp_ref = transform_points(T_ref_obj, model_kp)  # (K, 9, 3)
    offsets = np.zeros((len(points), NUM_KEYPOINTS + 1, 3), dtype=np.float32)
    offsets[fg] = (kp_ref[instance[fg]] - points[fg, None, :].astype(np.float64)).astype(np.float32)
    visible = np.bincount(instance[fg], minlength=K) > 0

    colour_points = colour_rgb = None
    if cfg.colour_points_per_view:
        colour = fuse_views(
            depth_views,
            points_per_view=cfg.colour_points_per_view,
            seed=int(fuse_stream.generate_state(2)[1]),  # word 0 seeds the network's points
            max_depth_m=cfg.max_depth_m,
            with_normals=False,
        )
        colour_points = torch.from_numpy(colour.points)
        colour_rgb = torch.from_numpy(colour.rgb).float().div_(255.0)

    images = _images_tensor(rgb)
    label_images = None
    if cfg.label_image_stride:
        label_images = torch.from_numpy(
            _label_images(scene, idx, labels_of_objects, cfg.label_image_stride)
        )
    return MultiViewSample(
        points=torch.from_numpy(points),
        rgb_points=torch.from_numpy(cloud.rgb).float().div_(255.0),
        normals=torch.from_numpy(cloud.normals),
        view_index=torch.from_numpy(cloud.view_index),
        pixel_uv=torch.from_numpy(cloud.pixel_uv.astype(np.int64)),
        images=images,
        labels=torch.from_numpy(labels),
        instance=torch.from_numpy(instance),
        centre_offsets=torch.from_numpy(np.ascontiguousarray(offsets[:, NUM_KEYPOINTS])),
        keypoint_offsets=torch.from_numpy(np.ascontiguousarray(offsets[:, :NUM_KEYPOINTS])),
        T_ref_obj=torch.from_numpy(T_ref_obj.astype(np.float32)),
        obj_ids=torch.from_numpy(np.asarray(scene.obj_ids, dtype=np.int64).copy()),
        visible=torch.from_numpy(visible),
        T_ref_cam=torch.from_numpy(cloud.T_ref_cam.astype(np.float32)),
        T_ref_cam_true=torch.from_numpy(compose(T_ref_world, T_true).astype(np.float32)),
        scene_id=int(scene.scene_id),
        view_list=views,
        label_images=label_images,
        colour_points=colour_points,
        colour_rgb=colour_rgb,
    )


def _label_images(scene: SceneRecord, idx: list[int], labels_of_objects: np.ndarray, stride: int) -> np.ndarray:
    """``(V, H // stride, W // stride)`` int64 label at the centre pixel of each block of the
    listed views, by the points' rule (:func:`_first_object`)."""
    H, W = scene.depth_m.shape[1:3]
    h, w = H // stride, W // stride
    if h < 1 or w < 1:
        raise ValueError(f"LoaderConfig.label_image_stride {stride} exceeds the {W}x{H} images")
    rows = stride // 2 + stride * np.arange(h)
    cols = stride // 2 + stride * np.arange(w)
    out = np.zeros((len(idx), h, w), dtype=np.int64)
    if len(labels_of_objects):
        K = len(labels_of_objects)
        hits = scene.masks_visib[np.ix_(np.asarray(idx), np.arange(K), rows, cols)]  # (V, K, h, w)
        instance = _first_object(hits.transpose(0, 2, 3, 1))
        out[instance >= 0] = labels_of_objects[instance[instance >= 0]]
    return out


def _first_object(hits: np.ndarray) -> np.ndarray:
    """``(...)`` int64 index of the object whose visible mask is hit, from ``(..., K)`` bool hits;
    -1 where none is. Visible masks are disjoint; where a data set's are not, the first object of
    the scene's list wins."""
    return np.where(hits.any(axis=-1), np.argmax(hits, axis=-1), -1).astype(np.int64)


def _normalise_view_lists(
    view_lists: Mapping[int, Sequence[Sequence[int]]] | Sequence[Sequence[int]],
) -> dict[int, list[tuple[int, ...]]]:
    """``{view count: [view list, ...]}`` from either form, checked for structure."""
    if isinstance(view_lists, Mapping):
        grouped: dict[int, list[tuple[int, ...]]] = {}
        for count, lists in view_lists.items():
            lists = [tuple(int(c) for c in vl) for vl in lists]
            wrong = [vl for vl in lists if len(vl) != count]
            if wrong:
                raise ValueError(f"view_lists[{count}] must hold lists of {count} views, got {wrong[:3]}")
            grouped[int(count)] = lists
    else:
        grouped = {}
        for vl in view_lists:
            vl = tuple(int(c) for c in vl)
            grouped.setdefault(len(vl), []).append(vl)
    flat = [vl for lists in grouped.values() for vl in lists]
    if not flat:
        raise ValueError("view_lists must hold at least one view list")
    bad = [vl for vl in flat if not vl or len(set(vl)) != len(vl) or min(vl) < 0]
    if bad:
        raise ValueError(
            f"view_lists must hold non-empty lists of distinct camera indices >= 0, got {bad[:3]}"
        )
    return {count: grouped[count] for count in sorted(grouped) if grouped[count]}


class MultiViewDataset(torch.utils.data.Dataset):
    """``(scene_id, view_list)`` items of one split of an MV-YCB dataset.

    Items are ordered by view count, then scene id, then view list, and
    :attr:`item_view_counts` gives each item's view count (for ``ViewCountBatchSampler``).
    Each ``__getitem__`` reads the scene from disk (``load_scene``) and builds its sample with
    :func:`build_sample`. Only the model keypoints are kept, so the dataset pickles cheaply into
    ``DataLoader`` workers.

    Epochs: call :meth:`set_epoch` before each epoch for new random draws. Workers get a copy of
    the dataset when they start, so use ``persistent_workers=False`` (the default) for the new
    epoch to reach them.
    """

    def __init__(
        self,
        root: Path | str | DatasetLayout,
        split: Literal["train", "test"],
        models: Sequence[ObjectModel] | Mapping[int, np.ndarray],
        view_lists: Mapping[int, Sequence[Sequence[int]]] | Sequence[Sequence[int]],
        cfg: LoaderConfig = LoaderConfig(),
        scene_ids: Sequence[int] | None = None,
        cameras: CameraSource = "true",
        camera_noise: CameraPoseNoise = CameraPoseNoise(),
        redraw_partners: bool = False,
    ) -> None:
        """Index a split.

        Args:
            root: a dataset root of any layout (``mv6d.data.layouts.open_dataset``), or the
                opened dataset.
            split: ``"train"`` or ``"test"``.
            models: object models or ``obj_id -> (9, 3)`` keypoints (``keypoints_by_obj_id``).
            view_lists: ``{view count: [view list, ...]}`` (``training_view_lists``) or a plain
                list of view lists; every scene is paired with every list.
            cfg: sample construction; ``cfg.augment`` must be None for the test split.
            scene_ids: scenes to use (all of the split's, from ``split.json``, if None); each
                must belong to ``split``.
            cameras: camera poses given to the model, ``"true"`` or the scenes' ``"nominal"`` ones.
            camera_noise: noise on the given poses, drawn anew every epoch.
            redraw_partners: keep each view list's first (reference) camera and draw its other
                cameras anew every epoch, among all the scene's cameras (many-camera layouts
                such as bop-pbr, where every combination would be far too many items).
        """
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        if not isinstance(cfg, LoaderConfig):
            raise ValueError(f"cfg must be a LoaderConfig, got {type(cfg).__name__}")
        if split == "test" and cfg.augment is not None:
            raise ValueError("cfg.augment must be None for the test split: augmentation is for training only")
        self.layout = open_dataset(root)
        self.root = self.layout.root
        self.redraw_partners = bool(redraw_partners)
        self.split = split
        self.cfg = cfg
        if cameras not in ("true", "nominal"):
            raise ValueError(f"cameras must be 'true' or 'nominal', got {cameras!r}")
        if not isinstance(camera_noise, CameraPoseNoise):
            raise ValueError(f"camera_noise must be a CameraPoseNoise, got {type(camera_noise).__name__}")
        self.cameras = cameras
        self.camera_noise = camera_noise
        self.keypoints = keypoints_by_obj_id(models)
        self.view_lists = _normalise_view_lists(view_lists)
        known = self.layout.scene_ids(split)
        ids = known if scene_ids is None else [int(s) for s in scene_ids]
        absent = sorted(set(ids) - set(known))
        if absent:
            others = set(self.layout.scene_ids("all"))
            wrong = [s for s in absent if s in others]
            if wrong:
                raise ValueError(f"scene_ids {wrong[:5]} belong to the other split, not {split!r}")
            raise ValueError(f"scene_ids {absent[:5]} are not scenes of {self.root} ({self.layout.describe()})")
        self.scene_ids = ids
        self.items: list[tuple[int, tuple[int, ...]]] = [
            (s, vl) for count in self.view_lists for s in ids for vl in self.view_lists[count]
        ]
        self.epoch = 0

    @property
    def item_view_counts(self) -> list[int]:
        """View count of each item, in item order."""
        return [len(vl) for _, vl in self.items]

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch that seeds the random draws of every item."""
        if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
            raise ValueError(f"epoch must be an int >= 0, got {epoch!r}")
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> MultiViewSample:
        if not -len(self.items) <= index < len(self.items):
            raise IndexError(f"index {index} out of range for {len(self.items)} items")
        scene_id, view_list = self.items[index]
        num_cameras = self.layout.num_views(scene_id)
        _check_view_list(view_list, num_cameras, f"scene {scene_id}")
        seeds = sample_seed_sequence(self.cfg.seed, self.epoch, scene_id, view_list)
        if self.redraw_partners and len(view_list) > 1:
            rng = np.random.default_rng(np.random.SeedSequence([self.cfg.seed, self.epoch, scene_id, *view_list, 7]))
            others = [c for c in range(num_cameras) if c != view_list[0]]
            view_list = (view_list[0], *sorted(int(c) for c in rng.choice(others, len(view_list) - 1, replace=False)))
        # Read only this sample's views (and no full masks): a 1-view sample of a 4-view scene
        # then costs a quarter of the PNG decoding.
        cameras = sorted(set(view_list))
        scene = self.layout.load(scene_id, views=cameras, with_full_masks=False)
        local = tuple(cameras.index(c) for c in view_list)
        given = apply_camera_noise(
            base_camera_poses(scene, self.cameras)[list(local)], view_list, self.camera_noise, scene_id, self.epoch
        )
        sample = build_sample(scene, local, self.keypoints, self.cfg, seeds, given)
        return dataclasses.replace(sample, view_list=tuple(view_list))


class ConcatMultiViewDataset(torch.utils.data.ConcatDataset):
    """Several :class:`MultiViewDataset` s as one training set (e.g. one rig rendered with two
    texture sets): items in dataset order, with the ``item_view_counts`` and ``set_epoch`` a
    ``ViewCountBatchSampler`` and the trainer use."""

    def __init__(self, datasets: Sequence[MultiViewDataset]) -> None:
        datasets = list(datasets)
        if not datasets or not all(isinstance(d, MultiViewDataset) for d in datasets):
            raise ValueError("datasets must be a non-empty list of MultiViewDataset")
        super().__init__(datasets)

    @property
    def item_view_counts(self) -> list[int]:
        """View count of each item, in item order."""
        return [c for d in self.datasets for c in d.item_view_counts]

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch of every member dataset."""
        for d in self.datasets:
            d.set_epoch(epoch)


def _pad_objects(values: list[torch.Tensor], fill: torch.Tensor) -> torch.Tensor:
    """Stack ``(K_b, ...)`` tensors into ``(B, K_max, ...)``, padding with ``fill`` (shape ``...``)."""
    k_max = max(v.shape[0] for v in values)
    out = fill.expand(len(values), k_max, *fill.shape).clone()
    for b, v in enumerate(values):
        out[b, : v.shape[0]] = v
    return out


def collate_multiview(samples: Sequence[MultiViewSample]) -> MultiViewBatch:
    """Stack samples of one view count and one point count into a ``MultiViewBatch``.

    Raises:
        ValueError: the samples differ in view count, point count or image size.
    """
    if not samples:
        raise ValueError("samples must hold at least one MultiViewSample, got none")
    first = samples[0]
    for name, key in (
        ("view count", lambda s: s.num_views),
        ("number of points", lambda s: s.points.shape[0]),
        ("image size", lambda s: tuple(s.images.shape[2:])),
    ):
        values = sorted({key(s) for s in samples})
        if len(values) > 1:
            raise ValueError(f"samples must share one {name} to be stacked, got {values}")
    stacked = {
        name: torch.stack([getattr(s, name) for s in samples])
        for name in (
            "points", "rgb_points", "normals", "view_index", "pixel_uv", "images", "labels",
            "instance", "centre_offsets", "keypoint_offsets", "T_ref_cam", "T_ref_cam_true",
        )
    }  # fmt: skip
    optional = {}
    for name in ("label_images", "colour_points", "colour_rgb"):
        present = sorted({getattr(s, name) is not None for s in samples})
        if len(present) > 1:
            raise ValueError(f"samples must all carry {name} or none, got a mix")
        optional[name] = torch.stack([getattr(s, name) for s in samples]) if present[0] else None
    if optional["colour_points"] is not None and len({s.colour_points.shape[0] for s in samples}) > 1:
        raise ValueError("samples must share one colour cloud size to be stacked")
    return MultiViewBatch(
        **stacked,
        **optional,
        T_ref_obj=_pad_objects([s.T_ref_obj for s in samples], torch.eye(4, dtype=first.T_ref_obj.dtype)),
        obj_ids=_pad_objects([s.obj_ids for s in samples], torch.zeros((), dtype=torch.int64)),
        visible=_pad_objects([s.visible for s in samples], torch.zeros((), dtype=torch.bool)),
        scene_ids=[s.scene_id for s in samples],
        view_lists=[s.view_list for s in samples],
    )
