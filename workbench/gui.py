"""The workbench's GUI controls: built once, each bound to one action, and set to show a state.

A control's callback turns its value into an action on the app (``Workbench.act`` or a
navigation method); :meth:`Controls.show` sets every control to a state. Setting a control to
the value it has does nothing, and setting it to a new one runs its callback, whose action then
changes nothing (the state has that value already): no flag is needed to tell the app's own
changes from a user's, whatever thread they come from.

The browser's limits (a slider's range, a number box's minimum) are advisory: any websocket
client can send any value. Every input therefore gets a *guard* (:func:`guard_input`), registered
before its action, that keeps the value within the server's own bounds and writes a corrected
value back to every tab at once, before viser serialises the bad one (a seed of 1e30 cannot be
sent as msgpack and would disconnect every tab). The actions still check every value: a callback
in viser's thread pool may read a client's value in the instant before its guard corrects it.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import viser

from workbench import actions
from workbench.layers import COLOUR_MODES
from workbench.state import (
    ALL_OBJECTS,
    GT_STYLES,
    LAYERS,
    NOISE_ALL,
    NOISE_NOT_REF,
    WorkbenchState,
)

if TYPE_CHECKING:
    from workbench.app import Workbench

__all__ = ["MAX_TEXT_CHARS", "NO_DRAG", "Controls", "guard_input"]

NO_DRAG = "(none)"
"""Gizmo-selector entry: no camera is dragged by hand."""

MAX_TEXT_CHARS = 4096
"""Longest value a text box keeps (a path; a longer one is cut)."""

_MAX_NUMBER = float(2**53 - 1)  # bounds of a number box that has none of its own


def _finite(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _bound(given: float | None, own: float | None, default: float) -> float:
    return float(given) if given is not None else float(own) if own is not None else default


def guard_input(handle: Any, low: float | None = None, high: float | None = None) -> None:
    """Keep ``handle``'s value valid whatever a client sends; register it before the handle's action.

    A number or slider is clamped to ``[low, high]`` (default: its own ``min``/``max`` when the
    guard is made; a client that changes those later changes nothing here); a non-finite or
    non-number value becomes the last valid one. A dropdown keeps one of its options, a text box
    at most :data:`MAX_TEXT_CHARS` characters, a vector finite entries. Checkboxes and buttons
    need no guard (viser casts their values to bool).

    The guard is a coroutine callback (and a handler of viser's GUI update messages, see
    :func:`_checks_of`): viser runs it in its event loop right after storing a client's value
    and queueing the echo to the other tabs, so a correction written there replaces the echo in
    the outgoing buffer before anything is serialised. A correction runs the handle's other
    callbacks with the corrected value.
    """
    if isinstance(handle, (viser.GuiNumberHandle, viser.GuiSliderHandle)):
        lo = _bound(low, handle.min, -_MAX_NUMBER)
        hi = _bound(high, handle.max, _MAX_NUMBER)

        def valid(value: Any) -> bool:
            return _finite(value) and lo <= value <= hi

        def fix(value: Any, last: Any) -> Any:
            if not _finite(value):
                return last
            clamped = min(max(value, lo), hi)
            return type(last)(round(clamped)) if isinstance(last, int) else type(last)(clamped)

    elif isinstance(handle, viser.GuiDropdownHandle):

        def valid(value: Any) -> bool:
            return value in handle.options

        def fix(value: Any, last: Any) -> Any:
            return last if last in handle.options else handle.options[0]

    elif isinstance(handle, viser.GuiTextHandle):

        def valid(value: Any) -> bool:
            return isinstance(value, str) and len(value) <= MAX_TEXT_CHARS

        def fix(value: Any, last: Any) -> Any:
            return value[:MAX_TEXT_CHARS] if isinstance(value, str) else last

    elif isinstance(handle, (viser.GuiVector2Handle, viser.GuiVector3Handle)):

        def valid(value: Any) -> bool:
            return all(_finite(v) and abs(v) <= _MAX_NUMBER for v in value)

        def fix(value: Any, last: Any) -> Any:
            return last

    else:
        return
    last_good = [handle.value]

    def check() -> None:  # no await: runs at once in viser's event loop, before any send
        value = handle.value
        if valid(value):
            last_good[0] = value
            return
        handle.value = fix(value, last_good[0])

    async def on_update(_event: Any) -> None:
        check()

    handle.on_update(on_update)
    _checks_of(handle._impl.gui_api._websock_interface)[handle._impl.uuid] = check


_CHECKS: weakref.WeakKeyDictionary[Any, dict[str, Callable[[], None]]] = weakref.WeakKeyDictionary()


def _checks_of(interface: Any) -> dict[str, Callable[[], None]]:
    """The guards of one viser server by input uuid; also run after every GUI update message.

    viser runs the update callbacks only for a client that has sent its camera (a registered
    tab), but stores and echoes the value of any client's message. This handler, registered
    after viser's own (and run in the same event-loop step), corrects the value either way.
    """
    checks = _CHECKS.get(interface)
    if checks is None:
        checks = _CHECKS[interface] = {}
        from viser._messages import GuiUpdateMessage

        async def after_update(_client_id: Any, message: Any) -> None:
            check = checks.get(getattr(message, "uuid", None))
            if check is not None:
                check()

        interface.register_handler(GuiUpdateMessage, after_update)
    return checks


def _view_label(view: int) -> str:
    return f"view {view}"


def _view_of(label: str) -> int:
    return int(label.split()[-1])


class Controls:
    """Every GUI handle of the app's own folders (the extra panels add theirs)."""

    def __init__(self, wb: Workbench, state: WorkbenchState, has_refiner: bool) -> None:
        """Build the folders on ``wb.server`` showing ``state`` and bind them to ``wb``'s actions.

        Args:
            wb: the app (its ``act``, ``go_to``, ``step_scene``, ``set_dataset``,
                ``reset_perturbation`` and ``safe``).
            state: the initial state.
            has_refiner: the model carries an object refiner (else its slider is disabled).
        """
        self._wb = wb
        self._lock = threading.RLock()  # show() runs in the app's threads and in viser's
        self._target: tuple[str, int] | None = None
        gui = wb.server.gui
        gui.configure_theme(control_width="large")
        safe = wb.safe
        self.status = gui.add_markdown("Starting ...")
        with gui.add_folder("Scene"):
            self.dataset_select = gui.add_dropdown("dataset / rig", tuple(wb.datasets), initial_value=state.dataset)
            self.frame_info = gui.add_markdown("")
            self.scene_number = gui.add_number("scene id", state.scene_id, min=0, max=int(_MAX_NUMBER), step=1)
            self.go_button = gui.add_button("Go to scene")
            self.prev_button = gui.add_button("Previous scene")
            self.next_button = gui.add_button("Next scene")
        for handle in (self.dataset_select, self.scene_number):
            guard_input(handle)
        self.dataset_select.on_update(safe(lambda _: wb.set_dataset(self.dataset_select.value)))
        self.go_button.on_click(safe(lambda _: wb.go_to(int(self.scene_number.value))))
        self.prev_button.on_click(safe(lambda _: wb.step_scene(-1)))
        self.next_button.on_click(safe(lambda _: wb.step_scene(+1)))
        self.views_folder = gui.add_folder("Views (first checked = reference)")
        self.view_boxes: list[viser.GuiCheckboxHandle] = []
        with gui.add_folder("WiggleCam perturbation"):
            self.sigma_t = gui.add_slider(
                "translation sigma (mm)", 0.0, actions.MAX_SIGMA_T_M * 1000, 0.5, state.noise.sigma_t_m * 1000
            )
            self.sigma_rot = gui.add_slider(
                "rotation sigma (deg)", 0.0, math.degrees(actions.MAX_SIGMA_ROT_RAD), 0.1, math.degrees(state.noise.sigma_rot_rad)
            )
            self.seed = gui.add_number("seed", state.noise.seed, min=0, max=actions.MAX_SEED, step=1)
            self.apply_to = gui.add_dropdown("applies to", (NOISE_ALL, NOISE_NOT_REF), initial_value=NOISE_ALL)
            self.drag_select = gui.add_dropdown("drag a camera (gizmo)", (NO_DRAG,), initial_value=NO_DRAG)
            self.reset_button = gui.add_button("Reset perturbation")
        for handle in (self.sigma_t, self.sigma_rot, self.seed, self.apply_to, self.drag_select):
            guard_input(handle)
        self.sigma_t.on_update(safe(lambda _: wb.act(actions.set_noise, sigma_t_m=float(self.sigma_t.value) / 1000.0)))
        self.sigma_rot.on_update(
            safe(lambda _: wb.act(actions.set_noise, sigma_rot_rad=math.radians(float(self.sigma_rot.value))))
        )
        self.seed.on_update(safe(lambda _: wb.act(actions.set_noise, seed=int(self.seed.value))))
        self.apply_to.on_update(safe(lambda _: wb.act(actions.set_noise_on, self._noise_target())))
        self.drag_select.on_update(safe(lambda _: wb.act(actions.set_drag_view, self._drag_view())))
        self.reset_button.on_click(safe(lambda _: wb.reset_perturbation()))
        with gui.add_folder("Object networks"):
            self.refine_steps = gui.add_slider(
                "refiner steps", 0, actions.MAX_REFINE_STEPS, 1,
                state.refine_steps if has_refiner and state.refine_steps is not None else 0,
                disabled=not has_refiner,
                hint="Steps of the object refiner: each reads the crop in the frame of the current pose (0: off)",
            )  # fmt: skip
            self.colour_twins = gui.add_checkbox(
                "colour check", state.colour_twins is not False, disabled=not has_refiner,
                hint="Tell near-symmetric poses (a can turned about its axis, a box turned over) apart by the "
                "objects' colours, after the refiner; off: inference in about a quarter of the time "
                "(3 views on two cores: 0.24 s against 1.0 s)",
            )  # fmt: skip
            if not has_refiner:
                gui.add_markdown("*This checkpoint has no object refiner.*")
        guard_input(self.refine_steps)
        if has_refiner:
            self.refine_steps.on_update(safe(lambda _: wb.act(actions.set_refine_steps, int(self.refine_steps.value))))
            self.colour_twins.on_update(safe(lambda _: wb.act(actions.set_colour_twins, bool(self.colour_twins.value))))
        with gui.add_folder("Display"):
            self.colour_mode = gui.add_dropdown("colour mode", COLOUR_MODES, initial_value=state.colour_mode)
            self.object_select = gui.add_dropdown("object", (ALL_OBJECTS,), initial_value=ALL_OBJECTS)
            self.gt_style = gui.add_dropdown("GT meshes", GT_STYLES, initial_value=state.gt_style)
        for handle in (self.colour_mode, self.object_select, self.gt_style):
            guard_input(handle)
        self.colour_mode.on_update(safe(lambda _: wb.act(actions.set_colour_mode, self.colour_mode.value)))
        self.object_select.on_update(safe(lambda _: wb.act(actions.select_object, self.object_select.value)))
        self.gt_style.on_update(safe(lambda _: wb.act(actions.set_gt_style, self.gt_style.value)))
        with gui.add_folder("Layers", expand_by_default=False):
            self.layer_boxes: dict[str, viser.GuiCheckboxHandle] = {}
            for path, label in LAYERS:
                box = gui.add_checkbox(label, path not in state.hidden_layers)
                box.on_update(safe(lambda _, p=path, b=box: wb.act(actions.set_layer, p, bool(b.value))))
                self.layer_boxes[path] = box
        with gui.add_folder("Metrics"):
            self.metrics = gui.add_markdown("Running MV6D ...")

    def _noise_target(self) -> str | int:
        value = self.apply_to.value
        return value if value in (NOISE_ALL, NOISE_NOT_REF) else _view_of(value)

    def _drag_view(self) -> int | None:
        value = self.drag_select.value
        return None if value == NO_DRAG else _view_of(value)

    def set_scene(self, num_views: int, object_names: Sequence[str]) -> None:
        """Controls that depend on the scene: one checkbox per camera (made anew when the count
        changes) and the cameras and objects the dropdowns offer."""
        with self._lock:
            if len(self.view_boxes) != num_views:
                for box in self.view_boxes:
                    box.remove()
                self.view_boxes = []
                with self.views_folder:
                    for i in range(num_views):
                        box = self._wb.server.gui.add_checkbox(_view_label(i), False)
                        box.on_update(self._wb.safe(lambda _, i=i, b=box: self._wb.act(actions.set_view, i, bool(b.value))))
                        self.view_boxes.append(box)
                cameras = tuple(_view_label(i) for i in range(num_views))
                self.apply_to.options = (NOISE_ALL, NOISE_NOT_REF, *cameras)
                self.drag_select.options = (NO_DRAG, *cameras)
            options = (ALL_OBJECTS, *object_names)
            if tuple(self.object_select.options) != options:
                self.object_select.options = options

    def show(self, state: WorkbenchState) -> None:
        """Set every control to ``state`` (the scene number only when the scene changed, so that
        a number being typed survives other changes)."""
        with self._lock:
            if self.dataset_select.value != state.dataset:
                self.dataset_select.value = state.dataset
            if self._target != (state.dataset, state.scene_id):
                self._target = (state.dataset, state.scene_id)
                self.scene_number.value = state.scene_id
            if state.views:
                for i, box in enumerate(self.view_boxes):
                    box.value = i in state.views
            if not math.isclose(float(self.sigma_t.value), state.noise.sigma_t_m * 1000, abs_tol=1e-9):
                self.sigma_t.value = state.noise.sigma_t_m * 1000
            if not math.isclose(float(self.sigma_rot.value), math.degrees(state.noise.sigma_rot_rad), abs_tol=1e-9):
                self.sigma_rot.value = math.degrees(state.noise.sigma_rot_rad)
            self.seed.value = state.noise.seed
            target = state.noise_on if isinstance(state.noise_on, str) else _view_label(state.noise_on)
            if target in self.apply_to.options:
                self.apply_to.value = target
            drag = NO_DRAG if state.drag_view is None else _view_label(state.drag_view)
            if drag in self.drag_select.options:
                self.drag_select.value = drag
            if not self.refine_steps.disabled and state.refine_steps is not None:
                self.refine_steps.value = state.refine_steps
            if not self.colour_twins.disabled and state.colour_twins is not None:
                self.colour_twins.value = state.colour_twins
            self.colour_mode.value = state.colour_mode
            if state.selected_object in self.object_select.options:
                self.object_select.value = state.selected_object
            self.gt_style.value = state.gt_style
            for path, box in self.layer_boxes.items():
                box.value = path not in state.hidden_layers
