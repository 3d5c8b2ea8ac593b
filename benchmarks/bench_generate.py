"""Speed of synthetic scene generation (``synthesize_scene`` only, no disk writing); printed.

Usage: ``python benchmarks/bench_generate.py [rig] [n] [--no-msaa]`` (defaults: fixcam 5). One process:
a warm-up scene first (collision hulls, mesh uploads and the OpenGL start happen once per
worker), then ``n`` scenes timed stage by stage.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from mv6d.data.models import load_object_models
from mv6d.data.synth.render import SceneRenderer
from mv6d.data.synth.rigs import RIGS
from mv6d.data.synth.scene import synthesize_scene


def bench_generate(rig: str = "fixcam", n: int = 5, msaa: bool = True) -> dict:
    """Time ``n`` scenes of ``rig`` after one warm-up scene; return the figures printed.

    ``msaa=False`` renders without multisampling (``SceneRenderer(msaa=False)``).
    """
    if rig not in RIGS:
        raise ValueError(f"rig must be one of {sorted(RIGS)}, got {rig!r}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    models = load_object_models()
    renderer = SceneRenderer(msaa=msaa)
    start = time.perf_counter()
    warm = synthesize_scene(rig, 10_000, models, renderer=renderer)  # an id outside the timed ones
    warm_s = time.perf_counter() - start
    stages: dict[str, list[float]] = {"physics": [], "environment": [], "render": []}
    totals = []
    for scene_id in range(n):
        start = time.perf_counter()
        sample = synthesize_scene(rig, scene_id, models, renderer=renderer)
        totals.append(time.perf_counter() - start)
        for key in stages:
            stages[key].append(sample.timings_s[key])
    views = warm.num_views
    result = {
        "rig": rig,
        "msaa": msaa,
        "scenes": n,
        "views_per_scene": views,
        "warmup_scene_s": warm_s,
        "physics_s_per_scene": float(np.mean(stages["physics"])),
        "physics_s_max": float(np.max(stages["physics"])),
        "environment_s_per_scene": float(np.mean(stages["environment"])),
        "render_s_per_view": float(np.mean(stages["render"])) / views,
        "scene_s": float(np.mean(totals)),
        "scenes_per_minute": 60.0 / float(np.mean(totals)),
    }
    print(
        f"{rig}: {n} scenes x {views} views, one process, msaa={msaa} (warm-up scene {warm_s:.1f} s)\n"
        f"  physics      {result['physics_s_per_scene']:.2f} s/scene (max {result['physics_s_max']:.2f})\n"
        f"  environment  {result['environment_s_per_scene']:.2f} s/scene\n"
        f"  render       {result['render_s_per_view']:.3f} s/view\n"
        f"  end to end   {result['scene_s']:.2f} s/scene = {result['scenes_per_minute']:.1f} scenes/min"
    )
    renderer.close()
    return result


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--no-msaa"]
    bench_generate(args[0] if args else "fixcam", int(args[1]) if len(args) > 1 else 5, msaa="--no-msaa" not in sys.argv)
