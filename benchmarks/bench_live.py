"""Live frames from cameras: the rate results keep up with and the frame-to-result latency.

    .venv/bin/python benchmarks/bench_live.py [--frames 20] [--points 2048] [--real-time]

A 3-camera RealSense recording of a rendered FixCam scene (640x480, written with pyrealsense2's
software device, ``mv6d.live.recording``) is played back (as fast as it is read, or with
``--real-time`` at the pace of its timestamps) and every frame that arrives is run through the
workbench's pipeline (the shipped checkpoint, 3 views), as ``launch.py --recording`` does:
frames that arrive while a run is busy coalesce (the newest one runs next). Printed: frames recorded, arrived and run; the achieved result rate; per run the
latency from the frame's arrival (``wait_new`` returning it) to its fitted poses, median and max
(goal: at most 1.0 s). The browser's drawing is not included (``bench_workbench.py --browser``
times that part).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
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
    args = parser.parse_args()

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


if __name__ == "__main__":
    main()
