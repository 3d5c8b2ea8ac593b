"""Benchmark: end-to-end MV6D inference time per view count, stage by stage, and peak memory.

The cpu preset with the shipped checkpoint (``mv6d.train.checkpoint.load_model``) runs on real
MovingCam test scenes (4 views; every scene is read from disk once, before any timing). For 1,
2, 3 and 4 views (the first ``V`` cameras of each scene) one end-to-end run is

1. ``build_sample`` from the loaded scene (fusion, normals, subsampling, targets, image tensors),
2. ``mv6d.inference.run_inference``: the network, segmentation, centre voting (mean shift),
   keypoint voting and the pose fit; its ``trace.timings_ms`` gives each stage, and
   ``"total"`` is the network + pose part.

Times are medians over ``--repeats`` rounds of every scene, after one warm-up run per view count.
Memory: the process's peak resident set so far (``resource.getrusage``; it only grows, and the
view counts run in increasing order), the peak resident set during one extra run (psutil,
sampled every millisecond, where installed), and the peak of the Python and numpy allocations
during that run (``tracemalloc``; torch's CPU tensors are not traced).

Where CUDA is available the same runs are made with the ``paper`` preset (random weights: the
time, not the accuracy, is measured) on the GPU, adding ``torch.cuda.max_memory_allocated``;
sample building stays on the CPU. Without a dataset at ``--data`` two MovingCam scenes are
generated into a temporary folder (the table then says so).

Threads: on a machine whose cores are busy with other work, OpenMP's busy-waiting threads
slow multi-threaded runs many times over; ``OMP_WAIT_POLICY=PASSIVE`` in the environment
(before Python starts) avoids that, and the header line prints the setting.

``--impl both`` runs every scene with the package's PointNet++ index ops (``new``) and with the
earlier ones (``old``, see ``bench_model.pointnet_ops``) in turn, one right after the other, and
prints both tables and the ratios of their medians.

Run: ``python benchmarks/bench_inference.py [--threads 2] [--repeats 5] [--scenes 4]
[--views 1 2 3 4] [--data data/mv-ycb-movingcam] [--no-gpu] [--object-net-passes P]
[--object-refine-steps S] [--points-per-view P] [--impl old|new|both]`` (the object-network
options override ``InferenceConfig``'s defaults, ``--points-per-view`` the checkpoint's).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from bench_model import IMPLS, pointnet_ops  # the sibling script (benchmarks/ is on sys.path)

from mv6d.assets import SHIPPED_CHECKPOINT
from mv6d.data.dataset import LoaderConfig, build_sample
from mv6d.pipeline import inference_loader
from mv6d.data.seeds import sample_seed_sequence
from mv6d.data.format import SceneRecord, load_scene, load_split_json, scene_dir
from mv6d.data.generate import dataset_looks
from mv6d.data.models import DEFAULT_TEXTURES, TEXTURE_SETS, load_object_models
from mv6d.inference import run_inference
from mv6d.pose.voting import TIMING_KEYS, InferenceConfig
from mv6d.model import MV6DNet, model_config
from mv6d.train.checkpoint import load_model
from mv6d.data.objects import ModelInfo, model_info

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
DEFAULT_DATA = REPO / "data" / "mv-ycb-movingcam"
TARGET_3_VIEWS_S = 1.0
"""Goal: a 3-view scene end to end in at most 1 s on the CPU (cpu preset)."""


@dataclass
class ViewCountResult:
    """Timings (ms) and memory (MB) of one view count."""

    views: int
    points: int
    end_to_end_ms: list[float] = field(default_factory=list)
    end_to_end_cpu_ms: list[float] = field(default_factory=list)
    build_ms: list[float] = field(default_factory=list)
    stages_ms: dict[str, list[float]] = field(default_factory=dict)
    peak_rss_so_far_mb: float = 0.0
    peak_rss_run_mb: float | None = None
    traced_peak_mb: float = 0.0
    cuda_peak_mb: float | None = None


def load_scenes(data: Path | None, count: int) -> tuple[list[SceneRecord], str]:
    """``count`` test scenes of ``data`` (all their views), or 2 generated ones if ``data`` is None.

    Returns:
        The scenes and a line saying where they came from.
    """
    if data is not None:
        ids = load_split_json(data)["test"][:count]
        if not ids:
            raise SystemExit(f"{data}/split.json lists no test scenes")
        scenes = [load_scene(scene_dir(data, s), scene_id=s) for s in ids]
        return scenes, f"{len(scenes)} test scenes of {data} (ids {ids})"
    from mv6d.data.generate import generate_dataset

    with tempfile.TemporaryDirectory(prefix="mv6d-bench-") as folder:
        tmp = Path(folder)
        report = generate_dataset("movingcam", [0, 1], tmp, workers=1, progress=False)
        if report.failed:
            raise SystemExit(f"could not generate scenes into {tmp}: {report.failed}")
        scenes = [load_scene(scene_dir(tmp, s), scene_id=s) for s in (0, 1)]
    return scenes, "NO DATASET at the given path: 2 movingcam scenes generated into a temporary folder"


def _peak_rss_during(fn: Callable[[], None]) -> float | None:
    """Peak resident set (MB) while ``fn`` runs, sampled every ms by psutil; None without psutil."""
    try:
        import psutil
    except ImportError:
        return None
    process = psutil.Process()
    peak = process.memory_info().rss
    done = threading.Event()

    def poll() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, process.memory_info().rss)
            time.sleep(0.001)

    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    try:
        fn()
    finally:
        done.set()
        watcher.join()
    return max(peak, process.memory_info().rss) / 2**20


def _max_rss_mb() -> float:
    """Peak resident set of this process so far, MB (Linux reports KiB, macOS bytes)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10


def bench_view_count(
    model: torch.nn.Module,
    scenes: Sequence[SceneRecord],
    views: int,
    points_per_view: int,
    repeats: int,
    info: ModelInfo,
    infer_cfg: InferenceConfig = InferenceConfig(),
    impls: Sequence[str] = ("new",),
) -> dict[str, ViewCountResult]:
    """Time ``repeats`` rounds of end-to-end inference on every scene with views ``0..views-1``.

    Args:
        model: the network, on the device to time (CPU or CUDA).
        scenes: loaded scenes with at least ``views`` views.
        views: view count ``V``.
        points_per_view: the loader's budget (the model preset's ``points_per_view``).
        repeats: rounds over ``scenes``.
        info: object tables (``model_info``): keypoints for the targets and the fit, radii.
        infer_cfg: voting and fitting settings.
        impls: PointNet++ index ops to time (``bench_model.pointnet_ops``), each scene run with
            each in turn.

    Returns:
        One result per impl.
    """
    # with the colour cloud the run chain adds where the colour check runs
    loader_cfg = inference_loader(LoaderConfig(points_per_view=points_per_view), infer_cfg, bool(info.appearance))
    device = next(model.parameters()).device
    view_list = tuple(range(views))

    def once(scene: SceneRecord) -> tuple[float, float, float, dict[str, float]]:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start, start_cpu = time.perf_counter(), time.process_time()
        sample = build_sample(scene, view_list, info.keypoints, loader_cfg, sample_seed_sequence(0, 0, scene.scene_id, view_list))
        built = time.perf_counter()
        trace = run_inference(
            model, sample, info.keypoints, info.radius_m, infer_cfg, T_world_ref=scene.T_world_cam[view_list[0]],
            appearance=info.appearance,
        )
        end = time.perf_counter()  # run_inference synchronises CUDA before its last timestamp
        cpu_ms = (time.process_time() - start_cpu) * 1e3
        return (end - start) * 1e3, cpu_ms, (built - start) * 1e3, trace.timings_ms

    results = {impl: ViewCountResult(views=views, points=views * points_per_view) for impl in impls}
    for impl in impls:
        with pointnet_ops(impl):
            once(scenes[0])  # warm-up: kernels for the new shapes, first-touch of buffers
    for _ in range(repeats):
        for scene in scenes:
            for impl, result in results.items():
                with pointnet_ops(impl):
                    total_ms, cpu_ms, build_ms, stages = once(scene)
                result.end_to_end_ms.append(total_ms)
                result.end_to_end_cpu_ms.append(cpu_ms)
                result.build_ms.append(build_ms)
                for key, value in stages.items():
                    result.stages_ms.setdefault(key, []).append(value)
    for impl, result in results.items():
        with pointnet_ops(impl):
            result.peak_rss_so_far_mb = _max_rss_mb()
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            result.peak_rss_run_mb = _peak_rss_during(lambda: once(scenes[0]))
            if device.type == "cuda":
                result.cuda_peak_mb = torch.cuda.max_memory_allocated(device) / 2**20
            tracemalloc.start()
            try:
                once(scenes[0])
                result.traced_peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
            finally:
                tracemalloc.stop()
    return results


def print_ratios(old: Sequence[ViewCountResult], new: Sequence[ViewCountResult]) -> None:
    """Old over new median, end to end and per stage, one line per view count."""
    print("\nold / new (medians):")
    for o, n in zip(old, new):
        a, b = statistics.median(o.end_to_end_ms), statistics.median(n.end_to_end_ms)
        parts = [
            f"end to end {a:.0f} / {b:.0f} ms = {a / b:.2f}x",
            f"CPU {statistics.median(o.end_to_end_cpu_ms) / statistics.median(n.end_to_end_cpu_ms):.2f}x",
        ]
        for key in ("network", "centre_voting", "keypoint_voting"):
            if key in o.stages_ms and key in n.stages_ms:
                a, b = statistics.median(o.stages_ms[key]), statistics.median(n.stages_ms[key])
                parts.append(f"{key} {a:.0f} / {b:.0f} ms = {a / b:.2f}x")
        print(f"  {o.views} views: " + ", ".join(parts))


def print_table(title: str, results: Sequence[ViewCountResult]) -> None:
    """Markdown table of median times (ms) and memory (MB), one row per view count."""
    stage_keys = [k for k in TIMING_KEYS if any(k in r.stages_ms for r in results)]
    cuda = any(r.cuda_peak_mb is not None for r in results)
    header = ["views", "points", "end-to-end ms", "end-to-end CPU ms", "build_sample ms"]
    header += [f"{k} ms" for k in stage_keys]
    header += ["peak RSS so far MB", "peak RSS in run MB", "tracemalloc peak MB"] + (["CUDA peak MB"] if cuda else [])
    print(f"\n{title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in results:
        cells = [str(r.views), str(r.points)]
        cells += [f"{statistics.median(x):.0f}" for x in (r.end_to_end_ms, r.end_to_end_cpu_ms, r.build_ms)]
        cells += [f"{statistics.median(r.stages_ms[k]):.1f}" if k in r.stages_ms else "-" for k in stage_keys]
        cells += [
            f"{r.peak_rss_so_far_mb:.0f}",
            f"{r.peak_rss_run_mb:.0f}" if r.peak_rss_run_mb is not None else "n/a (no psutil)",
            f"{r.traced_peak_mb:.1f}",
        ]
        if cuda:
            cells.append(f"{r.cuda_peak_mb:.0f}" if r.cuda_peak_mb is not None else "-")
        print("| " + " | ".join(cells) + " |")
    print(
        "\nend-to-end = build_sample + run_inference, wall clock (median over scenes x repeats); CPU ms = "
        "process CPU time of the same runs, all threads (on a shared machine the steadier figure); "
        "'total' = the network + pose stages as trace.timings_ms reports them."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--repeats", type=int, default=5, help="rounds over the scenes per view count")
    parser.add_argument("--scenes", type=int, default=4, help="test scenes per round")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--no-gpu", action="store_true", help="skip the paper preset on CUDA")
    parser.add_argument("--object-net-passes", type=int, default=None, help="default: InferenceConfig's")
    parser.add_argument("--object-refine-steps", type=int, default=None, help="default: InferenceConfig's")
    parser.add_argument("--no-colour-twins", action="store_true", help="InferenceConfig.colour_twins off")
    parser.add_argument("--points-per-view", type=int, default=None, help="default: the checkpoint's")
    parser.add_argument("--impl", default="new", choices=(*IMPLS, "both"), help="PointNet++ index ops")
    args = parser.parse_args()
    impls = IMPLS if args.impl == "both" else (args.impl,)
    if args.threads < 1 or args.repeats < 1 or args.scenes < 1:
        raise SystemExit("--threads, --repeats and --scenes must be >= 1")
    if args.points_per_view is not None and args.points_per_view < 1:
        raise SystemExit(f"--points-per-view must be >= 1, got {args.points_per_view}")
    if any(v < 1 or v > 4 for v in args.views):
        raise SystemExit(f"--views must lie in 1..4 (MovingCam has 4 cameras), got {args.views}")
    overrides = {
        k: v for k in ("object_net_passes", "object_refine_steps") if (v := getattr(args, k)) is not None
    }
    if args.no_colour_twins:
        overrides["colour_twins"] = False
    try:
        infer_cfg = InferenceConfig(**overrides)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    torch.set_num_threads(args.threads)
    data = args.data if (args.data / "split.json").is_file() else None
    scenes, origin = load_scenes(data, args.scenes)
    if max(args.views) > min(s.num_views for s in scenes):
        raise SystemExit(f"the scenes have fewer than {max(args.views)} views")
    model, cfg = load_model(args.checkpoint)
    # The colours the scenes show: their dataset's render models (generated ones: the default set's).
    looks = dataset_looks(data) if data is not None else load_object_models(TEXTURE_SETS[DEFAULT_TEXTURES])
    info = model_info(load_object_models(), looks=looks)
    print(
        f"cpu preset, checkpoint {args.checkpoint.name}; {origin}; torch {torch.__version__}, "
        f"{args.threads} CPU thread(s), OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}; "
        f"{args.repeats} repeats; object network passes {infer_cfg.object_net_passes}, refiner steps "
        f"{infer_cfg.object_refine_steps}; baseline RSS {_max_rss_mb():.0f} MB"
    )
    ppv = args.points_per_view or cfg.inference_points
    per_views = [bench_view_count(model, scenes, v, ppv, args.repeats, info, infer_cfg, impls) for v in sorted(args.views)]
    for impl in impls:
        print_table(f"CPU, cpu preset ({ppv} points per view), {impl} PointNet++ ops", [r[impl] for r in per_views])
    if len(impls) == 2:
        print_ratios([r["old"] for r in per_views], [r["new"] for r in per_views])
    cpu_results = [r[impls[-1]] for r in per_views]
    three = [r for r in cpu_results if r.views == 3]
    if three:
        median_s = statistics.median(three[0].end_to_end_ms) / 1e3
        verdict = "meets" if median_s <= TARGET_3_VIEWS_S else "MISSES"
        print(f"\n3 views: {median_s:.2f} s end to end, {verdict} the goal of <= {TARGET_3_VIEWS_S:.1f} s.")

    if args.no_gpu or not torch.cuda.is_available():
        print("\nGPU: " + ("skipped (--no-gpu)." if args.no_gpu else "CUDA is not available; no GPU times."))
        return
    device = torch.device("cuda")
    paper = model_config("paper")
    torch.manual_seed(0)
    gpu_model = MV6DNet(paper).to(device).eval()
    gpu_results = [
        bench_view_count(gpu_model, scenes, v, paper.points_per_view, args.repeats, info, infer_cfg)["new"]
        for v in sorted(args.views)
    ]
    print_table(
        f"GPU ({torch.cuda.get_device_name(device)}), paper preset, random weights "
        f"({paper.points_per_view} points per view; build_sample on the CPU)",
        gpu_results,
    )


if __name__ == "__main__":
    main()
