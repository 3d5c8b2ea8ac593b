"""Benchmark: MV6D network forward (inference) and training-step times, and parameter counts.

The workload is a synthetic batch shaped like the loader's: ``V`` views of 640 x 480 RGB, and
``cfg.points_per_view`` points per view scattered over a 0.6 m wide scene 0.5 to 1.1 m in front
of the camera, each with a random pixel of its view. Times are medians over a few runs after a
warm-up, on ``--threads`` CPU threads (2 by default, the training machine's budget).

- inference: ``model.eval()``, ``torch.no_grad()``, one 3-view sample;
- training step: ``model.train()``, forward + a loss touching every output + backward + Adam
  step, at batch 2 x 3 views.

Run: ``python benchmarks/bench_model.py [--preset cpu] [--threads 2] [--repeats 5] [--profile]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from types import SimpleNamespace

import torch

from mv6d.model import MODEL_PRESETS, MV6DNet, count_parameters, model_config
from mv6d.model.config import ModelConfig

IMAGE_H, IMAGE_W = 480, 640


def synthetic_batch(cfg: ModelConfig, batch_size: int, num_views: int, seed: int = 0) -> SimpleNamespace:
    """A batch with the fields ``MV6DNet.forward`` reads (shapes of ``MultiViewBatch``)."""
    g = torch.Generator().manual_seed(seed)
    N = num_views * cfg.points_per_view
    points = torch.rand(batch_size, N, 3, generator=g) * torch.tensor([0.6, 0.6, 0.6]) + torch.tensor(
        [-0.3, -0.3, 0.5]
    )
    normals = torch.nn.functional.normalize(torch.randn(batch_size, N, 3, generator=g), dim=-1)
    view_index = (
        torch.arange(num_views).repeat_interleave(cfg.points_per_view).expand(batch_size, N).contiguous()
    )
    u = torch.randint(0, IMAGE_W, (batch_size, N), generator=g)
    v = torch.randint(0, IMAGE_H, (batch_size, N), generator=g)
    return SimpleNamespace(
        points=points,
        rgb_points=torch.rand(batch_size, N, 3, generator=g),
        normals=normals,
        view_index=view_index,
        pixel_uv=torch.stack([u, v], dim=-1),
        images=torch.rand(batch_size, num_views, 3, IMAGE_H, IMAGE_W, generator=g),
    )


def _timed(fn, repeats: int) -> dict[str, float]:
    """Median and best wall time, and median process CPU time (all threads), in seconds.

    On a shared machine the wall times of multi-threaded runs inflate when other processes
    hold the cores; the CPU time shows the work itself.
    """
    fn()  # warm-up: oneDNN builds its kernels for each new shape
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return {"median_s": statistics.median(wall), "best_s": min(wall), "cpu_s": statistics.median(cpu)}


def bench_model(preset: str = "cpu", num_threads: int = 2, repeats: int = 5, num_views: int = 3) -> dict:
    """Time inference on one ``num_views``-view sample and one training step at batch 2.

    Returns:
        ``{"inference", "train_step"}`` (each ``{"median_s", "best_s", "cpu_s"}``, see
        ``_timed``), ``"points_per_sample"`` and ``"parameters"``.
    """
    cfg = model_config(preset)
    torch.manual_seed(0)
    model = MV6DNet(cfg)
    previous = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        sample = synthetic_batch(cfg, 1, num_views)
        model.eval()

        def infer() -> None:
            with torch.no_grad():
                model(sample)

        inference = _timed(infer, repeats)

        batch = synthetic_batch(cfg, 2, num_views, seed=1)
        model.train()
        optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)

        def train_step() -> None:
            out = model(batch)
            loss = (
                out.seg_logits.logsumexp(-1).mean()
                + out.centre_offsets.abs().mean()
                + out.keypoint_offsets.abs().mean()
            )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()

        train_step = _timed(train_step, repeats)
    finally:
        torch.set_num_threads(previous)
    return {
        "inference": inference,
        "train_step": train_step,
        "points_per_sample": num_views * cfg.points_per_view,
        "parameters": count_parameters(model),
    }


def parameter_counts() -> dict[str, dict[str, int]]:
    """Trainable parameters of every preset, total and per component."""
    out = {}
    for name, cfg in MODEL_PRESETS.items():
        model = MV6DNet(cfg)
        out[name] = {
            "total": count_parameters(model),
            **{
                part: count_parameters(getattr(model, part))
                for part in ("cnn", "pointnet", "fusion", "heads")
            },
        }
    return out


def profile_forward(preset: str, num_threads: int, num_views: int = 3) -> None:
    """Print the slowest operators of one training-mode forward + backward at batch 2."""
    cfg = model_config(preset)
    model = MV6DNet(cfg).train()
    batch = synthetic_batch(cfg, 2, num_views)
    torch.set_num_threads(num_threads)
    model(batch)
    with torch.profiler.profile() as prof:
        out = model(batch)
        (out.seg_logits.mean() + out.centre_offsets.mean() + out.keypoint_offsets.mean()).backward()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", choices=sorted(MODEL_PRESETS))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="print an operator profile instead")
    args = parser.parse_args()
    if args.profile:
        profile_forward(args.preset, args.threads)
        return
    for name, counts in parameter_counts().items():
        parts = ", ".join(f"{k} {v / 1e6:.3f} M" for k, v in counts.items() if k != "total")
        print(f"preset {name!r}: {counts['total'] / 1e6:.3f} M parameters ({parts})")
    r = bench_model(args.preset, args.threads, args.repeats)
    print(
        f"preset {args.preset!r}, {args.threads} threads, {r['points_per_sample']} points per 3-view sample:"
    )
    for label, key in (
        ("inference, 1 sample x 3 views", "inference"),
        ("training step, 2 x 3 views", "train_step"),
    ):
        t = r[key]
        print(
            f"  {label:31s} median {t['median_s'] * 1e3:7.1f} ms, best {t['best_s'] * 1e3:7.1f} ms "
            f"(CPU time {t['cpu_s'] * 1e3:7.1f} ms)"
        )


if __name__ == "__main__":
    main()
