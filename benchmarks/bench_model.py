"""Benchmark: MV6D network forward (inference) and training-step times, and parameter counts.

The workload is a synthetic batch shaped like the loader's: ``V`` views of 640 x 480 RGB, and
``cfg.points_per_view`` points per view scattered over a 0.6 m wide scene 0.5 to 1.1 m in front
of the camera, each with a random pixel of its view. Times are medians over a few runs after a
warm-up, on ``--threads`` CPU threads (2 by default, the training machine's budget).

- inference: ``model.eval()``, ``torch.no_grad()``, one 3-view sample;
- training step: ``model.train()``, forward + a loss touching every output + backward + Adam
  step, at batch 2 x 3 views.

``--impl both`` times the PointNet++ index ops of the package (``new``) against the earlier
dense torch ops (``old``: :func:`pointnet_ops`) in one run, alternating them repeat by repeat,
and prints the ratio; ``--points-per-view`` overrides the preset's.

Run: ``python benchmarks/bench_model.py [--preset cpu] [--threads 2] [--repeats 5] [--profile]
[--impl old|new|both] [--points-per-view P] [--ops] [--amp bf16]``; ``--amp bf16`` runs the training step
under CPU bf16 autocast (as ``mv6d train --amp bf16``); ``--ops`` times each CPU op alone
(farthest point sampling, ball query, three nearest neighbours, the centre voting's mean shift,
and in eval mode the heads, an object network's point MLP and the colour score), the earlier
form beside the current one, at 3 views x 2,048 points.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from mv6d.model import MODEL_PRESETS, MV6DNet, channels_last, count_parameters, model_config, object_keypoints, pointnet2
from mv6d.model.config import ModelConfig, ObjectNetConfig
from mv6d.model.heads import MV6DHeads
from mv6d.model.pspnet import PSPNet
from mv6d.pose import appearance, meanshift

IMPLS = ("old", "new")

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


def _torch_loop_fps(xyz: torch.Tensor, npoint: int, generator: torch.Generator | None = None) -> torch.Tensor:
    starts = pointnet2._start_indices(xyz.shape[0], xyz.shape[1], xyz.device, generator)
    return pointnet2._farthest_point_sample_torch(xyz, npoint, starts)


def _one_batch_weighted_sums(x, ops, bandwidth, workspace):  # noqa: ANN001, ANN202
    """The mean shift's kernel sums as before: ``(S, N) @ (N, 4)`` (the package's transposed
    product gives the same sums up to rounding)."""
    inv_h2 = 1.0 / (bandwidth * bandwidth)
    lhs = torch.cat(
        [x * inv_h2, -(x * x).sum(-1, keepdim=True) * (0.5 * inv_h2), torch.ones_like(x[..., :1])], dim=-1
    )
    weights = workspace[: x.shape[0] * x.shape[1] * ops.mean_rhs.shape[1]].view(x.shape[0], x.shape[1], -1)
    torch.bmm(lhs, ops.exponent_rhs, out=weights)
    weights.clamp_(min=math.log(torch.finfo(x.dtype).tiny) + 1.0).exp_()
    return torch.bmm(weights, ops.mean_rhs)


def _conv_heads_forward(self: MV6DHeads, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The heads as before: each its own 1x1 convolutions on ``(B, C, N)``."""
    B, _, N = features.shape
    seg = self.segmentation(features).transpose(1, 2).contiguous()
    centre = self.centre(features).transpose(1, 2).contiguous()
    keypoints = self.keypoints(features).transpose(1, 2).contiguous().view(B, N, self.num_keypoints, 3)
    return seg, centre, keypoints


def _two_pass_colour_agreements(points, rgb, R, t, model, gate_m=0.01, min_matches=20):  # noqa: ANN001, ANN202
    """The colour score as before: Pearson's r from centred ``(K, n, 3)`` copies (the package's
    one-pass sums give the same scores to 1e-12, ``tests/test_appearance.py``)."""
    p = np.asarray(points, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    local = np.einsum("knj,kji->kni", p[None] - t[:, None, :], R)
    dist, idx = model.tree.query(local.reshape(-1, 3), distance_upper_bound=gate_m, workers=-1)
    on = np.isfinite(dist).reshape(len(R), len(p))
    idx = np.where(on.reshape(-1), idx, 0).reshape(len(R), len(p))
    count = on.sum(axis=1)
    w = on[..., None].astype(np.float64)
    a = np.broadcast_to(np.asarray(rgb, dtype=np.float64), (len(R), len(p), 3))
    b = model.colours[idx]
    n = np.maximum(count, 1)[:, None]
    a = (a - ((w * a).sum(axis=1) / n)[:, None, :]) * w
    b = (b - ((w * b).sum(axis=1) / n)[:, None, :]) * w
    denom = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    corr = np.where(denom > 1e-12, (a * b).sum(axis=1) / np.maximum(denom, 1e-12), 0.0)
    return np.where(count >= min_matches, corr.mean(axis=1), -np.inf)


@contextmanager
def pointnet_ops(impl: str) -> Iterator[None]:
    """Run with the package's CPU ops (``"new"``) or the earlier ones (``"old"``).

    Old: farthest point sampling as a loop of torch ops, ball query and three nearest neighbours
    from dense ``(B, M, N)`` distance chunks (the package's device-independent paths, still used
    off the CPU; the same indices, ``tests/test_pointnet2.py``), and the mean shift's vote sets
    in one padded batch (``DEFAULT_BUCKET_OVERHEAD = inf``) with the earlier orientation of its kernel-sum
    product (the same modes up to rounding, ``tests/test_meanshift.py``), and the object
    networks' point MLP and the three heads as 1x1 convolutions rather than matrix products on
    channels-last points (the same results to float rounding, ``tests/test_channels_last.py``),
    the colour score from centred copies, and the CNN's training passes on the contiguous layout
    rather than channels-last memory. Patched in where the set abstraction, the mean
    shift, the heads and the object networks look them up.
    """
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    saved = pointnet2.farthest_point_sample, pointnet2.ball_query_multi, pointnet2.three_nn
    saved_ms = meanshift._weighted_sums, meanshift.DEFAULT_BUCKET_OVERHEAD
    saved_layers = channels_last.foldable, MV6DHeads.forward, object_keypoints.colour_agreements
    saved_layout = PSPNet.channels_last_training
    if impl == "old":
        PSPNet.channels_last_training = False
        channels_last.foldable = lambda mlp: False
        MV6DHeads.forward = _conv_heads_forward
        object_keypoints.colour_agreements = _two_pass_colour_agreements
        pointnet2.farthest_point_sample = _torch_loop_fps
        pointnet2.ball_query_multi = pointnet2._ball_query_multi_dense
        pointnet2.three_nn = pointnet2._three_nn_dense
        meanshift._weighted_sums = _one_batch_weighted_sums
        meanshift.DEFAULT_BUCKET_OVERHEAD = math.inf
    try:
        yield
    finally:
        pointnet2.farthest_point_sample, pointnet2.ball_query_multi, pointnet2.three_nn = saved
        meanshift._weighted_sums, meanshift.DEFAULT_BUCKET_OVERHEAD = saved_ms
        channels_last.foldable, MV6DHeads.forward, object_keypoints.colour_agreements = saved_layers
        PSPNet.channels_last_training = saved_layout


def _timed(fn: Callable[[], None], repeats: int, impls: Sequence[str] = ("new",)) -> dict[str, dict[str, float]]:
    """Median and best wall time, and median process CPU time (all threads), in seconds, per impl.

    The impls alternate within every repeat, so a change in the machine's load hits all alike.
    On a shared machine the wall times of multi-threaded runs inflate when other processes
    hold the cores; the CPU time shows the work itself.
    """
    wall: dict[str, list[float]] = {i: [] for i in impls}
    cpu: dict[str, list[float]] = {i: [] for i in impls}
    for impl in impls:
        with pointnet_ops(impl):
            fn()  # warm-up: oneDNN builds its kernels for each new shape
    for _ in range(repeats):
        for impl in impls:
            with pointnet_ops(impl):
                start, start_cpu = time.perf_counter(), time.process_time()
                fn()
                wall[impl].append(time.perf_counter() - start)
                cpu[impl].append(time.process_time() - start_cpu)
    return {
        i: {"median_s": statistics.median(wall[i]), "best_s": min(wall[i]), "cpu_s": statistics.median(cpu[i])}
        for i in impls
    }


def bench_model(
    preset: str = "cpu",
    num_threads: int = 2,
    repeats: int = 5,
    num_views: int = 3,
    impls: Sequence[str] = ("new",),
    points_per_view: int | None = None,
    amp: str = "none",
) -> dict:
    """Time inference on one ``num_views``-view sample and one training step at batch 2.

    Returns:
        ``{"inference", "train_step"}`` (each ``{impl: {"median_s", "best_s", "cpu_s"}}``, see
        ``_timed``), ``"points_per_sample"`` and ``"parameters"``.
    """
    cfg = model_config(preset)
    if points_per_view is not None:
        cfg = dataclasses.replace(cfg, points_per_view=points_per_view)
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

        inference = _timed(infer, repeats, impls)

        batch = synthetic_batch(cfg, 2, num_views, seed=1)
        model.train()
        optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)

        def train_step() -> None:
            # bf16: the forward under CPU autocast, as `mv6d train --amp bf16` trains.
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp == "bf16"):
                out = model(batch)
            loss = (
                out.seg_logits.logsumexp(-1).mean()
                + out.centre_offsets.abs().mean()
                + out.keypoint_offsets.abs().mean()
            ).float()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()

        train_step = _timed(train_step, repeats, impls)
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


def bench_ops(num_threads: int, repeats: int, points_per_view: int = 2048, num_views: int = 3) -> list[tuple[str, float, float]]:
    """Each CPU op of ``pointnet_ops`` alone, earlier (``old``) and current (``new``) form, at the
    first set-abstraction level of ``num_views`` x ``points_per_view`` points (a quarter kept as
    centroids, the cpu preset's radii) and on a scene's centre-voting workload.

    Returns:
        ``(op, old median ms, new median ms)`` rows.
    """
    torch.set_num_threads(num_threads)
    g = torch.Generator().manual_seed(0)
    N = num_views * points_per_view
    M = N // 4
    xyz = torch.rand(1, N, 3, generator=g) * 0.6 + torch.tensor([-0.3, -0.3, 0.5])
    centres = xyz[:, torch.randperm(N, generator=g)[:M]]
    starts = torch.zeros(1, dtype=torch.int64)
    radii, nsamples = (0.03, 0.06), (8, 16)
    # Centre voting of one scene: 11 vote sets of very different sizes (clusters + 20% outliers).
    sizes = (842, 502, 269, 246, 220, 213, 205, 95, 71, 68, 10)
    votes = torch.zeros(len(sizes), max(sizes), 3)
    mask = torch.zeros(len(sizes), max(sizes), dtype=torch.bool)
    for i, n in enumerate(sizes):
        inliers = torch.randn(n, 3, generator=g) * 0.01 + torch.rand(3, generator=g)
        outliers = torch.rand(n, 3, generator=g) * 0.6 - 0.3 + inliers[0]
        keep = torch.rand(n, generator=g) < 0.8
        votes[i, :n] = torch.where(keep[:, None], inliers, outliers)
        mask[i, :n] = True

    def fps_new() -> None:
        pointnet2.farthest_point_sample(xyz, M)

    ops = (
        (f"farthest point sampling, {N:,} -> {M:,} points", lambda: _torch_loop_fps(xyz, M), fps_new),
        ("  the same, torch kernels driven from numpy (no numba)", lambda: _torch_loop_fps(xyz, M),
         lambda: pointnet2._farthest_point_sample_cpu(xyz, M, starts)),
        (f"ball query, {M:,} centres x {N:,} points, radii 0.03 / 0.06 m",
         lambda: pointnet2._ball_query_multi_dense(radii, nsamples, xyz, centres),
         lambda: pointnet2.ball_query_multi(radii, nsamples, xyz, centres)),
        (f"three nearest neighbours of {N:,} points among {M:,}",
         lambda: pointnet2._three_nn_dense(xyz, centres), lambda: pointnet2.three_nn(xyz, centres)),
    )  # fmt: skip
    rows = []
    for name, old, new in ops:
        times = _timed_pair(old, new, repeats)
        rows.append((name, *times))
    with pointnet_ops("old"):
        meanshift.mean_shift(votes, mask)
    old_ms, new_ms = [], []
    for _ in range(repeats):
        with pointnet_ops("old"):
            start = time.perf_counter()
            meanshift.mean_shift(votes, mask)
            old_ms.append(time.perf_counter() - start)
        start = time.perf_counter()
        meanshift.mean_shift(votes, mask)
        new_ms.append(time.perf_counter() - start)
    rows.append((f"mean shift, centre voting: {len(sizes)} sets of {min(sizes)}-{max(sizes)} votes",
                 1000 * statistics.median(old_ms), 1000 * statistics.median(new_ms)))  # fmt: skip
    return rows + _eval_layer_ops(N, repeats)


def _eval_layer_ops(num_points: int, repeats: int, crops: int = 250) -> list[tuple[str, float, float]]:
    """The eval-mode layers of the current code beside their earlier forms: the cpu preset's
    heads on ``num_points`` fused features, an object network's point MLP on ``crops`` crops (the
    colour check's twins of a scene), and the colour score of 25 poses of 2,048 observed points
    against 30,000 model surface samples. Random weights and batch-norm statistics."""
    g = torch.Generator().manual_seed(1)
    cfg = model_config("cpu")
    net = MV6DNet(dataclasses.replace(cfg, object_net=ObjectNetConfig(num_classes=cfg.num_classes))).eval()
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
    features = torch.randn(1, net.heads.in_channels, num_points, generator=g)
    mlp = net.object_net.point_mlp
    crop = torch.randn(crops, net.object_net.cfg.num_points, mlp[0].in_channels, generator=g)
    rng = np.random.default_rng(1)
    surface = rng.normal(size=(30_000, 3)) * 0.04
    model = appearance.AppearanceModel(surface, rng.random((30_000, 3)), np.zeros(3), np.eye(3)[None])
    seen = surface[:2048] + rng.normal(0, 0.002, (2048, 3))
    seen_rgb = rng.random((2048, 3))
    R = Rotation.random(25, random_state=1).as_matrix()
    t = rng.normal(0, 0.003, (25, 3))

    with torch.no_grad():
        ops = (
            (f"heads, eval, {num_points:,} points", lambda: _conv_heads_forward(net.heads, features),
             lambda: net.heads(features)),
            (f"object network point MLP + max pool, eval, {crops} crops of {crop.shape[1]} points",
             lambda: mlp(crop.transpose(1, 2)).amax(dim=2), lambda: channels_last.pooled_folded_mlp(mlp, crop)),
            ("colour score, 25 poses x 2,048 points, 30,000 surface samples",
             lambda: _two_pass_colour_agreements(seen, seen_rgb, R, t, model),
             lambda: appearance.colour_agreements(seen, seen_rgb, R, t, model)),
        )  # fmt: skip
        return [(name, *_timed_pair(old, new, repeats)) for name, old, new in ops]


def _timed_pair(old: Callable[[], None], new: Callable[[], None], repeats: int) -> tuple[float, float]:
    """Median ms of ``old`` and ``new``, alternating, after a warm-up of each."""
    old(), new()
    times: dict[int, list[float]] = {0: [], 1: []}
    for _ in range(repeats):
        for i, fn in enumerate((old, new)):
            start = time.perf_counter()
            fn()
            times[i].append(time.perf_counter() - start)
    return 1000 * statistics.median(times[0]), 1000 * statistics.median(times[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", choices=sorted(MODEL_PRESETS))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="print an operator profile instead")
    parser.add_argument("--ops", action="store_true", help="time each CPU op alone, old and new, instead")
    parser.add_argument("--amp", default="none", choices=("none", "bf16"), help="training step under CPU bf16 autocast")
    parser.add_argument("--impl", default="new", choices=(*IMPLS, "both"), help="PointNet++ index ops")
    parser.add_argument("--points-per-view", type=int, default=None, help="default: the preset's")
    args = parser.parse_args()
    impls = IMPLS if args.impl == "both" else (args.impl,)
    if args.profile:
        profile_forward(args.preset, args.threads)
        return
    if args.ops:
        ppv = args.points_per_view or 2048
        print(f"CPU ops alone, {args.threads} thread(s), 3 views x {ppv:,} points, medians of {args.repeats}:")
        print("| op | old (ms) | new (ms) | ratio |\n| --- | --: | --: | --: |")
        for name, old_ms, new_ms in bench_ops(args.threads, args.repeats, ppv):
            print(f"| {name} | {old_ms:.1f} | {new_ms:.1f} | {old_ms / new_ms:.1f}x |")
        return
    for name, counts in parameter_counts().items():
        parts = ", ".join(f"{k} {v / 1e6:.3f} M" for k, v in counts.items() if k != "total")
        print(f"preset {name!r}: {counts['total'] / 1e6:.3f} M parameters ({parts})")
    r = bench_model(args.preset, args.threads, args.repeats, impls=impls, points_per_view=args.points_per_view, amp=args.amp)
    print(
        f"preset {args.preset!r}, {args.threads} threads, {r['points_per_sample']} points per 3-view sample:"
    )
    for label, key in (
        ("inference, 1 sample x 3 views", "inference"),
        ("training step, 2 x 3 views", "train_step"),
    ):
        for impl, t in r[key].items():
            print(
                f"  {label:31s} {impl:3s} median {t['median_s'] * 1e3:7.1f} ms, best {t['best_s'] * 1e3:7.1f} ms "
                f"(CPU time {t['cpu_s'] * 1e3:7.1f} ms)"
            )
        if len(r[key]) == 2:
            old, new = r[key]["old"], r[key]["new"]
            print(
                f"  {label:31s} old / new: {old['median_s'] / new['median_s']:.2f}x wall, "
                f"{old['cpu_s'] / new['cpu_s']:.2f}x CPU time"
            )


if __name__ == "__main__":
    main()
