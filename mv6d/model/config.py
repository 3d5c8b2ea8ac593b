"""Configuration of the MV6D network: every width, radius and sampling rule is a field.

Two presets live in :data:`MODEL_PRESETS`: ``"paper"`` (the numbers of the MV6D paper,
Duffhauss et al., IROS 2022, and of the PVN3D / FFB6D reference code: 12,288 points per view,
PointNet++ MSG, PSPNet on a dilated ResNet-34 with 128 channels per pixel, DenseFusion giving
1792 channels into heads 1024-512-128) and ``"cpu"`` (narrow and small enough to train on two CPU cores).

Point budget. The number of points ``N`` of a sample grows with its view count ``V``
(``N = V * points_per_view`` from the loader). Every PointNet++ level keeps a FRACTION of its
input points as centroids (:attr:`SetAbstractionConfig.npoint_fraction`), so a 1-view and a
4-view sample are encoded at the same density and one model serves any ``V``.
``points_per_view`` is not used by the network itself: it tells the data loader how many
points to draw per view (the radii are tuned for that density).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "SetAbstractionConfig",
    "ObjectNetConfig",
    "ADD_ON_FIELDS",
    "TRAINING_AID_FIELDS",
    "INFERENCE_FIELDS",
    "ModelConfig",
    "MODEL_PRESETS",
    "model_config",
    "model_config_from_dict",
]


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


@dataclass(frozen=True)
class SetAbstractionConfig:
    """One PointNet++ set-abstraction level with multi-scale grouping (one ball per scale)."""

    npoint_fraction: float
    """Centroids kept, as a fraction of this level's INPUT points (at least 1 centroid)."""
    radii_m: tuple[float, ...]
    """Ball radius of each scale, metres."""
    nsamples: tuple[int, ...]
    """Neighbours grouped per centroid at each scale."""
    mlps: tuple[tuple[int, ...], ...]
    """Shared-MLP widths of each scale (input width excluded); the level outputs the sum of
    the scales' last widths."""

    def __post_init__(self) -> None:
        if not (isinstance(self.npoint_fraction, (int, float)) and 0 < self.npoint_fraction <= 1):
            raise ValueError(
                f"SetAbstractionConfig.npoint_fraction must be in (0, 1], got {self.npoint_fraction!r}"
            )
        n = len(self.radii_m)
        if n == 0 or len(self.nsamples) != n or len(self.mlps) != n:
            raise ValueError(
                "SetAbstractionConfig.radii_m, nsamples and mlps must be non-empty with one entry per "
                f"scale, got {len(self.radii_m)}, {len(self.nsamples)} and {len(self.mlps)} entries"
            )
        if not all(isinstance(r, (int, float)) and r > 0 for r in self.radii_m):
            raise ValueError(f"SetAbstractionConfig.radii_m must be > 0, got {self.radii_m}")
        if not all(_positive_int(k) for k in self.nsamples):
            raise ValueError(f"SetAbstractionConfig.nsamples must be ints >= 1, got {self.nsamples}")
        if not all(len(m) > 0 and all(_positive_int(w) for w in m) for m in self.mlps):
            raise ValueError(
                f"SetAbstractionConfig.mlps must be non-empty tuples of ints >= 1, got {self.mlps}"
            )

    @property
    def out_channels(self) -> int:
        """Feature channels this level outputs per centroid."""
        return sum(m[-1] for m in self.mlps)


@dataclass(frozen=True)
class ObjectNetConfig:
    """Widths of the object keypoint network and the size of its crops."""

    num_points: int = 128
    """Points per crop (drawn with replacement where an object has fewer)."""
    point_widths: tuple[int, ...] = (64, 128)
    """First layers of the shared MLP per point."""
    global_widths: tuple[int, ...] = (512,)
    """Last layers of the shared MLP per point; its max over the crop is the object feature."""
    head_widths: tuple[int, ...] = (512, 256)
    """MLP on [object feature, class one-hot] before the 9 keypoints."""
    num_classes: int = 11
    """Object classes (the one-hot's length)."""
    num_keypoints: int = 8
    """Keypoints besides the centre (the network predicts ``num_keypoints + 1`` points)."""

    def __post_init__(self) -> None:
        for name in ("num_points", "num_classes", "num_keypoints"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ObjectNetConfig.{name} must be an int >= 1, got {value!r}")
        for name in ("point_widths", "global_widths", "head_widths"):
            value = getattr(self, name)
            if not value or not all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in value):
                raise ValueError(f"ObjectNetConfig.{name} must be a non-empty tuple of ints >= 1, got {value!r}")


ADD_ON_FIELDS: tuple[str, ...] = ("object_net", "object_refiner")
"""Fields of :class:`ModelConfig` (and weight prefixes of :class:`MV6DNet`) of the object-level
networks, trained apart from the point-wise network (``mv6d train-objects``)."""

TRAINING_AID_FIELDS: tuple[str, ...] = ("image_seg_head",)
"""Fields of :class:`ModelConfig` of parts that only training reads (inference ignores them),
so a preset's network with or without them is still that preset's network."""

INFERENCE_FIELDS: tuple[str, ...] = ("inference_points_per_view",)
"""Fields of :class:`ModelConfig` that set how a checkpoint is run, not the network: comparisons
of a checkpoint with its preset (``--init-from``, ``--resume``) ignore them."""


@dataclass(frozen=True)
class ModelConfig:
    """The MV6D network: PointNet++ (geometry), PSPNet (RGB), DenseFusion, three point-wise heads.

    Defaults are the paper's (``MODEL_PRESETS["paper"]``).
    """

    num_classes: int = 12
    """Segmentation classes, background (label 0) included: background + 11 objects."""
    class_obj_ids: tuple[int, ...] | None = None
    """The obj_id of each object class, ascending (label ``c`` is ``class_obj_ids[c - 1]``;
    ``num_classes - 1`` of them); None: obj_id ``c`` for label ``c`` (the MV-YCB ids 1..11). A
    list equal to that default is stored as None, so both spellings are one config."""
    num_keypoints: int = 8
    """Keypoints per object predicted as offsets (the centre has its own head)."""
    points_per_view: int = 12288
    """Points the data loader should draw per view (not used by the network, which takes any
    number of points; the radii below are tuned for this density)."""
    inference_points_per_view: int | None = None
    """Points per view drawn at inference (``mv6d eval``, ``launch.py``, the workbench) when the
    caller gives none; None: ``points_per_view``. A setting stored with the checkpoint
    (``scripts/set_inference_points.py``): e.g. 2,048 for a ``cpu`` network trained on 1,024."""
    image_scale: float = 1.0
    """Images are resized by this factor before the CNN; ``pixel_uv`` (full resolution) is
    scaled to the feature map accordingly."""

    # --- PointNet++ (multi-scale grouping) on xyz with RGB + normal as point features ---
    sampling: Literal["fps", "random"] = "fps"
    """Centroid sampling of the set-abstraction levels: farthest point sampling, or uniform
    random sampling (cheaper; seeded per forward pass in eval mode, so inference stays
    deterministic)."""
    normalize_xyz: bool = False
    """Divide each group's centroid-relative coordinates by the ball radius (values in -1..1)
    before the shared MLP. Off in the original PointNet++ and in both presets (metres go in as they
    are). Tried for the CPU preset, where few-centimetre offsets sit next to unit-scale RGB/normal
    features: fitting 80 fixed samples it lowered the keypoint loss a little (35.8 vs 39.4 mm after
    400 steps), but full training followed the same curve as without it."""
    sa_levels: tuple[SetAbstractionConfig, ...] = (
        SetAbstractionConfig(1 / 6, (0.0175, 0.025), (16, 32), ((16, 16, 32), (32, 32, 64))),
        SetAbstractionConfig(1 / 2, (0.025, 0.05), (16, 32), ((64, 64, 128), (64, 96, 128))),
        SetAbstractionConfig(1 / 2, (0.05, 0.1), (16, 32), ((128, 196, 256), (128, 196, 256))),
        SetAbstractionConfig(1 / 4, (0.1, 0.2), (16, 32), ((256, 256, 512), (256, 384, 512))),
    )
    """Set-abstraction levels from fine to coarse. For one view of 12,288 points these are
    PVN3D's 2048, 1024, 512, 128 centroids; as fractions, three views get three times as many
    (the density stays that of one view)."""
    fp_mlps: tuple[tuple[int, ...], ...] = ((128, 128), (256, 256), (512, 512), (512, 512))
    """Feature-propagation MLP widths; ``fp_mlps[i]`` brings features back to level ``i``
    (level 0: the input points, so ``fp_mlps[0][-1]`` is the geometry feature width). One per
    set-abstraction level; they run from the coarsest to the finest."""

    # --- PSPNet on a ResNet backbone, weights shared by all views ---
    resnet_depth: Literal[18, 34] = 34
    """BasicBlock ResNet depth: 18 (2-2-2-2 blocks) or 34 (3-4-6-3)."""
    resnet_widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    """Channels of the four ResNet stages (the stem has ``resnet_widths[0]``)."""
    resnet_dilated: bool = True
    """Dilate stages 3 and 4 instead of striding them (output stride 8, as PSPNet); False keeps
    output stride 32."""
    psp_pool_sizes: tuple[int, ...] = (1, 2, 3, 6)
    """Output sizes of the pyramid pooling branches."""
    psp_branch_width: int = 512
    """Channels of each pyramid pooling branch."""
    psp_bottleneck_width: int = 1024
    """Channels after fusing the pyramid with the backbone features."""
    psp_up_widths: tuple[int, ...] = (256, 64, 64)
    """Channels of the x2 upsampling stages (one stage per entry)."""
    psp_dropout: tuple[float, float] = (0.3, 0.15)
    """Dropout probability after the pyramid, and after each upsampling stage."""
    rgb_feature_width: int = 128
    """Per-pixel RGB feature channels out of the PSPNet."""

    # --- DenseFusion ---
    fusion_point_width: int = 256
    """Each of the RGB and geometry point features is mapped to this width."""
    fusion_global_widths: tuple[int, ...] = (512, 1024)
    """MLP before the average pooling that builds the global feature."""

    # --- Heads (shared MLPs: conv1d + BN + ReLU, then a linear conv1d) ---
    head_widths: tuple[int, ...] = (1024, 512, 128)
    """Hidden widths of each of the segmentation, centre-offset and keypoint-offset heads."""

    # --- Training aid ---
    image_seg_head: bool = False
    """A 1 x 1 convolution on the PSPNet maps giving per-pixel class logits, trained by the
    auxiliary image-segmentation loss (``LossConfig.image_seg_weight``; PSPNet's own auxiliary
    loss idea): ~4,800 labelled pixels per view supervise the CNN instead of the points'
    ~1,000. Inference does not read it. Off in both presets; ``mv6d train`` switches it on with
    a non-zero ``--image-seg-weight``."""

    # --- Optional object-level keypoint network (mv6d.model.object_keypoints) ---
    object_net: ObjectNetConfig | None = None
    """When set, the network carries an object keypoint network that replaces the point-wise
    keypoint votes at inference (trained apart by ``mv6d train-objects``); None in both presets."""
    object_refiner: ObjectNetConfig | None = None
    """When set (with ``object_net``), a second object network refines each object's keypoints:
    it reads the crop in the frame of the pose fitted to the current keypoints and regresses them
    there (``mv6d train-objects --refiner``); None in both presets."""

    def __post_init__(self) -> None:
        for name in (
            "num_classes",
            "num_keypoints",
            "points_per_view",
            "psp_branch_width",
            "psp_bottleneck_width",
            "rgb_feature_width",
            "fusion_point_width",
        ):
            if not _positive_int(getattr(self, name)):
                raise ValueError(f"ModelConfig.{name} must be an int >= 1, got {getattr(self, name)!r}")
        if self.inference_points_per_view is not None and not _positive_int(self.inference_points_per_view):
            raise ValueError(
                f"ModelConfig.inference_points_per_view must be an int >= 1 or None, got {self.inference_points_per_view!r}"
            )
        if self.num_classes < 2:
            raise ValueError(
                f"ModelConfig.num_classes must be >= 2 (background + objects), got {self.num_classes}"
            )
        ids = self.class_obj_ids
        if ids is not None:
            if not (
                isinstance(ids, tuple) and all(_positive_int(i) for i in ids) and list(ids) == sorted(set(ids))
            ) or len(ids) != self.num_classes - 1:
                raise ValueError(
                    f"ModelConfig.class_obj_ids must be None or {self.num_classes - 1} ascending obj_ids >= 1 "
                    f"(num_classes - 1), got {ids!r}"
                )
            if ids == tuple(range(1, self.num_classes)):
                object.__setattr__(self, "class_obj_ids", None)
        if not (isinstance(self.image_scale, (int, float)) and 0 < self.image_scale <= 1):
            raise ValueError(f"ModelConfig.image_scale must be in (0, 1], got {self.image_scale!r}")
        if self.sampling not in ("fps", "random"):
            raise ValueError(f"ModelConfig.sampling must be 'fps' or 'random', got {self.sampling!r}")
        for name in ("normalize_xyz", "image_seg_head"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if not self.sa_levels or not all(isinstance(s, SetAbstractionConfig) for s in self.sa_levels):
            raise ValueError("ModelConfig.sa_levels must be a non-empty tuple of SetAbstractionConfig")
        if len(self.fp_mlps) != len(self.sa_levels):
            raise ValueError(
                f"ModelConfig.fp_mlps must have one entry per set-abstraction level "
                f"({len(self.sa_levels)}), got {len(self.fp_mlps)}"
            )
        if not all(len(m) > 0 and all(_positive_int(w) for w in m) for m in self.fp_mlps):
            raise ValueError(
                f"ModelConfig.fp_mlps must hold non-empty tuples of ints >= 1, got {self.fp_mlps}"
            )
        if self.resnet_depth not in (18, 34):
            raise ValueError(f"ModelConfig.resnet_depth must be 18 or 34, got {self.resnet_depth!r}")
        for name in (
            "resnet_widths",
            "psp_pool_sizes",
            "psp_up_widths",
            "fusion_global_widths",
            "head_widths",
        ):
            value = getattr(self, name)
            if len(value) == 0 or not all(_positive_int(w) for w in value):
                raise ValueError(f"ModelConfig.{name} must be a non-empty tuple of ints >= 1, got {value!r}")
        if len(self.resnet_widths) != 4:
            raise ValueError(f"ModelConfig.resnet_widths must have 4 entries, got {self.resnet_widths!r}")
        for name in ADD_ON_FIELDS:
            value = getattr(self, name)
            if value is not None and not isinstance(value, ObjectNetConfig):
                raise ValueError(f"ModelConfig.{name} must be an ObjectNetConfig or None, got {value!r}")
        if self.object_refiner is not None and self.object_net is None:
            raise ValueError("ModelConfig.object_refiner needs an object_net to refine")
        if len(self.psp_dropout) != 2 or not all(0 <= p < 1 for p in self.psp_dropout):
            raise ValueError(
                f"ModelConfig.psp_dropout must be two probabilities in [0, 1), got {self.psp_dropout!r}"
            )

    @property
    def geometry_feature_width(self) -> int:
        """Channels of the PointNet++ per-point features."""
        return self.fp_mlps[0][-1]

    @property
    def fused_feature_width(self) -> int:
        """Channels of the DenseFusion output that enters the heads."""
        return (
            self.rgb_feature_width
            + self.geometry_feature_width
            + 2 * self.fusion_point_width
            + self.fusion_global_widths[-1]
        )

    @property
    def inference_points(self) -> int:
        """Points per view at inference: ``inference_points_per_view``, else ``points_per_view``."""
        return self.inference_points_per_view or self.points_per_view

    @property
    def classes(self) -> tuple[int, ...]:
        """The obj_id of each object class (label ``c`` is ``classes[c - 1]``)."""
        return self.class_obj_ids if self.class_obj_ids is not None else tuple(range(1, self.num_classes))

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-able); :func:`model_config_from_dict` inverts it."""
        return dataclasses.asdict(self)


def _as_tuple(value: Any) -> Any:
    """Lists (from JSON) back to tuples, recursively."""
    if isinstance(value, (list, tuple)):
        return tuple(_as_tuple(v) for v in value)
    return value


def model_config_from_dict(values: Mapping[str, Any]) -> ModelConfig:
    """Rebuild a :class:`ModelConfig` from :meth:`ModelConfig.to_dict` output (e.g. a checkpoint).

    Raises:
        ValueError: unknown keys, or values the config rejects.
    """
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(
            f"model config dict has unknown keys {unknown}; expected a subset of {sorted(names)}"
        )
    kwargs = {k: _as_tuple(v) for k, v in values.items() if k not in ("sa_levels", *ADD_ON_FIELDS)}
    for name in ADD_ON_FIELDS:
        part = values.get(name)
        if isinstance(part, Mapping):
            known = {f.name for f in dataclasses.fields(ObjectNetConfig)}
            if set(part) - known:
                raise ValueError(f"{name} has unknown keys {sorted(set(part) - known)}; known: {sorted(known)}")
            part = ObjectNetConfig(**{k: _as_tuple(v) for k, v in part.items()})
        kwargs[name] = part
    if "sa_levels" in values:
        levels = []
        for i, level in enumerate(values["sa_levels"]):
            if isinstance(level, SetAbstractionConfig):
                levels.append(level)
            elif isinstance(level, Mapping):
                levels.append(SetAbstractionConfig(**{k: _as_tuple(v) for k, v in level.items()}))
            else:
                raise ValueError(
                    f"sa_levels[{i}] must be a mapping or SetAbstractionConfig, got {type(level).__name__}"
                )
        kwargs["sa_levels"] = tuple(levels)
    return ModelConfig(**kwargs)


MODEL_PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "cpu": ModelConfig(
        points_per_view=1024,
        image_scale=0.5,
        sampling="fps",
        normalize_xyz=False,
        sa_levels=(
            SetAbstractionConfig(1 / 4, (0.03, 0.06), (8, 16), ((16, 32), (16, 32))),
            SetAbstractionConfig(1 / 4, (0.06, 0.12), (8, 16), ((32, 64), (32, 64))),
            SetAbstractionConfig(1 / 4, (0.15,), (16,), ((64, 128),)),
            SetAbstractionConfig(1 / 4, (0.3,), (16,), ((128, 128),)),
        ),
        fp_mlps=((64, 64), (64, 64), (128, 128), (128, 128)),
        resnet_depth=18,
        resnet_widths=(16, 32, 64, 128),
        resnet_dilated=False,
        psp_branch_width=32,
        psp_bottleneck_width=128,
        psp_up_widths=(64, 32, 32),
        psp_dropout=(0.0, 0.0),
        rgb_feature_width=32,
        fusion_point_width=64,
        fusion_global_widths=(128, 128),
        head_widths=(128, 64),
    ),
}
"""Named configurations: ``"paper"`` (the paper's numbers) and ``"cpu"`` (two-core training).

``"cpu"``: 1,024 points per view (3,072 for three views; the PointNet++ index ops grow with
N x centroids, so N costs quadratically), radii widened to that sparser cloud, 1/4 of the
points kept per level (768, 192, 48, 12 centroids for three views); 320 x 240 images into a
non-dilated ResNet-18 of widths 16-32-64-128 and three x2 stages (output stride 4: 80 x 60
features of 32 channels); DenseFusion 64 per branch and a 128-wide global feature (352 channels
into the heads); heads 128-64. About 1.2 M parameters."""


def model_config(name: str) -> ModelConfig:
    """The preset called ``name`` (see :data:`MODEL_PRESETS`).

    Raises:
        ValueError: ``name`` is not a preset; the message lists the presets.
    """
    try:
        return MODEL_PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown model preset {name!r}; expected one of {sorted(MODEL_PRESETS)}") from None
