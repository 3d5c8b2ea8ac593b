"""Workbench timings: command-to-ready, and control change to updated metrics (server, browser).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_workbench.py [--scene 42] [--fresh] [--repeats 10]
    .venv/bin/python benchmarks/bench_workbench.py --browser [--scene 42] [--steps 8] [--toggles 4]

1. Command to ready: ``python launch.py --scene S --port 0 --views 0,1,2`` in a subprocess, until
   it prints its URL and the page answers HTTP 200. ``--fresh`` uses an empty cache folder, so
   the scene is generated first (a fresh machine); otherwise the usual cache (``MV6D_CACHE`` ...).
2. Slider to metrics: in this process, the workbench on the same scene with views 0, 1, 2 and the
   shipped cpu checkpoint; the translation-sigma slider is set (as a browser would) and the clock
   stops when the metrics panel shows the new run. Median over ``--repeats`` distinct values
   (goal: at most 1.5 s). No browser is connected.
3. ``--browser``: the same in headless Chromium (Debian's ``chromium``, driven by playwright; no
   browser is downloaded), as a person sees it: the workbench as ``launch.py --scene S --views
   0,1,2`` builds it (shipped checkpoint, its torch threads) serves one page; the page steps
   the translation slider (0.5 mm a step: the thumb dragged by the mouse, or the arrow key with
   ``--slider-input keys``) with 3 views, toggles view 3 (alternately a
   4-view and a 3-view run), then steps the slider with 4 views. For each change: the time from the
   input event in the page until the run has settled there (the metrics panel shows the new run and
   the 3D scene has rendered after it; see ``PROBE_JS``), the server-only time of the same run
   (GUI update received -> the run's last message queued), and the websocket bytes sent to the page
   until it is quiet again. Goal: median <= 1.0 s with 3 views, <= 1.5 s with 4 views.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def command_to_ready(scene: int, cache: str | None) -> tuple[float, bool]:
    """Seconds from the command to HTTP 200 on the printed URL, and whether it generated the scene."""
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    if cache is not None:
        env["MV6D_CACHE"] = cache
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "launch.py"), "--scene", str(scene), "--port", "0", "--views", "0,1,2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        url = None
        assert proc.stdout is not None
        for line in proc.stdout:
            match = re.search(r"ready: (http://\S+)", line)
            if match:
                url = match.group(1)
                break
        if url is None:
            raise SystemExit(f"launch.py exited without a URL: {proc.stderr.read() if proc.stderr else ''}")
        with urllib.request.urlopen(url, timeout=30) as response:
            if response.status != 200:
                raise SystemExit(f"{url} answered HTTP {response.status}")
        elapsed = time.perf_counter() - start
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    return elapsed, "generating scene" in (err or "")


def slider_to_metrics(scene_id: int, repeats: int) -> list[float]:
    """Seconds from each slider change to the metrics panel of the new run."""
    import torch
    import viser

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    from mv6d.data.models import load_object_models
    from mv6d.data.objects import model_info
    from workbench.app import Workbench
    from workbench.launcher import (
        DEFAULT_CHECKPOINT,
        load_checkpoint_or_fail,
        open_source,
    )
    from workbench.pipeline import ScenePipeline

    store = open_source(None, "movingcam", scene_id)
    models = load_object_models()
    pipeline = ScenePipeline(load_checkpoint_or_fail(DEFAULT_CHECKPOINT)[0], model_info(models))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, pipeline, models, store, scene_id, views=(0, 1, 2))
    try:
        assert wb.wait_ready(300)
        times = []
        for i in range(repeats):
            value = 2.0 + 3.0 * i  # distinct: every change is a new run
            start = time.perf_counter()
            wb.controls.sigma_t.value = value
            pattern = f"Perturbation: {value:g} mm"
            while pattern not in wb.controls.metrics.content:
                time.sleep(0.002)
            times.append(time.perf_counter() - start)
        return times
    finally:
        wb.close()
        server.stop()

# ---------------------------------------------------------------------------------------------
# Browser in the loop (--browser)

CHROMIUM_ARGS: tuple[str, ...] = (
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
)  # fmt: skip
"""Debian's Chromium, headless, as the browser tests start it (software WebGL: SwiftShader)."""

PROBE_JS = r"""
(() => {
  // Installed before the page's own scripts. viser's websocket lives in a Worker, which posts
  // each decoded message batch to the page; a listener added in the constructor runs before the
  // app's own onmessage.
  const probe = { batches: [], renders: 0, lastRender: null, armed: null, observer: null };
  window.__wbProbe = probe;
  const NativeWorker = window.Worker;
  window.Worker = class extends NativeWorker {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (e) => {
        const d = e.data;
        if (d && d.type === "message_batch") {
          probe.batches.push({ t: performance.now(), types: d.messages.map((m) => m.type) });
          if (probe.batches.length > 2000) probe.batches.splice(0, 1000);
        }
      });
    }
  };
  const onInput = (e) => {
    const a = probe.armed;
    if (a !== null && a.t0 === null) a.t0 = e.timeStamp;  // same clock as performance.now()
  };
  for (const type of ["keydown", "pointerdown", "mousedown", "click"]) document.addEventListener(type, onInput, true);

  // A message posted from inside a frame runs once that frame's task is over, i.e. after the
  // compositor has read the WebGL canvas back (software compositing waits for the raster there).
  const afterFrame = new MessageChannel();
  afterFrame.port1.onmessage = () => {
    const a = probe.armed;
    if (a !== null && a.tRendered !== null && a.tSettled === null) {
      a.tSettled = performance.now();
      a.fusedAfter = fusedVersion();
    }
  };
  const hookRenders = () => {
    const scene = window.__viserMutable && window.__viserMutable.scene;
    if (!scene || scene.__wbHooked) return;
    scene.__wbHooked = true;
    const previous = scene.onAfterRender;
    scene.onAfterRender = function (...args) {
      probe.renders += 1;
      probe.lastRender = performance.now();
      const a = probe.armed;
      if (a !== null && a.tMetrics !== null && a.tRendered === null && probe.renders > a.rendersAtMetrics) {
        a.tRendered = probe.lastRender;
        afterFrame.port2.postMessage(0);
      }
      return previous.apply(this, args);
    };
  };
  const ids = new WeakMap();
  let nextId = 0;
  const idOf = (x) => { if (!ids.has(x)) ids.set(x, ++nextId); return ids.get(x); };
  const fusedVersion = () => {
    // The fused cloud's position buffer: a new one, or a new version of it, when new points came.
    const node = window.__viserMutable && window.__viserMutable.nodeRefFromName["/clouds/fused/points"];
    let found = null;
    if (node) node.traverse((o) => { if (found === null && o.geometry && o.geometry.attributes.position) {
      const p = o.geometry.attributes.position;
      found = idOf(p) + ":" + idOf(p.array) + ":" + p.version;
    } });
    return found;
  };
  probe.hookRenders = hookRenders;
  probe.fusedVersion = fusedVersion;
  probe.arm = (marker) => {
    hookRenders();
    if (document.body.textContent.includes(marker)) throw new Error("marker already shown: " + marker);
    const a = { marker, t0: null, tMetrics: null, tRendered: null, tSettled: null, rendersAtMetrics: 0,
                fusedBefore: fusedVersion(), fusedAfter: null, batchesFrom: probe.batches.length };
    probe.armed = a;
    if (probe.observer) probe.observer.disconnect();
    probe.observer = new MutationObserver(() => {
      if (a.tMetrics === null && document.body.textContent.includes(a.marker)) {
        a.tMetrics = performance.now();
        a.rendersAtMetrics = probe.renders;
        probe.observer.disconnect();
      }
    });
    probe.observer.observe(document.body, { subtree: true, childList: true, characterData: true });
  };
  probe.result = () => {
    const a = probe.armed;
    const after = probe.batches.filter((b, i) => a.t0 !== null && b.t >= a.t0);
    const beforeMetrics = after.filter((b) => b.t <= a.tMetrics);
    const scene = beforeMetrics.filter((b) => b.types.some((t) => !/^(Gui|Notification|RemoveNotification)/.test(t)));
    return {
      origin: performance.timeOrigin, t0: a.t0, tMetrics: a.tMetrics, tRendered: a.tRendered, tSettled: a.tSettled,
      tFirstBatch: after.length ? after[0].t : null,
      tMetricsBatch: beforeMetrics.length ? beforeMetrics[beforeMetrics.length - 1].t : null,
      tLastSceneBatch: scene.length ? scene[scene.length - 1].t : null,
      fusedChanged: a.fusedBefore !== a.fusedAfter,
    };
  };
})();
"""
"""Page-side probe. A run has settled when (1) the page's text shows the run's marker (the metrics
panel's perturbation or view line of the new run; a MutationObserver notes the moment) and (2)
three.js has rendered the scene once after that (``scene.onAfterRender``) and that frame has been
composited (the task that rendered it has ended). viser applies a batch's scene messages and the
GUI messages behind them in one drain, in order, and React commits them together, so the first
frame rendered after the new metrics text draws the new run's scene."""


@dataclass
class UpdateTiming:
    """One control change, seen in the page and on the server (seconds, bytes)."""

    kind: str
    """"slider" or "view toggle"."""
    views: int
    """Views of the run the change started."""
    browser_s: float
    """Control event in the page -> settled (new metrics shown and the scene rendered after)."""
    metrics_s: float
    """Control event -> the new metrics text in the page."""
    to_server_s: float
    """Control event -> the server receives the GUI update (wall clocks of page and server)."""
    arrive_s: float
    """Control event -> the batch carrying the new metrics reaches the page."""
    server_s: float
    """GUI update received by the server -> the run's last message queued (the worker idle)."""
    pipeline_s: float
    """The run's own pipeline time (``RunResult.timings_ms['total']``)."""
    ws_bytes: int
    """Websocket bytes from the server to the page for this change (every frame until quiet)."""
    ws_frames: int
    fused_changed: bool
    """Whether the fused cloud's GPU buffer changed (the scene was updated)."""


class _ServerClock:
    """Server-side times of the runs that GUI updates start (receipt -> worker idle)."""

    def __init__(self, server: Any, wb: Any) -> None:
        from viser import _messages

        self.wb = wb
        self.armed = False
        self.received: float | None = None
        self.received_epoch_s = math.nan
        self.done: float | None = None
        self._lock = threading.Lock()
        # viser's own handler (registered first) has already dispatched the control's callbacks.
        server._websock_server.register_handler(_messages.GuiUpdateMessage, self._on_update)

    def arm(self) -> None:
        with self._lock:
            self.armed, self.received, self.done = True, None, None
            self._submitted = self.wb.worker.submitted

    def _on_update(self, _client_id: Any, _message: Any) -> None:
        with self._lock:
            if not self.armed or self.received is not None:
                return
            self.received = time.perf_counter()
            self.received_epoch_s = time.time()
        threading.Thread(target=self._wait_run, daemon=True).start()

    def _wait_run(self) -> None:
        deadline = time.perf_counter() + 10.0
        while self.wb.worker.submitted == self._submitted and time.perf_counter() < deadline:
            time.sleep(0.0005)
        self.wb.wait_idle(120.0)
        self.done = time.perf_counter()

    def seconds(self) -> float:
        if self.received is None or self.done is None:
            return math.nan
        return self.done - self.received


class PageProbe:
    """A page with :data:`PROBE_JS` and a count of the websocket bytes it receives."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.bytes = 0
        self.frames = 0
        self.last_frame = time.perf_counter()
        page.add_init_script(PROBE_JS)
        page.on("websocket", self._on_websocket)

    def _on_websocket(self, ws: Any) -> None:
        ws.on("framereceived", self._on_frame)

    def _on_frame(self, payload: Any) -> None:
        self.bytes += len(payload)
        self.frames += 1
        self.last_frame = time.perf_counter()

    def wait_quiet(self, quiet_s: float = 0.6, timeout_s: float = 60.0) -> None:
        """Until neither a websocket frame nor a 3D render came for ``quiet_s``."""
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            since_render = self.page.evaluate(
                "() => window.__wbProbe.lastRender === null ? 1e9 : performance.now() - window.__wbProbe.lastRender"
            )
            if time.perf_counter() - self.last_frame >= quiet_s and since_render >= quiet_s * 1000:
                return
            self.page.wait_for_timeout(100)

    def measure(self, marker: str, act: Callable[[], None], timeout_s: float = 120.0) -> dict[str, Any]:
        """Arm the probe for ``marker``, do ``act`` (the control change), wait until settled.

        Returns the page's times (ms, page clock), the websocket bytes and frames until quiet.
        """
        self.wait_quiet()
        self.page.evaluate("m => window.__wbProbe.arm(m)", marker)
        bytes0, frames0 = self.bytes, self.frames
        act()
        try:
            self.page.wait_for_function(
                "() => window.__wbProbe.armed.tSettled !== null", timeout=timeout_s * 1000, polling=100
            )
        except Exception as exc:
            state = self.page.evaluate("() => { const a = window.__wbProbe.armed; return [a.t0, a.tMetrics, a.tRendered]; }")
            shown = [line for line in self.page.evaluate("document.body.innerText").splitlines() if "Perturbation" in line]
            raise RuntimeError(f"the page did not settle on {marker!r} (input, metrics, render times {state}; shown: {shown})") from exc
        result = self.page.evaluate("() => window.__wbProbe.result()")
        self.wait_quiet()
        result["bytes"], result["frames"] = self.bytes - bytes0, self.frames - frames0
        if result["t0"] is None:
            raise RuntimeError(f"the control change for {marker!r} fired no input event in the page")
        return result


def _launcher_workbench(server: Any, scene_id: int, views: tuple[int, ...]) -> Any:
    """The workbench as ``launch.py --scene S --views ...`` builds it (shipped checkpoint, the
    cached MovingCam scene, the analyses and export panels)."""
    from mv6d.data.models import load_object_models
    from mv6d.data.objects import model_info
    from workbench.app import Workbench
    from workbench.launcher import (
        DEFAULT_CHECKPOINT,
        cache_dir,
        dataset_sources,
        load_checkpoint_or_fail,
        serving_threads,
    )
    from workbench.panels import default_panels
    from workbench.pipeline import ScenePipeline

    stores = dataset_sources(None, "movingcam", scene_id)
    store = next(iter(stores.values()))
    store.load(scene_id)  # generates the scene into the cache the first time
    serving_threads()  # as launch.py serves
    model, _ = load_checkpoint_or_fail(DEFAULT_CHECKPOINT)
    models = load_object_models()
    info = model_info(models)
    pipeline = ScenePipeline(model, info)
    return Workbench(
        server, pipeline, models, list(stores.values()), scene_id, views=views,
        extra_panels=default_panels(stores, model, info, DEFAULT_CHECKPOINT, cache_dir()),
    )  # fmt: skip


_SLIDER_THUMB_JS = """(label) => {
  // The slider thumb in the row whose label is `label`.
  const labels = [...document.querySelectorAll('label, p, div')].filter((e) => e.textContent.trim() === label);
  for (const l of labels) {
    let row = l;
    for (let i = 0; i < 6 && row; i++, row = row.parentElement) {
      const thumb = row.querySelector('[role=slider]');
      if (thumb) { thumb.setAttribute('data-wb-thumb', label); return true; }
    }
  }
  return false;
}"""


_SLIDER_TRACK_JS = """(thumb) => {
  // The box of the track the thumb moves on: its nearest ancestor wider than the thumb.
  const t = document.querySelector(thumb);
  t.scrollIntoView({ block: "center" });  // the panel may have scrolled it out of sight
  let e = t.parentElement;
  while (e && e.getBoundingClientRect().width < 4 * t.getBoundingClientRect().width) e = e.parentElement;
  const r = e.getBoundingClientRect();
  return { left: r.left, top: r.top, width: r.width, height: r.height };
}"""


def _run_phase(probe: PageProbe, clock: _ServerClock, wb: Any, kind: str, marker: str, act: Callable[[], None]) -> UpdateTiming:
    clock.arm()
    r = probe.measure(marker, act)
    clock.armed = False
    last = wb.last
    return UpdateTiming(
        kind=kind,
        views=len(last.view_list),
        browser_s=(r["tSettled"] - r["t0"]) / 1000.0,
        metrics_s=(r["tMetrics"] - r["t0"]) / 1000.0,
        to_server_s=clock.received_epoch_s - (r["origin"] + r["t0"]) / 1000.0,
        arrive_s=(r["tMetricsBatch"] - r["t0"]) / 1000.0 if r["tMetricsBatch"] is not None else math.nan,
        server_s=clock.seconds(),
        pipeline_s=last.timings_ms.get("total", math.nan) / 1000.0,
        ws_bytes=int(r["bytes"]),
        ws_frames=int(r["frames"]),
        fused_changed=bool(r["fusedChanged"]),
    )


def browser_updates(
    scene_id: int, steps: int, toggles: int, viewport: tuple[int, int], slider_input: str = "mouse"
) -> list[UpdateTiming]:
    """Control changes in headless Chromium: slider steps with 3 views, view-3 toggles (alternately
    a 4-view and a 3-view run), slider steps with 4 views. The first step is a warm-up (not returned).

    ``slider_input``: "mouse" drags the slider's thumb to the next value; "keys"
    by the right-arrow key on the focused thumb. viser's keyboard camera controls also take the
    arrow keys (the page renders a 3D frame for each press, before the server's answer)."""
    import viser
    from playwright.sync_api import sync_playwright

    executable = shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(executable).exists():
        raise SystemExit("--browser needs Debian's chromium (make test-deps); no browser is downloaded")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = _launcher_workbench(server, scene_id, (0, 1, 2))
    clock = _ServerClock(server, wb)
    timings: list[UpdateTiming] = []
    try:
        if not wb.wait_ready(300):
            raise SystemExit("the first run did not finish in 300 s")
        with tempfile.TemporaryDirectory(prefix="mv6d-bench-chromium-") as profile, sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=executable, headless=True, args=list(CHROMIUM_ARGS),
                viewport={"width": viewport[0], "height": viewport[1]},
            )  # fmt: skip
            try:
                page = context.pages[0] if context.pages else context.new_page()
                probe = PageProbe(page)
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                page.wait_for_function("document.body.innerText.includes('Summary')", timeout=120000, polling=250)
                page.wait_for_function("() => !!(window.__viserMutable && window.__viserMutable.scene)", timeout=60000)
                probe.wait_quiet(1.0)
                if not page.evaluate(_SLIDER_THUMB_JS, "translation sigma (mm)"):
                    raise RuntimeError("no translation-sigma slider in the page")
                view3 = page.get_by_label("view 3", exact=True)

                def slider_step() -> None:
                    # The thumb is found again each time: React may have re-created it.
                    if not page.evaluate(_SLIDER_THUMB_JS, "translation sigma (mm)"):
                        raise RuntimeError("the translation-sigma slider left the page")
                    thumb = "[data-wb-thumb='translation sigma (mm)']"
                    if slider_input == "keys":
                        page.evaluate(f"() => document.querySelector(\"{thumb}\").focus()")
                        page.keyboard.press("ArrowRight")
                        return
                    # A drag of the thumb to where the next step lies (Mantine rounds to the step).
                    handle = wb.controls.sigma_t
                    step_frac = float(handle.step) / (handle.max - handle.min)
                    frac = (float(handle.value) - handle.min) / (handle.max - handle.min)
                    box = page.evaluate(_SLIDER_TRACK_JS, thumb)
                    y = box["top"] + box["height"] / 2
                    page.mouse.move(box["left"] + frac * box["width"], y)
                    page.mouse.down()
                    # A quarter step beyond the next value: a pixel's rounding cannot fall short of it.
                    page.mouse.move(box["left"] + (frac + 1.25 * step_frac) * box["width"], y, steps=2)
                    page.mouse.up()

                def next_sigma_marker() -> str:
                    return f"Perturbation: {float(wb.controls.sigma_t.value) + 0.5:g} mm,"

                def step(kind: str) -> UpdateTiming:
                    if kind == "slider":
                        return _run_phase(probe, clock, wb, kind, next_sigma_marker(), slider_step)
                    views = sorted(set(wb.last.view_list) ^ {3})
                    return _run_phase(probe, clock, wb, kind, f"views {views} ", lambda: view3.click())

                step("slider")  # warm-up: the first update after the page loads
                timings += [step("slider") for _ in range(steps)]
                timings += [step("view toggle") for _ in range(2 * toggles)]
                if 3 not in wb.last.view_list:
                    step("view toggle")
                timings += [step("slider") for _ in range(steps)]
            finally:
                context.close()
    finally:
        wb.close()
        server.stop()
    return timings


def _median(xs: Sequence[float]) -> float:
    xs = [x for x in xs if math.isfinite(x)]
    return statistics.median(xs) if xs else math.nan


def print_browser_table(timings: Sequence[UpdateTiming]) -> None:
    """Medians per change kind and view count (3 and 4 views)."""
    print(f"{'change':<12} {'views':>5} {'n':>3} {'browser s':>10} {'metrics s':>10} {'arrive s':>9} {'to srv s':>8} "
          f"{'server s':>9} {'pipeline s':>10} {'kB/update':>10} {'frames':>6}")  # fmt: skip
    for kind in ("slider", "view toggle"):
        for views in (3, 4):
            rows = [t for t in timings if t.kind == kind and t.views == views]
            if not rows:
                continue
            print(
                f"{kind:<12} {views:>5} {len(rows):>3} {_median([t.browser_s for t in rows]):>10.3f} "
                f"{_median([t.metrics_s for t in rows]):>10.3f} {_median([t.arrive_s for t in rows]):>9.3f} "
                f"{_median([t.to_server_s for t in rows]):>8.3f} "
                f"{_median([t.server_s for t in rows]):>9.3f} {_median([t.pipeline_s for t in rows]):>10.3f} "
                f"{_median([t.ws_bytes for t in rows]) / 1000:>10.1f} {_median([t.ws_frames for t in rows]):>6.0f}"
            )
    unchanged = sum(not t.fused_changed for t in timings)
    if unchanged:
        print(f"warning: {unchanged} of {len(timings)} updates left the fused cloud's buffer unchanged")
    for views in (3, 4):
        rows = [t.browser_s for t in timings if t.views == views]
        goal = 1.0 if views == 3 else 1.5
        if rows:
            med = _median(rows)
            print(f"{views} views, any change -> settled in the browser: median {med:.3f} s (n={len(rows)}; "
                  f"goal <= {goal} s: {'met' if med <= goal else 'NOT met'})")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", type=int, default=42)
    parser.add_argument("--fresh", action="store_true", help="start from an empty cache (the scene is generated)")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--browser", action="store_true", help="measure in headless Chromium (3 and 4 views)")
    parser.add_argument("--steps", type=int, default=8, help="--browser: slider steps per view count")
    parser.add_argument("--toggles", type=int, default=4, help="--browser: view toggles to 4 views (and as many back)")
    parser.add_argument("--viewport", default="1280x800", help="--browser: page size, WIDTHxHEIGHT")
    parser.add_argument("--slider-input", choices=("mouse", "keys"), default="mouse",
                        help="--browser: step the slider by dragging its thumb or by the arrow key")
    args = parser.parse_args()
    if args.browser:
        width, height = (int(x) for x in args.viewport.lower().split("x"))
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        timings = browser_updates(args.scene, args.steps, args.toggles, (width, height), args.slider_input)
        print(f"slider steps by {args.slider_input}")
        print_browser_table(timings)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        return
    with tempfile.TemporaryDirectory(prefix="mv6d-bench-cache-") as tmp:
        ready_s, generated = command_to_ready(args.scene, tmp if args.fresh else None)
        print(f"command to ready (launch.py --scene {args.scene}, views 0,1,2): {ready_s:.2f} s"
              f" (scene generated: {'yes' if generated else 'no'})")  # fmt: skip
        if args.fresh:
            os.environ["MV6D_CACHE"] = tmp  # the slider part reuses the scene just generated
        times = slider_to_metrics(args.scene, args.repeats)
    median = statistics.median(times)
    print(
        f"slider change -> updated metrics, 3 views, cpu checkpoint: median {median:.3f} s "
        f"(min {min(times):.3f}, max {max(times):.3f}, n={len(times)}; goal <= 1.5 s: "
        f"{'met' if median <= 1.5 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
