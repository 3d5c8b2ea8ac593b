"""The MV6D workbench: a viser app that runs MV6D on a scene and shows every intermediate.

One :class:`Workbench` wires four parts around one :class:`~workbench.state.WorkbenchState`:

- the controls (``workbench.gui``): each changes the state only through an action
  (``workbench.actions``, via :meth:`Workbench.act`), and all of them are set to show it;
- the worker (a :class:`~workbench.worker.LatestWorker`): when a change affects the run, it
  runs the pipeline for the LATEST state (a burst of changes ends in one run), loading the
  scene from its source first; the Analyses panel's jobs run in the same thread, one at a time;
- the painter (a second :class:`~workbench.worker.LatestWorker`): draws the last result with the
  latest state's display options (``workbench.drawing``), after every run and every display
  change, so that a display change never waits for a run;
- the scene sources (``workbench.sources``), one per entry of the dataset selector.

Nothing runs the pipeline or draws in viser's callback threads. The GUI and the scene are
shared by every connected browser tab. The server only trusts its own page: every input is
guarded (``workbench.gui.guard_input``) and websockets from foreign pages are refused
(``workbench.origin``).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import viser

from mv6d.data.camera_noise import CameraPoseNoise
from mv6d.data.format import SceneRecord
from mv6d.data.models import ObjectModel
from mv6d.data.objects import CLASS_OBJ_IDS
from mv6d.pipeline import SceneRun
from mv6d.pose.voting import RunCancelled
from workbench import actions
from workbench.drawing import SceneDrawing, metrics_text, object_names
from workbench.gui import Controls, guard_input
from workbench.origin import install_origin_check
from workbench.pipeline import ScenePipeline
from workbench.sources import FrameSource
from workbench.state import WorkbenchState
from workbench.worker import LatestWorker

__all__ = ["Workbench"]

log = logging.getLogger(__name__)

_RUN = "run"  # the worker's slot of pipeline runs (the latest state); analyses get their own

RUN_BUDGET_S = 120.0
"""Default time budget of one run: a longer one is abandoned between two stages (a run on two
CPU cores takes a few seconds; the settings' server-side limits keep it there)."""


class _Closeable(Protocol):
    def close(self) -> None: ...


class Workbench:
    """The app: the state, its controls, the worker that runs the pipeline and the painter."""

    def __init__(
        self,
        server: viser.ViserServer,
        pipeline: ScenePipeline,
        models: Sequence[ObjectModel],
        sources: FrameSource | Sequence[FrameSource],
        scene_id: int,
        views: Sequence[int] | None = None,
        extra_panels: Sequence[Callable[[Workbench], None]] = (),
    ) -> None:
        """Build the GUI and start the first run (asynchronously; see :meth:`wait_ready`).

        Args:
            server: a running viser server.
            pipeline: the MV6D pipeline (its scene is set by the workbench).
            models: object models (meshes and names for the layers).
            sources: the scene sources of the dataset selector, by distinct ``name`` (e.g. a
                :class:`~workbench.sources.SceneSource` per rig, or a watched
                :class:`~workbench.sources.FolderSource`); the first one is started on.
            scene_id: the first scene; one of the first source's ``frame_ids()``.
            views: initially chosen cameras (first = reference); None = all.
            extra_panels: callables that add GUI panels (e.g. analyses, export), called with
                the workbench after its own panels.
        """
        listed = [sources] if isinstance(sources, FrameSource) else list(sources)
        if not listed:
            raise ValueError("sources must hold at least one scene source")
        self.sources: dict[str, FrameSource] = {}
        for source in listed:
            if source.name in self.sources:
                raise ValueError(f"sources must have distinct names; {source.name!r} appears twice")
            self.sources[source.name] = source
        self.server = server
        self.pipeline = pipeline
        self.models = {m.obj_id: m for m in models}
        has_refiner = getattr(pipeline.model, "object_refiner", None) is not None
        refine = pipeline.inference_cfg.object_refine_steps if has_refiner else None
        self._state = actions.initial_state(self.catalog(), listed[0].name, scene_id, views, refine)
        install_origin_check(server)  # before any control exists: a foreign page never sees one
        self._state_lock = threading.RLock()
        self.lock = threading.RLock()
        """Held while ``last``, ``last_state``, ``scene`` change and while they are drawn."""
        self.pipeline_lock = threading.Lock()
        """Held while the worker uses the pipeline (runs and analyses)."""
        self.last: SceneRun | None = None
        """The result on screen."""
        self.last_state: WorkbenchState | None = None
        """The state ``last`` was run for (its views resolved for the scene)."""
        self.scene: SceneRecord | None = None
        """The scene (or live frame) on screen."""
        self.dataset_scene: SceneRecord | None = None
        """The last scene loaded from a source (a live feed starts from it)."""
        self.runs = 0
        self.drawn_at: collections.deque[float] = collections.deque(maxlen=10)
        """When each of the latest new results was first drawn (``time.monotonic``): the rate
        that results reach the screen."""
        """Pipeline runs completed (successful ones)."""
        self.cancelled = 0
        """Runs abandoned because a newer state superseded them."""
        self.run_budget_s = RUN_BUDGET_S
        """Seconds a run may take before it is abandoned (with an error notification)."""
        self.navigation_hooks: list[Callable[[], None]] = []
        """Called (in the caller's thread) before the app navigates to another scene or dataset."""
        self.panels: dict[str, dict[str, Any]] = {}
        """GUI handles of the extra panels: panel name -> control name -> handle (set by each panel)."""
        self._loaded: tuple[Any, SceneRecord] | None = None  # (what was loaded, the scene)
        self._painted: SceneRun | None = None
        self._attached: list[_Closeable] = []
        self._ready = threading.Event()
        self._busy_notes: list[Any] = []

        self.drawing = SceneDrawing(
            server, self.models, pipeline.info.keypoints, pipeline.camera_poses,
            on_drag=lambda view, T: self.act(actions.drag_camera, view, T), on_error=self._on_error,
            classes=pipeline.model.cfg.classes if hasattr(pipeline.model, "cfg") else CLASS_OBJ_IDS,
        )  # fmt: skip
        self.controls = Controls(self, self._state, has_refiner)
        for panel in extra_panels:
            panel(self)
        for handles in self.panels.values():
            for handle in handles.values():
                guard_input(handle)
        self.painter: LatestWorker[None] = LatestWorker(lambda _: self._paint(), on_error=self._on_error, name="workbench-painter")
        self.worker: LatestWorker[Callable[[], None]] = LatestWorker(
            lambda job: job(), on_busy=self._on_busy, on_error=self._on_error, name="workbench-worker"
        )
        self.worker.submit(self._run_latest, slot=_RUN)

    # -- state --------------------------------------------------------------------------------

    @property
    def state(self) -> WorkbenchState:
        """The latest state."""
        with self._state_lock:
            return self._state

    def act(self, action: Callable[..., WorkbenchState], *args: Any, **kwargs: Any) -> WorkbenchState:
        """Apply ``action(state, *args, **kwargs)``; re-run or redraw as the change needs.

        A ``ValueError`` of the action leaves the state alone, sets the controls back to it
        (e.g. the last view is checked again) and propagates.
        """
        try:
            with self._state_lock:
                old = self._state
                new = action(old, *args, **kwargs)
                self._state = new
        except ValueError:
            self.controls.show(self.state)
            raise
        if new == old:
            return new
        self.controls.show(self.state)  # the latest: another thread may have acted meanwhile
        if new.run_inputs() != old.run_inputs():
            self.worker.submit(self._run_latest, slot=_RUN)
        else:
            self.painter.submit(None)
        return new

    def _commit(self, action: Callable[[WorkbenchState], WorkbenchState]) -> None:
        """Apply a correction of the worker's (no run: the worker is making it)."""
        with self._state_lock:
            self._state = action(self._state)
        self.controls.show(self.state)

    def catalog(self) -> dict[str, list[int]]:
        """Dataset name -> its scene ids now (a watched folder's grow)."""
        return {name: source.frame_ids() for name, source in self.sources.items()}

    # -- public -------------------------------------------------------------------------------

    def wait_ready(self, timeout_s: float = 120.0) -> bool:
        """Block until the first run is drawn (or has failed); False on timeout."""
        return self._ready.wait(timeout_s)

    @property
    def busy(self) -> bool:
        """True while a run, an analysis or a redraw is in flight or waiting."""
        return self.worker.busy or self.painter.busy  # in this order: a run hands over to the painter

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Block until nothing runs, waits or is being drawn; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            for worker in (self.worker, self.painter):
                if not worker.wait_idle(max(0.0, deadline - time.monotonic())):
                    return False
            if not self.busy:
                return True

    def close(self) -> None:
        """Stop what was attached (feeds), then the worker and the painter (the server is the caller's)."""
        while self._attached:
            item = self._attached.pop()
            try:
                item.close()
            except Exception:
                log.exception("closing %r failed", item)
        self.worker.close()
        self.painter.close()

    def attach(self, item: _Closeable) -> None:
        """Close ``item`` (e.g. a frame feed and its thread) when the workbench closes."""
        self._attached.append(item)

    def submit_job(self, job: Callable[[], None], slot: str) -> None:
        """Run ``job()`` in the worker's thread, holding the pipeline lock (a newer job of the same
        ``slot`` replaces one still waiting); its exceptions become notifications."""

        def locked() -> None:
            try:
                with self.pipeline_lock:
                    job()
            except Exception as exc:  # a job's failure is the user's news, like a callback's
                self.report_error(exc)

        self.worker.submit(locked, slot=("job", slot))

    @property
    def gizmo(self) -> Any:
        """The transform gizmo (None until a camera is first chosen to drag)."""
        return self.drawing.gizmo

    @property
    def dataset(self) -> str:
        """Name of the dataset the navigation is on."""
        return self.state.dataset

    @property
    def datasets(self) -> dict[str, FrameSource]:
        """The scene sources of the selector, by name."""
        return dict(self.sources)

    @property
    def scene_ids(self) -> list[int]:
        """Scene ids of the current dataset (ascending)."""
        return self.sources[self.dataset].frame_ids()

    def refresh(self) -> None:
        """Redraw the panels that show the sources (e.g. after a watched folder grew)."""
        self.painter.submit(None)

    def dataset_of_root(self, root: Path | str) -> str | None:
        """Name of the source whose folder is ``root`` (resolved paths compared); None if none is."""
        want = Path(root).expanduser().resolve()
        for name, source in self.sources.items():
            folder = getattr(source, "root", None)
            if folder is not None and Path(folder).expanduser().resolve() == want:
                return name
        return None

    def _navigate(self, action: Callable[..., WorkbenchState], *args: Any, **kwargs: Any) -> WorkbenchState:
        catalog = self.catalog()
        action(self.state, catalog, *args, **kwargs)  # a bad input fails before the hooks run
        for hook in list(self.navigation_hooks):
            hook()
        return self.act(action, catalog, *args, **kwargs)

    def go_to(
        self,
        scene_id: int,
        views: Sequence[int] | None = None,
        object_name: str | None = None,
        dataset: str | None = None,
    ) -> None:
        """Load ``scene_id`` (one of the dataset's scene ids) and run on it (``actions.go_to``).

        Args:
            scene_id: the scene.
            views: cameras to choose (first = reference); None keeps the current choice.
            object_name: object to select for the votes and clusters.
            dataset: the dataset to switch to; None stays on the current one.
        """
        self._navigate(actions.go_to, scene_id, views=views, object_name=object_name, dataset=dataset)

    def set_dataset(self, name: str) -> None:
        """Switch to dataset ``name`` (same scene id if it has one, else its first) and run."""
        self._navigate(actions.select_dataset, name)

    def step_scene(self, step: int) -> None:
        """Go ``step`` positions along ``scene_ids`` (wrapping around)."""
        self._navigate(actions.step_scene, step)

    def show_frame(self, record: SceneRecord, label: str) -> None:
        """Run on a live frame and show it (coalesced like any change; the CNN cache is reset).

        Args:
            record: the frame (new images and camera poses; same camera count keeps the view choice).
            label: what it is, shown under "Scene" (e.g. "live step 3 of scene 42").
        """
        self.act(actions.show_frame, record, label)

    def set_perturbation(self, noise: CameraPoseNoise) -> None:
        """Set the camera-pose noise (``actions.set_camera_noise``) and re-run."""
        self.act(actions.set_camera_noise, noise)

    def reset_perturbation(self) -> None:
        """Zero the noise, put dragged cameras back and re-run once."""
        self.act(actions.reset_noise)

    def notify(self, title: str, body: str, color: str | None = None, seconds: float | None = 6.0) -> None:
        """Show a notification in every connected tab."""
        for client in self.server.get_clients().values():
            try:
                client.add_notification(title, body, auto_close_seconds=seconds, color=color)
            except Exception:  # a tab closing meanwhile
                log.debug("notification to a closing client failed", exc_info=True)

    def safe(self, fn: Callable[..., Any]) -> Callable[..., None]:
        """Wrap a GUI callback: an exception becomes a log line and a notification."""

        def wrapped(*args: Any, **kwargs: Any) -> None:
            try:
                fn(*args, **kwargs)
            except Exception as exc:
                self._on_error(exc)

        return wrapped

    def report_error(self, exc: BaseException) -> None:
        """Log ``exc`` and show it as a notification (the app stays usable)."""
        self._on_error(exc)

    def _on_error(self, exc: BaseException) -> None:
        log.error("workbench: %s: %s", type(exc).__name__, exc)
        self.notify("Error", f"{type(exc).__name__}: {exc}", color="red", seconds=10.0)

    # -- the worker ---------------------------------------------------------------------------

    def _run_latest(self) -> None:
        """Run the pipeline for the latest state (the worker's thread)."""
        try:
            with self.pipeline_lock:
                self._run(self.state)
        except BaseException:
            self._ready.set()  # a failed first run ends the wait too (``last`` stays None)
            raise

    def _run(self, state: WorkbenchState) -> None:
        scene = self._scene_for(state)
        names = object_names(scene, self.models)
        fitted = actions.conform(state, scene.num_views, names)
        self.controls.set_scene(scene.num_views, names)
        if fitted != state:
            self._commit(lambda cur: actions.conform(cur, scene.num_views, names) if cur.same_target(state) else cur)
        with self.lock:
            ran = self.last_state
        if ran is not None and scene is self.scene and fitted.run_inputs() == ran.run_inputs():
            self.painter.submit(None)  # the correction changed nothing that runs
            return
        if self.pipeline.scene is not scene:
            self.pipeline.set_scene(scene)  # new images: the per-view CNN cache is reset
        deadline = time.monotonic() + self.run_budget_s

        def overdue() -> bool:
            return time.monotonic() > deadline

        def superseded() -> bool:  # act() has queued the run of the newer state
            return self.state.run_inputs() != fitted.run_inputs()

        try:
            result = self.pipeline.run(
                fitted.views, fitted.given_noise(), fitted.pose_overrides(), fitted.inference_cfg(self.pipeline.inference_cfg),
                should_stop=lambda: superseded() or overdue(),
            )  # fmt: skip
        except RunCancelled:
            if not superseded():
                raise RunCancelled(f"the run took more than {self.run_budget_s:g} s and was abandoned") from None
            self.cancelled += 1
            return
        with self.lock:
            self.last, self.last_state, self.scene = result, fitted, scene
            self.runs += 1
        self.painter.submit(None)

    def _scene_for(self, state: WorkbenchState) -> SceneRecord:
        """The scene ``state`` shows, loaded from its source unless it is the one loaded last.

        When loading fails the state goes back to the scene on screen (and the error propagates).
        """
        key = ("frame", state.frame) if state.frame is not None else (state.dataset, state.scene_id)
        if self._loaded is not None and self._loaded[0] == key:
            return self._loaded[1]
        try:
            scene = state.frame.record if state.frame is not None else self.sources[state.dataset].load(state.scene_id)
        except Exception:
            with self.lock:
                shown = self.last_state
            if shown is not None:
                self._commit(lambda cur: actions.revert_target(cur, shown) if cur.same_target(state) else cur)
            raise
        self._loaded = (key, scene)
        if state.frame is None:
            self.dataset_scene = scene
        return scene

    def _on_busy(self, busy: bool) -> None:
        for note in self._busy_notes:
            try:
                note.remove()
            except Exception:
                log.debug("removing a notification failed", exc_info=True)
        self._busy_notes = []
        status = self.controls.status
        if busy:
            status.content = "**Running MV6D ...**"
            for client in self.server.get_clients().values():
                try:
                    self._busy_notes.append(
                        client.add_notification("Running MV6D", "re-running on the new views / poses", loading=True, with_close_button=False)
                    )
                except Exception:
                    log.debug("notification to a closing client failed", exc_info=True)
        else:
            status.content = "Ready." if self.last else "No result yet."

    # -- the painter --------------------------------------------------------------------------

    def _paint(self) -> None:
        """Draw the last result with the latest state's display options (the painter's thread)."""
        with self.lock:
            result, ran = self.last, self.last_state
            if result is None or ran is None:
                return
            self.drawing.draw(self.state, result)
            if result is not self._painted:
                self.controls.metrics.content = metrics_text(ran, result, self.models)
                self._painted = result
                self.drawn_at.append(time.monotonic())
            self.controls.frame_info.content = self._frame_markdown(ran)
        self._ready.set()

    def _frame_markdown(self, ran: WorkbenchState) -> str:
        label = ran.frame.label if ran.frame is not None else f"scene {ran.scene_id}"
        ids = self.sources[ran.dataset].frame_ids()
        if not ids:
            return f"**Frame:** {label} · dataset *{ran.dataset}*: no scenes"
        return f"**Frame:** {label} · dataset *{ran.dataset}*: {len(ids)} scenes ({ids[0]}..{ids[-1]})"
