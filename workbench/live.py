"""Live frames in the workbench: feeds that hand the frames of a source to a running app.

A feed owns a :class:`~workbench.sources.FrameSource` and a daemon thread that takes its new
frames and hands each to the workbench as an action (a navigation, or ``show_frame``), which
runs it through the same pipeline and draws it with the same layers as a dataset scene. The
workbench's worker runs the latest state only, so frames that arrive while the model is busy
coalesce to the newest one: a slow model shows fewer frames, never a growing queue.

- :class:`FolderFeed`: a watched folder (:class:`~workbench.sources.FolderSource`, the
  workbench's dataset), or the frames of cameras and recordings (``mv6d.live``); each scene that
  becomes complete there joins the navigation's scene ids and is shown, unless "watch: show new
  frames" (for cameras: "live (off: paused)") is unchecked: then the scene on screen stays, the
  panel counts the newer ones, and checking it again shows the newest.
- :class:`LiveFeed`: simulated moving cameras (:class:`~workbench.sources.SimulatedLiveSource`)
  started from the scene on screen; the checkbox "live: moving cameras" pauses and resumes it,
  and navigating to another scene pauses it (resuming starts again from that scene).

Both are attached to the workbench: ``Workbench.close()`` stops their threads and closes their
sources.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from mv6d.data.format import SceneRecord
from workbench.sources import FrameSource

if TYPE_CHECKING:
    from workbench.app import Workbench

__all__ = ["FolderFeed", "LiveFeed"]

log = logging.getLogger(__name__)

_JOIN_S = 30.0  # a render or a scene load in flight finishes before its thread can stop


def _rate(times: collections.deque[float]) -> float | None:
    """Events per second over the times kept (None below two distinct times)."""
    recent = list(times)
    if len(recent) < 2 or recent[-1] <= recent[0]:
        return None
    return (len(recent) - 1) / (recent[-1] - recent[0])


class FolderFeed:
    """Shows each scene that arrives in a watched folder (the workbench's current dataset)."""

    def __init__(self, wb: "Workbench", source: FrameSource, follow: bool = True, wait_s: float = 0.5) -> None:
        """Start taking the new frames of ``source``.

        Args:
            wb: the workbench; its current dataset must be ``source``
                (``Workbench(server, pipeline, models, source, ...)``).
            source: the watched folder; the feed closes it.
            follow: initial value of "watch: show new frames" (False: only list the new ids).
            wait_s: how long one ``wait_new`` blocks, seconds (> 0): bounds the time ``close`` waits.
        """
        if not (math.isfinite(float(wait_s)) and float(wait_s) > 0):
            raise ValueError(f"wait_s must be a finite number > 0 seconds, got {wait_s!r}")
        self.wb = wb
        self.source = source
        self.wait_s = float(wait_s)
        self.arrived: list[int] = []
        """Frame ids announced by the source, in arrival order."""
        self._arrival_s: collections.deque[float] = collections.deque(maxlen=10)
        self._stop = threading.Event()
        self._latest: int | None = None
        gui = wb.server.gui
        # Cameras and recordings (mv6d.live) are live or paused; a folder is watched.
        label = "live (off: paused)" if hasattr(source, "status_text") else "watch: show new frames"
        with gui.add_folder("Live frames"):
            self.follow = gui.add_checkbox(label, bool(follow))
            self.info = gui.add_markdown(f"Watching {source.name}: no new scene yet.")

        @self.follow.on_update
        def _(_: object) -> None:  # resuming shows the newest frame at once
            latest = self._latest
            if latest is not None:
                self.info.content = self._describe(latest)
                if self.follow.value and self.wb.state.scene_id != latest:
                    self.wb.go_to(latest)

        wb.attach(self)
        self._thread = threading.Thread(target=self._loop, name="workbench-folder-feed", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        latest = None
        while not self._stop.is_set():
            try:
                frame_id = self.source.wait_new(self.wait_s)
                if self._stop.is_set():
                    continue
                if frame_id is None:
                    if latest is not None and hasattr(self.source, "status_text"):
                        self.info.content = self._describe(latest)  # camera states age while nothing arrives
                    continue
                latest = self._latest = frame_id
                self.arrived.append(frame_id)
                self._arrival_s.append(time.monotonic())
                self.wb.refresh()  # the navigation reads the source's ids: show the new count
                self.info.content = self._describe(frame_id)
                if self.follow.value:
                    self.wb.go_to(frame_id)
            except Exception as exc:  # a bad frame must not end the watch
                self.wb.report_error(exc)

    def _describe(self, frame_id: int) -> str:
        """The panel text: the latest frame, the rate frames arrive at, and, for cameras
        (``mv6d.live``), each camera's state, frame age and dropped frames."""
        ids = self.source.frame_ids()
        text = f"Watching {self.source.name}: scene {frame_id} arrived ({len(ids)} scenes)."
        rates = [f"{name} {rate:.2f}/s" for name, rate in (("frames arrive at", _rate(self._arrival_s)),
                 ("results drawn at", _rate(self.wb.drawn_at))) if rate is not None]  # fmt: skip
        if rates:
            text += " " + ", ".join(rates).capitalize() + "."
        if not self.follow.value:
            shown = self.wb.state.scene_id
            newer = sum(1 for i in ids if i > shown)
            text += f"\n\n**Paused**: scene {shown} stays on screen; {newer} newer not run."
        status = getattr(self.source, "status_text", None)
        if callable(status):
            text += "\n\n" + "\n\n".join(f"`{line}`" for line in status().splitlines())
        return text

    def close(self) -> None:
        """Stop the thread and close the source (idempotent)."""
        self._stop.set()
        self.source.close()
        if threading.current_thread() is not self._thread:
            self._thread.join(_JOIN_S)


class LiveFeed:
    """Simulated live cameras: the next frame of a moving-camera source every ``period_s`` seconds."""

    def __init__(
        self,
        wb: "Workbench",
        make_source: Callable[[SceneRecord, str], FrameSource],
        period_s: float = 1.5,
        running: bool = True,
    ) -> None:
        """Start the feed (its first frame comes after the workbench's first scene is drawn).

        Args:
            wb: the workbench.
            make_source: ``(scene, dataset name) -> source`` of frames ``1, 2, ...`` that follow
                ``scene`` (e.g. a ``SimulatedLiveSource``); called in the feed's thread whenever
                the scene on screen changed since the last source was made. The feed closes
                the sources it made.
            period_s: time from one frame request to the next, seconds (> 0); a frame that takes
                longer to make is followed by the next one at once.
            running: initial value of the "live: moving cameras" checkbox.
        """
        period = float(period_s)
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period_s must be a finite number > 0 seconds, got {period_s!r}")
        self.wb = wb
        self.period_s = period
        self._make_source = make_source
        self.frames = 0
        """Frames handed to the workbench."""
        self._cond = threading.Condition()
        self._running = bool(running)
        self._stop = False
        self._epoch = 0  # bumped by every pause: a frame made across a pause is dropped
        self._source: FrameSource | None = None
        self._base: SceneRecord | None = None
        gui = wb.server.gui
        with gui.add_folder("Live frames"):
            self.checkbox = gui.add_checkbox("live: moving cameras", self._running)
            self.info = gui.add_markdown("Live: waiting for the first scene.")
        self.checkbox.on_update(wb.safe(lambda _: self._set_running(bool(self.checkbox.value))))
        wb.navigation_hooks.append(self.pause)
        wb.attach(self)
        self._thread = threading.Thread(target=self._loop, name="workbench-live-feed", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        """True while frames are being made."""
        with self._cond:
            return self._running and not self._stop

    def pause(self) -> None:
        """Stop making frames (unchecks the checkbox)."""
        self.checkbox.value = False
        self._set_running(False)  # also when the box was unchecked already

    def resume(self) -> None:
        """Make frames again, from the scene on screen (checks the checkbox)."""
        self.checkbox.value = True
        self._set_running(True)

    def _set_running(self, running: bool) -> None:
        with self._cond:
            if self._running and not running:
                self._epoch += 1
            self._running = running
            self._cond.notify_all()

    def close(self) -> None:
        """Stop the thread; it closes its source (idempotent)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self.pause in self.wb.navigation_hooks:
            self.wb.navigation_hooks.remove(self.pause)
        if threading.current_thread() is not self._thread:
            self._thread.join(_JOIN_S)

    def _loop(self) -> None:
        try:
            while not self.wb.wait_ready(0.5):
                with self._cond:
                    if self._stop:
                        return
            next_t = time.monotonic() + self.period_s
            while True:
                with self._cond:
                    if self._stop:
                        return
                    if not self._running:
                        self._cond.wait()
                        next_t = time.monotonic()  # resumed: a frame at once
                        continue
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        self._cond.wait(delay)
                        continue  # woken early (pause, close) or on time: look again
                    epoch = self._epoch
                next_t = time.monotonic() + self.period_s
                try:
                    record, label = self._next_frame()
                except Exception as exc:  # report once and pause rather than fail every period
                    self.wb.report_error(exc)
                    self.pause()
                    continue
                with self._cond:
                    if self._stop or not self._running or self._epoch != epoch:
                        continue  # paused or navigated away meanwhile: drop the frame
                    self.frames += 1
                    self.wb.show_frame(record, label)
                self.info.content = f"Live: {label}."
        finally:
            self._close_source()

    def _next_frame(self) -> tuple[SceneRecord, str]:
        """The next frame of the source of the scene on screen (made anew when that changed)."""
        base = self.wb.dataset_scene
        if base is None:
            raise ValueError("no scene loaded yet to start the live cameras from")
        if self._source is None or self._base is not base:
            self._close_source()
            self._source = self._make_source(base, self.wb.dataset)
            self._base = base
        frame_id = self._source.wait_new(self.period_s)
        if frame_id is None:
            raise ValueError(f"{self._source.name} made no frame")
        return self._source.load(frame_id), f"live step {frame_id} of scene {base.scene_id} (moving cameras)"

    def _close_source(self) -> None:
        source, self._source, self._base = self._source, None, None
        if source is not None:
            try:
                source.close()
            except Exception:
                log.exception("closing %s failed", source.name)
