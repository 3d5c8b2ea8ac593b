"""The workbench's state: one frozen value that says what to run and how to show it.

Every GUI control changes a :class:`WorkbenchState` through an action (``workbench.actions``);
the app runs the pipeline for the latest state's :meth:`~WorkbenchState.run_inputs` and draws
the result with the latest state's display options. A state holds no GUI handle and no
result, so it can be compared (a control that echoes the state it shows changes nothing),
stored with the result it produced, and built in a test without a server.

Units: metres and radians (the GUI shows mm and degrees); poses are ``(4, 4)`` ``T_world_cam``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mv6d.data.camera_noise import CameraPoseNoise
from mv6d.data.format import SceneRecord
from mv6d.geometry.se3 import validate_transform
from mv6d.pose.voting import InferenceConfig

__all__ = [
    "ALL_OBJECTS",
    "GT_STYLES",
    "LAYERS",
    "NOISE_ALL",
    "NOISE_NOT_REF",
    "Frame",
    "RunInputs",
    "WorkbenchState",
]

ALL_OBJECTS = "(all objects)"
"""Object choice that shows the votes and clusters of every found object."""

GT_STYLES: tuple[str, ...] = ("wireframe", "translucent")
"""Ways to draw the ground-truth meshes."""

LAYERS: tuple[tuple[str, str], ...] = (
    ("/cameras", "cameras"),
    ("/clouds/raw", "raw view clouds"),
    ("/clouds/fused", "fused cloud"),
    ("/votes", "votes"),
    ("/clusters", "clusters / keypoints"),
    ("/meshes/pred", "predicted meshes"),
    ("/meshes/gt", "GT meshes"),
    ("/labels", "labels"),
)
"""``(scene path, label)`` of each layer that can be hidden."""

NOISE_ALL = "all chosen views"
NOISE_NOT_REF = "all but the reference"
"""Where the camera-pose noise applies besides one camera index: every chosen view, or all but the first."""


@dataclass(frozen=True, eq=False)
class Frame:
    """A frame handed to the workbench directly (a live frame), not loaded by scene id.

    Compared by identity: every frame handed over is a new one, even with equal images.
    """

    record: SceneRecord = field(repr=False)
    label: str
    """What the frame is, e.g. "live step 3 of scene 42"."""


Pose = tuple[float, ...]
"""A ``(4, 4)`` pose as 16 floats, row-major (hashable and comparable, unlike an array)."""


def pose_tuple(T: Any, what: str = "pose") -> Pose:
    """``(4, 4)`` rigid transform -> :data:`Pose` (ValueError if it is not one)."""
    return tuple(float(x) for x in validate_transform(np.asarray(T, dtype=np.float64), what).reshape(-1))


@dataclass(frozen=True)
class RunInputs:
    """What a pipeline run depends on: runs with equal inputs give the same result."""

    dataset: str
    scene_id: int
    frame: Frame | None
    views: tuple[int, ...]
    noise: CameraPoseNoise
    """With its ``views`` resolved (see :meth:`WorkbenchState.given_noise`)."""
    manual_poses: tuple[tuple[int, Pose], ...]
    refine_steps: int | None
    colour_twins: bool | None = None


@dataclass(frozen=True)
class WorkbenchState:
    """Everything the workbench shows: what to run on, how, and the display options."""

    dataset: str
    """Name of the scene source the navigation is on."""
    scene_id: int
    frame: Frame | None = None
    """A live frame shown instead of scene ``scene_id`` of ``dataset`` (its scene id is ``scene_id``)."""
    views: tuple[int, ...] = ()
    """Chosen scene cameras, first = reference; empty: every camera of the scene."""
    views_of: int | None = None
    """Camera count of the scene ``views`` were chosen on: a scene with another count gets all
    its views. None: chosen for the next scene (kept where they exist there)."""
    noise: CameraPoseNoise = CameraPoseNoise()
    """Sigmas and seed of the camera-pose noise (its ``views`` unused: see ``noise_on``)."""
    noise_on: str | int = NOISE_ALL
    """Where the noise applies: :data:`NOISE_ALL`, :data:`NOISE_NOT_REF` or one camera index."""
    manual_poses: tuple[tuple[int, Pose], ...] = ()
    """``(camera, world pose)`` by ascending camera: poses dragged by hand that replace those
    cameras' unperturbed given poses (the noise applies on top)."""
    refine_steps: int | None = None
    """Steps of the object refiner; None: the pipeline's ``InferenceConfig`` (no refiner)."""
    colour_twins: bool | None = None
    """Whether near-symmetric twins are told apart by colour (``InferenceConfig.colour_twins``);
    None: the pipeline's setting."""
    colour_mode: str = "predicted class"
    """Colour mode of the fused cloud (``workbench.layers.COLOUR_MODES``)."""
    selected_object: str = ALL_OBJECTS
    """Object whose votes and clusters are drawn (a model name), or :data:`ALL_OBJECTS`."""
    gt_style: str = "wireframe"
    """One of :data:`GT_STYLES`."""
    hidden_layers: frozenset[str] = frozenset({"/clouds/raw"})
    """Paths of :data:`LAYERS` not drawn (the raw clouds hide the fused one: off until asked for)."""
    drag_view: int | None = None
    """Camera whose given pose the gizmo drags; None: no gizmo."""

    def given_noise(self) -> CameraPoseNoise:
        """The noise with the cameras it applies to (``views``) resolved from ``noise_on``."""
        if self.noise_on == NOISE_ALL:
            views: tuple[int, ...] | None = None
        elif self.noise_on == NOISE_NOT_REF:
            views = self.views[1:]
        else:
            views = (int(self.noise_on),)
        return dataclasses.replace(self.noise, views=views)

    def manual_pose(self, view: int) -> np.ndarray | None:
        """``(4, 4)`` pose dragged by hand for camera ``view``, or None."""
        for camera, pose in self.manual_poses:
            if camera == view:
                return np.array(pose, dtype=np.float64).reshape(4, 4)
        return None

    def pose_overrides(self) -> dict[int, np.ndarray]:
        """``camera -> (4, 4)`` world pose of every camera dragged by hand."""
        return {camera: np.array(pose, dtype=np.float64).reshape(4, 4) for camera, pose in self.manual_poses}

    def inference_cfg(self, base: InferenceConfig) -> InferenceConfig:
        """``base`` with this state's inference settings."""
        changes = {}
        if self.refine_steps is not None:
            changes["object_refine_steps"] = self.refine_steps
        if self.colour_twins is not None:
            changes["colour_twins"] = self.colour_twins
        return dataclasses.replace(base, **changes) if changes else base

    def run_inputs(self) -> RunInputs:
        """The part of the state a run depends on (display options left out)."""
        return RunInputs(
            self.dataset, self.scene_id, self.frame, self.views, self.given_noise(), self.manual_poses, self.refine_steps,
            self.colour_twins,
        )

    def same_target(self, other: WorkbenchState) -> bool:
        """True when both show the same scene (dataset and id, or the same live frame)."""
        return (self.dataset, self.scene_id, self.frame) == (other.dataset, other.scene_id, other.frame)
