"""Actions: ``action(state, input) -> new state`` for every change the workbench's controls make.

Each action checks its input and raises ``ValueError`` with a message fit for a notification;
it never touches the GUI, the pipeline or a file. An action that changes nothing returns an
equal state, which the app ignores: a control that is set to show the state calls its action
with the value the state already has, and nothing happens.

Navigation actions take a *catalog*, ``dataset name -> scene ids (ascending)``, of the scene
sources the app offers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mv6d.data.camera_noise import CameraPoseNoise
from mv6d.data.format import SceneRecord
from workbench.layers import COLOUR_MODES
from workbench.state import (
    ALL_OBJECTS,
    GT_STYLES,
    LAYERS,
    NOISE_ALL,
    NOISE_NOT_REF,
    Frame,
    WorkbenchState,
    pose_tuple,
)

__all__ = [
    "MAX_CAMERA_DISTANCE_M",
    "MAX_REFINE_STEPS",
    "MAX_SEED",
    "MAX_SIGMA_ROT_RAD",
    "MAX_SIGMA_T_M",
    "Catalog",
    "conform",
    "drag_camera",
    "go_to",
    "initial_state",
    "reset_noise",
    "revert_target",
    "select_dataset",
    "select_object",
    "set_camera_noise",
    "set_colour_mode",
    "set_drag_view",
    "set_gt_style",
    "set_layer",
    "set_noise",
    "set_noise_on",
    "set_colour_twins",
    "set_refine_steps",
    "set_view",
    "show_frame",
    "step_scene",
]

Catalog = Mapping[str, Sequence[int]]
"""Dataset name -> its scene ids, ascending."""

MAX_REFINE_STEPS = 8
"""Largest number of object-refiner steps the controls offer."""

MAX_SIGMA_T_M = 0.05
"""Largest translation sigma of the camera-pose noise (the slider's end: 50 mm)."""

MAX_SIGMA_ROT_RAD = math.radians(10.0)
"""Largest rotation sigma of the camera-pose noise (the slider's end: 10 degrees)."""

MAX_SEED = 2**53 - 1
"""Largest noise seed: the largest integer a browser's number box holds exactly."""

MAX_CAMERA_DISTANCE_M = 100.0
"""How far from the world origin a camera may be dragged (the scenes span about a metre)."""


def _int(value: Any, what: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{what} must be an int >= {low}, got {value!r}")
    return int(value)


def _views(views: Sequence[int], what: str = "views") -> tuple[int, ...]:
    try:
        out = tuple(_int(v, what) for v in views)
    except TypeError:
        raise ValueError(f"{what} must be a sequence of camera indices, got {views!r}") from None
    if not out or len(set(out)) != len(out):
        raise ValueError(f"{what} must list one or more distinct camera indices, got {list(out)}")
    return out


def _ids(catalog: Catalog, dataset: str) -> Sequence[int]:
    if dataset not in catalog:
        raise ValueError(f"dataset must be one of {list(catalog)}, got {dataset!r}")
    ids = catalog[dataset]
    if not ids:
        raise ValueError(f"dataset {dataset!r} has no scene ids")
    return ids


def initial_state(
    catalog: Catalog, dataset: str, scene_id: int, views: Sequence[int] | None = None, refine_steps: int | None = None
) -> WorkbenchState:
    """The state the app starts in: scene ``scene_id`` of ``dataset``, ``views`` (None: all)."""
    ids = _ids(catalog, dataset)
    if scene_id not in ids:
        raise ValueError(f"scene_id {scene_id} is not among the {len(ids)} scene ids of {dataset!r}")
    state = WorkbenchState(dataset, int(scene_id), views=() if views is None else _views(views))
    return state if refine_steps is None else set_refine_steps(state, refine_steps)


def go_to(
    state: WorkbenchState,
    catalog: Catalog,
    scene_id: int,
    views: Sequence[int] | None = None,
    object_name: str | None = None,
    dataset: str | None = None,
) -> WorkbenchState:
    """Navigate to scene ``scene_id`` of ``dataset`` (None: the current one).

    ``views`` (first = reference) replaces the view choice (None keeps it where the scene's
    cameras allow); ``object_name`` selects that object. Dragged poses are dropped (they belong
    to the scene they were dragged in); everything else (noise, inference settings, display)
    stays.
    """
    name = state.dataset if dataset is None else dataset
    ids = _ids(catalog, name)
    scene_id = _int(scene_id, "scene_id")
    if scene_id not in ids:
        raise ValueError(f"scene {scene_id} is not available ({len(ids)} scenes in {ids[0]}..{ids[-1]} of {name})")
    new = dataclasses.replace(state, dataset=name, scene_id=scene_id, frame=None, manual_poses=())
    if views is not None:
        new = dataclasses.replace(new, views=_views(views), views_of=None)
    if object_name is not None:
        new = select_object(new, object_name)
    return new


def select_dataset(state: WorkbenchState, catalog: Catalog, dataset: str) -> WorkbenchState:
    """Switch to ``dataset``: the same scene id if it has one, else its first scene."""
    if dataset == state.dataset:
        return state
    ids = _ids(catalog, dataset)
    return go_to(state, catalog, state.scene_id if state.scene_id in ids else ids[0], dataset=dataset)


def step_scene(state: WorkbenchState, catalog: Catalog, step: int) -> WorkbenchState:
    """Go ``step`` positions along the current dataset's scene ids (wrapping around)."""
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
        raise ValueError(f"step must be an int, got {step!r}")
    ids = list(_ids(catalog, state.dataset))
    i = ids.index(state.scene_id) if state.scene_id in ids else 0
    return go_to(state, catalog, ids[(i + int(step)) % len(ids)])


def show_frame(state: WorkbenchState, record: SceneRecord, label: str) -> WorkbenchState:
    """Show a live frame (new images and camera poses; the view choice stays where it fits)."""
    if not isinstance(record, SceneRecord):
        raise ValueError(f"record must be a SceneRecord, got {type(record).__name__}")
    return dataclasses.replace(state, frame=Frame(record, str(label)), scene_id=int(record.scene_id), manual_poses=())


def set_view(state: WorkbenchState, view: int, chosen: bool) -> WorkbenchState:
    """Check or uncheck camera ``view``; the chosen views are then in camera order (first = reference)."""
    view = _int(view, "view")
    current = set(state.views)
    new = current | {view} if chosen else current - {view}
    if not new:
        raise ValueError("MV6D needs one view or more: the last chosen view stays")
    if new == current:
        return state
    return dataclasses.replace(state, views=tuple(sorted(new)))


def _same(a: float, b: float) -> bool:
    # A control showing a value in mm or degrees hands back the state's value up to rounding.
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def set_noise(
    state: WorkbenchState,
    sigma_t_m: float | None = None,
    sigma_rot_rad: float | None = None,
    seed: int | None = None,
) -> WorkbenchState:
    """Set the camera-pose noise's translation sigma (m), rotation sigma (rad) or seed; None keeps one."""
    old = state.noise
    t = old.sigma_t_m if sigma_t_m is None or _same(float(sigma_t_m), old.sigma_t_m) else float(sigma_t_m)
    r = old.sigma_rot_rad if sigma_rot_rad is None or _same(float(sigma_rot_rad), old.sigma_rot_rad) else float(sigma_rot_rad)
    s = old.seed if seed is None else _int(seed, "seed")
    if s > MAX_SEED:
        raise ValueError(f"seed must be in 0..{MAX_SEED}, got {s}")
    for name, value, most, shown in (
        ("translation sigma", t, MAX_SIGMA_T_M, f"{MAX_SIGMA_T_M * 1000:g} mm"),
        ("rotation sigma", r, MAX_SIGMA_ROT_RAD, f"{math.degrees(MAX_SIGMA_ROT_RAD):g} degrees"),
    ):
        if not (math.isfinite(value) and 0 <= value <= most * (1 + 1e-9)):
            raise ValueError(f"the noise's {name} must be a finite number >= 0 and at most {shown}, got {value!r}")
    return dataclasses.replace(state, noise=CameraPoseNoise(t, r, s))


def set_noise_on(state: WorkbenchState, target: str | int) -> WorkbenchState:
    """Apply the noise to :data:`NOISE_ALL`, :data:`NOISE_NOT_REF` or one camera index."""
    if target not in (NOISE_ALL, NOISE_NOT_REF):
        target = _int(target, f"the noise target (or {NOISE_ALL!r}, {NOISE_NOT_REF!r})")
    return dataclasses.replace(state, noise_on=target)


def reset_noise(state: WorkbenchState) -> WorkbenchState:
    """No noise on any view and no dragged pose."""
    return dataclasses.replace(state, noise=CameraPoseNoise(), noise_on=NOISE_ALL, manual_poses=())


def set_colour_twins(state: WorkbenchState, on: bool) -> WorkbenchState:
    """Tell near-symmetric twins apart by colour (``InferenceConfig.colour_twins``) or not."""
    if not isinstance(on, (bool, np.bool_)):
        raise ValueError(f"the colour check must be on or off (a bool), got {on!r}")
    return dataclasses.replace(state, colour_twins=bool(on))


def set_refine_steps(state: WorkbenchState, steps: int) -> WorkbenchState:
    """Steps of the object refiner, 0..:data:`MAX_REFINE_STEPS` (0: off)."""
    steps = _int(steps, "refiner steps")
    if steps > MAX_REFINE_STEPS:
        raise ValueError(f"refiner steps must be in 0..{MAX_REFINE_STEPS}, got {steps}")
    return dataclasses.replace(state, refine_steps=steps)


def set_colour_mode(state: WorkbenchState, mode: str) -> WorkbenchState:
    if mode not in COLOUR_MODES:
        raise ValueError(f"colour mode must be one of {COLOUR_MODES}, got {mode!r}")
    return dataclasses.replace(state, colour_mode=mode)


def select_object(state: WorkbenchState, name: str) -> WorkbenchState:
    """Draw the votes and clusters of object ``name`` (a model name) or of :data:`ALL_OBJECTS`."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"object must be a model name or {ALL_OBJECTS!r}, got {name!r}")
    return dataclasses.replace(state, selected_object=name)


def set_gt_style(state: WorkbenchState, style: str) -> WorkbenchState:
    if style not in GT_STYLES:
        raise ValueError(f"GT mesh style must be one of {GT_STYLES}, got {style!r}")
    return dataclasses.replace(state, gt_style=style)


def set_layer(state: WorkbenchState, path: str, visible: bool) -> WorkbenchState:
    """Show or hide the layer ``path`` (one of :data:`~workbench.state.LAYERS`)."""
    paths = [p for p, _ in LAYERS]
    if path not in paths:
        raise ValueError(f"layer must be one of {paths}, got {path!r}")
    hidden = state.hidden_layers - {path} if visible else state.hidden_layers | {path}
    return dataclasses.replace(state, hidden_layers=hidden)


def set_drag_view(state: WorkbenchState, view: int | None) -> WorkbenchState:
    """Choose the camera the gizmo drags (None: none)."""
    return dataclasses.replace(state, drag_view=None if view is None else _int(view, "dragged camera"))


def drag_camera(state: WorkbenchState, view: int, T_world_cam: Any) -> WorkbenchState:
    """Give camera ``view`` the world pose ``T_world_cam`` ``(4, 4)`` (dragged by hand)."""
    view = _int(view, "dragged camera")
    pose = pose_tuple(T_world_cam, f"dragged pose of camera {view}")
    distance = math.hypot(pose[3], pose[7], pose[11])
    if distance > MAX_CAMERA_DISTANCE_M:
        raise ValueError(f"camera {view} cannot be dragged {distance:.3g} m from the origin (at most {MAX_CAMERA_DISTANCE_M:g} m)")
    poses = dict(state.manual_poses)
    poses[view] = pose
    return dataclasses.replace(state, manual_poses=tuple(sorted(poses.items())))


def conform(state: WorkbenchState, num_views: int, object_names: Sequence[str]) -> WorkbenchState:
    """Fit the state to the scene it shows, once loaded (``num_views`` cameras, these objects).

    Views chosen on a scene with another camera count become all views; views the scene lacks
    are dropped (all views if none is left); a noise target, dragged camera or dragged pose of a
    missing camera is dropped; an object the scene lacks becomes :data:`ALL_OBJECTS`.
    """
    num_views = _int(num_views, "num_views", low=1)
    every = tuple(range(num_views))
    if state.views_of is not None and state.views_of != num_views:
        views = every
    else:
        views = tuple(v for v in state.views if v < num_views) or every
    noise_on = state.noise_on
    if isinstance(noise_on, int) and noise_on >= num_views:
        noise_on = NOISE_ALL
    return dataclasses.replace(
        state,
        views=views,
        views_of=num_views,
        noise_on=noise_on,
        manual_poses=tuple((c, p) for c, p in state.manual_poses if c < num_views),
        drag_view=state.drag_view if state.drag_view is not None and state.drag_view < num_views else None,
        selected_object=state.selected_object if state.selected_object in object_names else ALL_OBJECTS,
    )


def revert_target(state: WorkbenchState, shown: WorkbenchState) -> WorkbenchState:
    """Back to the scene ``shown`` shows (after the scene ``state`` asked for failed to load)."""
    return dataclasses.replace(state, dataset=shown.dataset, scene_id=shown.scene_id, frame=shown.frame)


def set_camera_noise(state: WorkbenchState, noise: CameraPoseNoise) -> WorkbenchState:
    """Take sigmas, seed and views of ``noise`` (views: None for every chosen view, or one camera)."""
    if not isinstance(noise, CameraPoseNoise):
        raise ValueError(f"noise must be a CameraPoseNoise, got {type(noise).__name__}")
    if noise.views is not None and len(noise.views) != 1:
        raise ValueError(f"noise.views must be None or one camera for the workbench's controls, got {noise.views}")
    state = set_noise(state, noise.sigma_t_m, noise.sigma_rot_rad, noise.seed)
    return set_noise_on(state, NOISE_ALL if noise.views is None else noise.views[0])
