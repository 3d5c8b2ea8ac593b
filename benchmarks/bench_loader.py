"""Benchmark: time per training sample of ``MultiViewDataset.__getitem__``, split into stages.

Items are ``(scene, view list)`` pairs of the train split of a MovingCam dataset (4 views), built
as the trainer builds them (``--points-per-view`` points per view, RGB augmentation unless
``--no-augment``). For each view count the script reports

- the median and best wall time and the median process CPU time per sample (plain run, no
  profiler; on a shared machine the CPU time is the steadier figure), and
- the stages of a second, profiled run (cProfile timed by process CPU time, so other processes
  do not inflate them; the profiler adds a few per cent): ``load_scene`` (of which PNG decoding, cv2 ``imread`` + ``cvtColor``),
  augmentation, normals, the rest of the fusion (subsampling, back-projection, transforms),
  image conversion, masks/targets (labels, offsets, poses) and the rest of ``__getitem__``.

Stages are found by function name, so the script also measures an older version of the modules
(put it first on ``PYTHONPATH``); stages that version lacks are folded into their caller's
("masks/targets" then includes the image conversion).

Run: ``python benchmarks/bench_loader.py [--data data/mv-ycb-movingcam] [--views 1 4]
[--samples 16] [--points-per-view 1024] [--no-augment] [--threads 1]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time
from pathlib import Path

import torch

from mv6d.data.augment import AugmentConfig
from mv6d.data.dataset import LoaderConfig, MultiViewDataset
from mv6d.data.format import load_split_json
from mv6d.data.models import load_object_models

STAGES: tuple[str, ...] = (
    "load_scene", "png_decode", "augment", "normals", "fusion_rest", "images", "masks_targets", "getitem_rest",
)  # fmt: skip
"""Keys of the stage split; ``png_decode`` is part of ``load_scene``, the others add up."""

NORMAL_FUNCTIONS = ("normals_from_depth", "normals_defined", "normals_at_pixels")
"""Entry points of mv6d/geometry/normals.py that the fusion calls (old and new versions)."""


def _cumulative_ms(stats: pstats.Stats, file_suffix: str, names: tuple[str, ...]) -> float:
    """Summed cumulative time (ms) of the functions ``names`` defined in a file ending in ``file_suffix``."""
    total = 0.0
    for (filename, _, name), (_, _, _, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        if filename.endswith(file_suffix) and name in names:
            total += cumtime
    return total * 1e3


def _builtin_ms(stats: pstats.Stats, names: tuple[str, ...]) -> float:
    """Summed own time (ms) of C functions whose profiler label mentions one of ``names``."""
    total = 0.0
    for (filename, _, label), (_, _, tottime, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        if filename == "~" and any(n in label for n in names):
            total += tottime
    return total * 1e3


def stage_split(stats: pstats.Stats, n_samples: int) -> dict[str, float]:
    """Milliseconds per sample of each of ``STAGES`` from a profile of ``n_samples`` calls."""
    per = 1.0 / n_samples
    getitem = _cumulative_ms(stats, "dataset.py", ("__getitem__",))
    load = _cumulative_ms(stats, "format.py", ("load_scene",))
    build = _cumulative_ms(stats, "dataset.py", ("build_sample",))
    fuse = _cumulative_ms(stats, "fusion.py", ("fuse_views",))
    normals = _cumulative_ms(stats, "normals.py", NORMAL_FUNCTIONS)
    augment = _cumulative_ms(stats, "augment.py", ("augment_rgb",))
    images = _cumulative_ms(stats, "dataset.py", ("_images_tensor",))
    split = {
        "load_scene": load,
        "png_decode": _builtin_ms(stats, ("imread", "cvtColor")),
        "augment": augment,
        "normals": normals,
        "fusion_rest": fuse - normals,
        "images": images,
        "masks_targets": build - fuse - augment - images,
        "getitem_rest": getitem - load - build,
    }
    return {k: v * per for k, v in split.items()}


def bench_loader(
    data: Path, view_count: int, samples: int, points_per_view: int, augment: bool
) -> dict[str, object]:
    """Time ``samples`` items of ``view_count`` views (views ``0..view_count-1``, one per scene).

    Returns:
        ``{"wall_ms", "best_wall_ms", "cpu_ms"}`` per sample (unprofiled; medians but the best),
        ``"profiled_ms"`` (mean CPU time per sample under cProfile) and ``"stages"``
        (``stage_split``).
    """
    models = load_object_models(data / "models")
    cfg = LoaderConfig(points_per_view=points_per_view, augment=AugmentConfig() if augment else None, seed=0)
    scene_ids = load_split_json(data)["train"][: samples + 1]
    if len(scene_ids) < 2:
        raise ValueError(f"{data} has {len(scene_ids)} train scenes; the benchmark needs at least 2")
    ds = MultiViewDataset(data, "train", models, [tuple(range(view_count))], cfg, scene_ids=scene_ids)
    ds[0]  # warm-up: imports, first file reads
    items = range(1, len(ds))
    wall, cpu = [], []
    for i in items:
        start, start_cpu = time.perf_counter(), time.process_time()
        ds[i]
        wall.append((time.perf_counter() - start) * 1e3)
        cpu.append((time.process_time() - start_cpu) * 1e3)
    profiler = cProfile.Profile(time.process_time)
    start = time.process_time()
    profiler.enable()
    for i in items:
        ds[i]
    profiler.disable()
    profiled_ms = (time.process_time() - start) * 1e3 / len(items)
    return {
        "wall_ms": statistics.median(wall),
        "best_wall_ms": min(wall),
        "cpu_ms": statistics.median(cpu),
        "profiled_ms": profiled_ms,
        "stages": stage_split(pstats.Stats(profiler), len(items)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/mv-ycb-movingcam"))
    parser.add_argument("--views", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--samples", type=int, default=16, help="samples timed per view count")
    parser.add_argument("--points-per-view", type=int, default=1024, help="1024: the cpu preset")
    parser.add_argument("--no-augment", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if not (args.data / "split.json").is_file():
        raise SystemExit(f"no dataset at {args.data} (split.json missing); generate one with `mv6d generate`")
    torch.set_num_threads(args.threads)
    import mv6d.data.dataset as dataset_module

    print(f"modules: {Path(dataset_module.__file__).parent.parent}; data: {args.data}; "
          f"{args.points_per_view} points per view; augment: {not args.no_augment}; "
          f"torch threads: {args.threads}; {args.samples} samples per view count")  # fmt: skip
    rows = {v: bench_loader(args.data, v, args.samples, args.points_per_view, not args.no_augment) for v in args.views}
    header = ["views", "wall ms (median)", "wall ms (best)", "cpu ms", "profiled cpu ms", *STAGES]
    print("\n| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for v, r in rows.items():
        stages = r["stages"]
        cells = [f"{r[k]:.1f}" for k in ("wall_ms", "best_wall_ms", "cpu_ms", "profiled_ms")]
        cells += [f"{stages[k]:.1f}" for k in STAGES]
        print(f"| {v} | " + " | ".join(cells) + " |")
    print("\nStages: profiled CPU ms per sample (cumulative); png_decode is part of load_scene.")


if __name__ == "__main__":
    main()
