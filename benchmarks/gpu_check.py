"""GPU check: training-step rate and peak memory of a preset (bf16 autocast off and on), and its
inference time per view count beside SyMFM6D's V100 times. Run by ``scripts/gpu_check.sh``.

Workload: synthetic, so that no dataset or renderer is needed and the loader's CPU work stays out
of the figures. The network inputs are ``bench_model.synthetic_batch`` (640 x 480 images,
``points_per_view`` random points per view); training targets are random labels (half of the
points background) and offsets of a few centimetres.

- training: ``TrainConfig``'s step as ``mv6d.train.trainer`` runs it (forward under the trainer's
  autocast, ``loss_dict`` in float32, backward, Adam), reading the loss back every step as the
  trainer's finiteness check does; ``--steps`` timed after ``--warmup``, per AMP setting, at
  ``--batch`` samples of ``--train-views`` views. ``--max-train-s`` cuts a setting short (the
  steps done are reported) so that the whole check keeps to its time budget.
- inference: ``mv6d.inference.run_inference`` (network, segmentation, centre and keypoint voting,
  pose fit) on one sample already on the device, wall time between ``torch.cuda.synchronize``
  calls, median of ``--runs`` after ``--warmup``. The weights are random (no trained checkpoint
  of the preset is needed for a time), so the segmentation scatters every class over the cloud
  and all of them are voted for: ``objects_found`` says how many poses were fitted.

Run: ``python benchmarks/gpu_check.py [--device cuda] [--preset paper] [--steps 300]
[--views 1 3 5] [--amp none bf16] [--json gpu_check.json]``; CPU smoke run:
``python benchmarks/gpu_check.py --device cpu --steps 3 --warmup 1 --runs 1 --views 1 --train-views 1``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import torch
from bench_model import synthetic_batch  # the sibling script (benchmarks/ is on sys.path)

from mv6d.data.dataset import MultiViewBatch
from mv6d.data.models import load_object_models
from mv6d.data.objects import ModelInfo, model_info
from mv6d.inference import run_inference
from mv6d.model import MODEL_PRESETS, MV6DNet
from mv6d.model.config import ModelConfig
from mv6d.pose.voting import InferenceConfig
from mv6d.train.loss import loss_dict
from mv6d.train.trainer import _autocast, network_config_for

SYMFM6D_V100_MS = {1: 60.0, 3: 163.0, 5: 266.0}
"""SyMFM6D's inference times on a V100 for 1 / 3 / 5 views (the reference anchor)."""


def synthetic_multiview_batch(cfg: ModelConfig, batch_size: int, num_views: int, seed: int = 0) -> MultiViewBatch:
    """``bench_model.synthetic_batch`` as a ``MultiViewBatch`` with random targets (for the loss)."""
    inputs = synthetic_batch(cfg, batch_size, num_views, seed)
    g = torch.Generator().manual_seed(seed + 1)
    B, N = inputs.points.shape[:2]
    labels = torch.randint(1, cfg.num_classes, (B, N), generator=g)
    labels[torch.rand(B, N, generator=g) < 0.5] = 0
    eye = torch.eye(4).expand(B, num_views, 4, 4).contiguous()
    return MultiViewBatch(
        **vars(inputs),
        labels=labels,
        instance=torch.where(labels > 0, 0, -1),  # all foreground on the one padded object
        centre_offsets=0.03 * torch.randn(B, N, 3, generator=g),
        keypoint_offsets=0.05 * torch.randn(B, N, cfg.num_keypoints, 3, generator=g),
        T_ref_obj=torch.eye(4).expand(B, 1, 4, 4).contiguous(),
        obj_ids=torch.zeros(B, 1, dtype=torch.int64),
        visible=torch.zeros(B, 1, dtype=torch.bool),
        T_ref_cam=eye,
        T_ref_cam_true=eye.clone(),
        scene_ids=[0] * B,
        view_lists=[tuple(range(num_views))] * B,
    )


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mb(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None


def bench_training(
    cfg: ModelConfig, device: torch.device, amp: str, steps: int, warmup: int, batch_size: int,
    num_views: int, max_seconds: float,
) -> dict:
    """Steps per second and peak memory of ``steps`` training steps (fresh model, same seed)."""
    torch.manual_seed(0)
    model = MV6DNet(cfg).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    autocast = _autocast(device, amp)
    batch = synthetic_multiview_batch(cfg, batch_size, num_views, seed=1).to(device)

    def step() -> float:
        with autocast:
            output = model(batch)
        losses = loss_dict(output, batch)  # float32, outside autocast, as in the trainer
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        return float(losses["total"].detach())  # a host sync per step, like the trainer's finiteness check

    _reset_peak(device)
    for _ in range(warmup):  # cuDNN / oneDNN pick their kernels for the new shapes
        step()
    _sync(device)
    done, loss, start = 0, math.nan, time.perf_counter()
    while done < steps and time.perf_counter() - start < max_seconds:
        loss = step()
        done += 1
    _sync(device)
    elapsed = time.perf_counter() - start
    return {
        "amp": amp, "steps": done, "steps_asked": steps, "seconds": elapsed, "steps_per_s": done / elapsed,
        "peak_mem_mb": _peak_mb(device), "final_loss": loss, "loss_finite": math.isfinite(loss),
        "batch_size": batch_size, "views": num_views, "points_per_sample": num_views * cfg.points_per_view,
    }  # fmt: skip


def bench_inference(
    model: torch.nn.Module, cfg: ModelConfig, info: ModelInfo, device: torch.device, num_views: int, runs: int,
    warmup: int,
) -> dict:
    """Median wall time (ms) of ``run_inference`` on one ``num_views``-view sample, and its stages."""
    batch = synthetic_multiview_batch(cfg, 1, num_views, seed=2).to(device)  # the copy stays out of the time
    infer_cfg = InferenceConfig()

    def once() -> tuple[float, dict[str, float], int]:
        _sync(device)
        start = time.perf_counter()
        trace = run_inference(model, batch, info.keypoints, info.radius_m, infer_cfg, appearance=info.appearance)
        _sync(device)
        found = sum(o.found for o in trace.objects.values())
        return (time.perf_counter() - start) * 1e3, trace.timings_ms, found

    for _ in range(warmup):
        once()
    _reset_peak(device)
    wall, stages, found = [], {}, 0
    for _ in range(runs):
        ms, timings, found = once()
        wall.append(ms)
        for key, value in timings.items():
            stages.setdefault(key, []).append(value)
    return {
        "views": num_views, "points": num_views * cfg.points_per_view, "runs": runs,
        "median_ms": statistics.median(wall), "min_ms": min(wall),
        "stages_median_ms": {k: statistics.median(v) for k, v in stages.items()},
        "objects_found": found, "peak_mem_mb": _peak_mb(device),
        "symfm6d_v100_ms": SYMFM6D_V100_MS.get(num_views),
    }  # fmt: skip


def _mb(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda, cuda:N or cpu (the CPU for a smoke run)")
    parser.add_argument("--preset", default="paper", choices=sorted(MODEL_PRESETS))
    parser.add_argument("--steps", type=int, default=300, help="timed training steps per AMP setting (0: no training)")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps / runs first (inference: at most 3)")
    parser.add_argument("--max-train-s", type=float, default=100.0, help="cut a setting's timed steps short after this")
    parser.add_argument("--batch", type=int, default=2, help="training samples per batch (TrainConfig.base_batch_size)")
    parser.add_argument("--train-views", type=int, default=3)
    parser.add_argument("--amp", nargs="+", default=["none", "bf16"], choices=["none", "bf16", "fp16"])
    parser.add_argument("--views", type=int, nargs="+", default=[1, 3, 5], help="inference view counts")
    parser.add_argument("--runs", type=int, default=20, help="timed inference runs per view count")
    parser.add_argument("--json", type=Path, default=Path("gpu_check.json"))
    parser.add_argument("--extra", default="{}", help="a JSON object merged into the output (the shell's test result)")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"gpu_check: --device {args.device} asks for CUDA, but torch {torch.__version__} sees no CUDA device")
    if min(args.batch, args.train_views, args.runs, *args.views) < 1 or min(args.steps, args.warmup) < 0:
        raise SystemExit("gpu_check: --batch, --train-views, --runs and --views must be >= 1, --steps and --warmup >= 0")

    models = load_object_models()  # the project's 11 objects: classes, keypoints and radii
    cfg = network_config_for(args.preset, [m.obj_id for m in models])  # the trainer's class table
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    result = {
        "device": name, "torch": torch.__version__, "cuda": torch.version.cuda, "preset": args.preset,
        "points_per_view": cfg.points_per_view, **json.loads(args.extra), "training": [], "inference": [],
    }  # fmt: skip
    print(f"{name}, torch {torch.__version__} (CUDA {torch.version.cuda}), preset {args.preset!r}, "
          f"{cfg.points_per_view} points per view, synthetic inputs")  # fmt: skip

    if args.steps:
        print(f"\ntraining, batch {args.batch} x {args.train_views} views, {args.steps} steps after {args.warmup} warm-up:")
    for amp in args.amp if args.steps else ():
        r = bench_training(cfg, device, amp, args.steps, args.warmup, args.batch, args.train_views, args.max_train_s)
        result["training"].append(r)
        cut = "" if r["steps"] == args.steps else f" (cut at {r['steps']} steps by --max-train-s)"
        print(f"  amp {amp:4s}: {r['steps_per_s']:6.2f} steps/s, peak {_mb(r['peak_mem_mb'])} MB, "
              f"final loss {r['final_loss']:.3f}{cut}")  # fmt: skip
        if device.type == "cuda":
            torch.cuda.empty_cache()  # each setting's peak from its own allocations

    print(f"\ninference (run_inference, random weights), median of {args.runs} after {min(args.warmup, 3)} warm-up:\n")
    print("| views | points | ours ms | network ms | voting + fit ms | objects fitted | peak MB | SyMFM6D V100 ms |")
    print("|---|---|---|---|---|---|---|---|")
    info = model_info(models)
    torch.manual_seed(0)
    model = MV6DNet(cfg).to(device).eval()
    for v in args.views:
        r = bench_inference(model, cfg, info, device, v, args.runs, min(args.warmup, 3))
        result["inference"].append(r)
        net = r["stages_median_ms"].get("network", math.nan)
        ref = r["symfm6d_v100_ms"]
        print(f"| {v} | {r['points']} | {r['median_ms']:.0f} | {net:.0f} | {r['median_ms'] - net:.0f} | "
              f"{r['objects_found']} | {_mb(r['peak_mem_mb'])} | {'-' if ref is None else f'{ref:.0f}'} |")  # fmt: skip

    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nfigures written to {args.json}")


if __name__ == "__main__":
    main()
