"""Live frames from cameras: the rate results keep up with and the frame-to-result latency.

    .venv/bin/python benchmarks/bench_live.py [--frames 20] [--points 2048] [--real-time]
    .venv/bin/python benchmarks/bench_live.py --browser [--frames 16] [--fps 1]

A 3-camera RealSense recording of a rendered FixCam scene (640x480, written with pyrealsense2's
software device, ``mv6d.live.recording``) is played back (as fast as it is read, or with
``--real-time`` at the pace of its timestamps) and every frame that arrives is run through the
workbench's pipeline (the shipped checkpoint, 3 views), as ``launch.py --recording`` does:
frames that arrive while a run is busy coalesce (the newest one runs next). Printed: frames recorded, arrived and run; the achieved result rate; per run the
latency from the frame's arrival (``wait_new`` returning it) to its fitted poses, median and max
(goal: at most 1.0 s). The browser's drawing is not included here.

``--browser``: as a person sees it. The workbench as ``launch.py --recording DIR --real-time``
builds it (in this process, its torch threads) plays the recording at its pace to one headless
Chromium page (Debian's ``chromium``); per frame, from its arrival at the feed (``wait_new``
returning it, wall clock) to the page showing its metrics and rendering the scene after them
(a MutationObserver and three.js's ``onAfterRender`` in the page, wall clock of the same
machine). Frames that arrive before the page has drawn the first one are not counted; frames
that coalesce (a newer one arrived while a run was busy) are counted as skipped.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mv6d.assets import SHIPPED_CHECKPOINT  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--fps", type=int, default=2, help="recorded frame rate (the cameras' pace)")
    parser.add_argument("--points", type=int, default=None, help="points per view (default: the checkpoint's)")
    parser.add_argument("--real-time", action="store_true", help="play at the recorded pace (default: as fast as read)")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--browser", action="store_true", help="time frame arrival -> drawn in headless Chromium")
    args = parser.parse_args()
    if args.browser:
        browser_latencies(args.frames, args.fps, args.checkpoint)
        return

    import torch

    from mv6d.data.models import load_object_models
    from mv6d.data.objects import model_info
    from mv6d.data.synth.render import SceneRenderer
    from mv6d.data.synth.scene import synthesize_scene
    from mv6d.live.recording import RecordingSource, write_recording
    from mv6d.train.checkpoint import load_model
    from workbench.pipeline import ScenePipeline

    torch.set_num_threads(max(1, torch.get_num_threads()))
    models = load_object_models()
    with SceneRenderer() as renderer:
        scene = synthesize_scene("fixcam", 9, models, renderer=renderer).to_record()
    model, _ = load_model(args.checkpoint)
    pipeline = ScenePipeline(model, model_info(models), points_per_view=args.points)
    with tempfile.TemporaryDirectory() as tmp:
        write_recording(Path(tmp) / "rec", [scene] * args.frames, serials=["cam-a", "cam-b", "cam-c"], fps=args.fps)
        pipeline.set_scene(scene)  # warm-up: the first run pays for lazy imports and allocations
        pipeline.run((0, 1, 2))
        source = RecordingSource(Path(tmp) / "rec", real_time=args.real_time)
        latencies, stages, arrived, started = [], [], 0, time.perf_counter()
        try:
            while True:
                frame_id = source.wait_new(5.0)
                if frame_id is None:
                    break
                t0 = time.perf_counter()
                arrived += 1
                newest = source.frame_ids()[-1]  # coalesce: run the newest frame
                pipeline.set_scene(source.load(newest))
                run = pipeline.run((0, 1, 2))
                latencies.append(time.perf_counter() - t0)
                stages.append(run.timings_ms)
        finally:
            source.close()
        elapsed = time.perf_counter() - started
    ran = len(latencies)
    print(f"checkpoint {args.checkpoint.name}, {pipeline.loader_cfg.points_per_view} points per view, 3 views, "
          f"torch threads {torch.get_num_threads()}")
    print(f"recorded {args.frames} frames at {args.fps} fps; arrived {arrived}, run {ran}")
    print(f"achieved {ran / elapsed:.2f} results/s over {elapsed:.1f} s")
    print(f"frame arrival -> poses: median {statistics.median(latencies):.3f} s, max {max(latencies):.3f} s (goal <= 1.0 s)")
    keys = [k for k in stages[0] if k != "total"]
    print("median stage times (ms): " + ", ".join(f"{k} {statistics.median(t[k] for t in stages):.0f}" for k in keys))


PAGE_JS = r"""
(() => {
  // For every frame K whose metrics ("Scene K, views ...") the page shows: when the text appeared
  // and when the scene was next rendered (epoch ms).
  const seen = {}, drawn = {};
  window.__liveProbe = { seen, drawn };
  const now = () => performance.timeOrigin + performance.now();
  new MutationObserver(() => {
    const m = /Scene (\d+), views/.exec(document.body.textContent);
    if (m && !(m[1] in seen)) seen[m[1]] = now();
  }).observe(document, { subtree: true, childList: true, characterData: true });
  const hook = () => {
    const scene = window.__viserMutable && window.__viserMutable.scene;
    if (!scene || scene.__liveHooked) return;
    scene.__liveHooked = true;
    const previous = scene.onAfterRender;
    scene.onAfterRender = function (...args) {
      for (const k in seen) if (!(k in drawn) && now() > seen[k]) drawn[k] = now();
      return previous.apply(this, args);
    };
  };
  setInterval(hook, 50);
})();
"""


def browser_latencies(frames: int, fps: int, checkpoint: Path) -> None:
    """Play a recording to headless Chromium (module docstring) and print the latencies."""
    import shutil

    import viser
    from bench_workbench import CHROMIUM_ARGS  # the sibling script
    from playwright.sync_api import sync_playwright

    from mv6d.data.models import load_object_models
    from mv6d.data.objects import model_info
    from mv6d.data.synth.render import SceneRenderer
    from mv6d.data.synth.scene import synthesize_scene
    from mv6d.live.recording import RecordingSource, write_recording
    from workbench.app import Workbench
    from workbench.launcher import load_checkpoint_or_fail, serving_threads
    from workbench.live import FolderFeed
    from workbench.pipeline import ScenePipeline

    executable = shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(executable).exists():
        raise SystemExit("--browser needs Debian's chromium (make test-deps); no browser is downloaded")
    models = load_object_models()
    with SceneRenderer() as renderer:
        scene = synthesize_scene("fixcam", 9, models, renderer=renderer).to_record()
    serving_threads()  # as launch.py serves
    model, _ = load_checkpoint_or_fail(checkpoint)
    pipeline = ScenePipeline(model, model_info(models))
    arrived: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        write_recording(Path(tmp) / "rec", [scene] * frames, serials=["cam-a", "cam-b", "cam-c"], fps=fps)
        # Read as fast as asked for (the source reads a frame when the feed asks for one), paced
        # here at FPS once the page has drawn the first frame: the cameras' rate.
        source = RecordingSource(Path(tmp) / "rec", real_time=False)
        wait_new = source.wait_new
        go = threading.Event()
        next_s = [0.0]

        def timed_wait_new(timeout_s: float) -> int | None:
            start = time.time()
            if not go.is_set() and first is not None:
                go.wait(timeout_s)
                return None
            pause = next_s[0] - time.time()
            if pause > 0:
                if pause > timeout_s:
                    time.sleep(timeout_s)
                    return None
                time.sleep(pause)
            frame_id = wait_new(max(0.01, timeout_s - (time.time() - start)))
            if frame_id is not None:
                arrived[frame_id] = time.time()
                next_s[0] = arrived[frame_id] + 1.0 / fps
            return frame_id

        source.wait_new = timed_wait_new  # type: ignore[method-assign]
        first: int | None = None
        while first is None:
            first = source.wait_new(1.0)
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        wb = Workbench(server, pipeline, models, source, first, views=(0, 1, 2))
        FolderFeed(wb, source)
        try:
            with tempfile.TemporaryDirectory(prefix="mv6d-bench-chromium-") as profile, sync_playwright() as p:
                context = p.chromium.launch_persistent_context(
                    profile, executable_path=executable, headless=True, args=list(CHROMIUM_ARGS),
                    viewport={"width": 1280, "height": 800},
                )  # fmt: skip
                page = context.pages[0] if context.pages else context.new_page()
                page.add_init_script(PAGE_JS)
                page.goto(f"http://127.0.0.1:{server.get_port()}")
                page.wait_for_function("Object.keys(window.__liveProbe.drawn).length > 0", timeout=180000, polling=250)
                ready = time.time()
                go.set()
                deadline = time.time() + frames / fps + 30
                while time.time() < deadline and (not arrived or max(arrived) < frames - 1 or wb.busy):
                    page.wait_for_timeout(250)
                page.wait_for_timeout(2000)
                seen = {int(k): v / 1000 for k, v in page.evaluate("window.__liveProbe.seen").items()}
                drawn = {int(k): v / 1000 for k, v in page.evaluate("window.__liveProbe.drawn").items()}
                context.close()
        finally:
            wb.close()
    counted = [k for k, t in arrived.items() if t > ready]
    shown = [k for k in counted if k in drawn]
    if not shown:
        raise SystemExit(f"no frame arriving after the page was ready was drawn ({len(counted)} arrived)")
    to_metrics = [seen[k] - arrived[k] for k in shown]
    to_drawn = [drawn[k] - arrived[k] for k in shown]
    span = max(drawn[k] for k in shown) - min(drawn[k] for k in shown)
    print(f"checkpoint {checkpoint.name}, {pipeline.loader_cfg.points_per_view} points per view, 3 views; "
          f"recording of {frames} frames at {fps} fps played at its pace to headless Chromium")
    print(f"frames after the page was ready: {len(counted)} arrived, {len(shown)} drawn, {len(counted) - len(shown)} skipped (coalesced)")
    if len(shown) > 1 and span > 0:
        print(f"results drawn at {(len(shown) - 1) / span:.2f}/s")
    print(f"frame arrival -> its metrics in the page: median {statistics.median(to_metrics):.3f} s, max {max(to_metrics):.3f} s")
    print(f"frame arrival -> drawn (the scene rendered after): median {statistics.median(to_drawn):.3f} s, "
          f"max {max(to_drawn):.3f} s (goal <= 1.0 s)")


if __name__ == "__main__":
    main()
