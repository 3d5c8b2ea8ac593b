"""Object-level keypoint voting: a small PointNet that sees one object's points at once.

Why: the point-wise keypoint head of the ``cpu`` preset learns orientations very slowly (its
PointNet++ balls are small and the DenseFusion global feature pools over the whole scene), while
a plain PointNet over one object's points learns them in minutes (docs/experiments.md,
"Point-wise network: four training stages" and "Object keypoint network"). This module is that PointNet, run after centre voting on each found object:

1. crop (:func:`crop_object`): the object's points, recentred on its voted centre, drawn to a
   fixed count;
2. a shared MLP per point, max-pooled into one object feature (PointNet, Qi et al. 2017);
3. an MLP on that feature and the class one-hot regresses the 8 keypoints and the centre. They
   are handed on as every point's vote ``keypoint - point``, the format of the point-wise head, so
   that voting, the trace and the workbench stay as they are. (A per-point head on [point
   feature, object feature] sat at the "every keypoint at the centre" plateau for 7 epochs on
   3,300 crops, as the point-wise network does; the pooled regression does not.)

The output replaces the point-wise keypoint votes in ``mv6d.inference`` when a checkpoint carries
this network; the fit is unchanged (least squares over 8 keypoints + centre).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from mv6d.data.objects import CLASS_OBJ_IDS
from mv6d.model import channels_last
from mv6d.model.config import ObjectNetConfig
from mv6d.model.heads import PointwiseHead
from mv6d.model.pointnet2 import SharedMLP
from mv6d.pose.appearance import AppearanceModel, colour_agreements, share_of_cloud, twin_poses
from mv6d.pose.fit import fit_rigid_transform

__all__ = [
    "CROP_FEATURE_CHANNELS",
    "ObjectKeypointNet",
    "RunCancelled",
    "check_stop",
    "crop_object",
    "object_net_keypoints",
    "pick_colour_twins",
    "refine_keypoints",
    "to_pose_frame",
]

XYZ_SCALE = 10.0
"""Crop coordinates enter (and keypoints leave) the network in decimetres."""

CROP_FEATURE_CHANNELS = 6
"""Per-point features of a crop besides xyz: RGB (0..1) then the unit normal."""


class ObjectKeypointNet(nn.Module):
    """Crops of objects in, their 8 keypoints and centre out (see the module docstring)."""

    def __init__(self, cfg: ObjectNetConfig) -> None:
        super().__init__()
        if not isinstance(cfg, ObjectNetConfig):
            raise ValueError(f"cfg must be an ObjectNetConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.point_mlp = SharedMLP(3 + CROP_FEATURE_CHANNELS, cfg.point_widths + cfg.global_widths, dims=1)
        self.head = PointwiseHead(self.point_mlp.out_channels + cfg.num_classes, cfg.head_widths, 3 * (cfg.num_keypoints + 1))

    def forward(self, xyz: torch.Tensor, features: torch.Tensor, class_index: torch.Tensor) -> torch.Tensor:
        """
        Args:
            xyz: ``(B, P, 3)`` crop points relative to the crop centre, metres.
            features: ``(B, P, 6)`` RGB (0..1) and unit normal per point.
            class_index: ``(B,)`` int64 class of each crop, ``0..num_classes - 1``.

        Returns:
            ``(B, P, num_keypoints + 1, 3)`` per-point votes ``keypoint_j - point`` (centre last),
            metres. The keypoints are regressed from the pooled object feature, so every point
            votes for the same keypoints: ``xyz[:, :, None] + votes`` is constant over ``P``.
        """
        B, P, _ = xyz.shape
        if features.shape != (B, P, CROP_FEATURE_CHANNELS):
            raise ValueError(f"features must be {(B, P, CROP_FEATURE_CHANNELS)}, got {tuple(features.shape)}")
        if class_index.shape != (B,) or class_index.is_floating_point():
            raise ValueError(f"class_index must be an integer ({B},) tensor, got {tuple(class_index.shape)}")
        if bool(((class_index < 0) | (class_index >= self.cfg.num_classes)).any()):
            raise ValueError(f"class_index must lie in 0..{self.cfg.num_classes - 1}, got {class_index.tolist()}")
        # Decimetres in and out: offsets of a few centimetres then weigh like the unit-scale
        # colours and normals in the first layer.
        x = torch.cat([xyz * XYZ_SCALE, features], dim=-1)  # (B, P, 9)
        if self.training or not channels_last.foldable(self.point_mlp):
            pooled = self.point_mlp(x.transpose(1, 2)).amax(dim=2, keepdim=True)  # (B, C, 1)
        else:  # eval: folded linear layers on channels-last points, the max pool in chunks
            pooled = channels_last.pooled_folded_mlp(self.point_mlp, x)[:, :, None]
        onehot = nn.functional.one_hot(class_index, self.cfg.num_classes).to(xyz.dtype)[:, :, None]
        keypoints = self.head(torch.cat([pooled, onehot], dim=1)).reshape(B, 1, self.cfg.num_keypoints + 1, 3)
        keypoints = keypoints / XYZ_SCALE
        return keypoints - xyz[:, :, None, :]

    @staticmethod
    def keypoints_from_votes(xyz: torch.Tensor, votes: torch.Tensor) -> torch.Tensor:
        """``(B, K + 1, 3)`` mean of the votes ``xyz + votes`` over the crop's points."""
        return (xyz[:, :, None, :] + votes).mean(dim=1)


def crop_object(
    points: np.ndarray,
    rgb: np.ndarray,
    normals: np.ndarray,
    centre: np.ndarray,
    num_points: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """One object's crop: its points recentred on ``centre`` and drawn to ``num_points``.

    Drawn without replacement where the object has at least ``num_points`` points, else every
    point once and the rest repeated at random (like the loader's per-view padding).

    Args:
        points: ``(n, 3)`` the object's points, metres, n >= 1.
        rgb: ``(n, 3)`` colours, 0..1.
        normals: ``(n, 3)`` unit normals.
        centre: ``(3,)`` the crop centre (the voted object centre), metres.
        num_points: points of the crop.
        rng: the random stream of the draw.

    Returns:
        ``xyz (num_points, 3)`` float32 relative to ``centre`` and ``features (num_points, 6)``
        float32 (RGB then normal).
    """
    n = len(points)
    if n == 0:
        raise ValueError("crop_object needs at least one point, got none")
    if rgb.shape != (n, 3) or normals.shape != (n, 3) or points.shape != (n, 3):
        raise ValueError(
            f"points, rgb and normals must all be (n, 3), got {points.shape}, {rgb.shape}, {normals.shape}"
        )
    if n >= num_points:
        idx = rng.choice(n, num_points, replace=False)
    else:
        idx = np.concatenate([np.arange(n), rng.integers(0, n, num_points - n)])
    xyz = (points[idx] - np.asarray(centre, dtype=np.float64)).astype(np.float32)
    features = np.concatenate([rgb[idx], normals[idx]], axis=1).astype(np.float32)
    return xyz, features


def to_pose_frame(
    xyz: torch.Tensor, features: torch.Tensor, R: torch.Tensor, centre: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops seen from a pose estimate: points and normals in the frame with origin ``centre`` and
    axes ``R`` (the estimated object frame), which the refiner network reads.

    Args:
        xyz: ``(B, P, 3)`` crop points.
        features: ``(B, P, 6)`` RGB and normal per point.
        R: ``(B, 3, 3)`` estimated object rotations in the frame of ``xyz``.
        centre: ``(B, 3)`` estimated object centres in the frame of ``xyz``.

    Returns:
        ``xyz' = R^T (xyz - centre)`` ``(B, P, 3)`` and the features with ``R^T normal``.
    """
    R = R.to(xyz.dtype)
    local = (xyz - centre[:, None, :].to(xyz.dtype)) @ R
    return local, torch.cat([features[..., :3], features[..., 3:] @ R.to(features.dtype)], dim=-1)


def refine_keypoints(
    refiner: ObjectKeypointNet,
    xyz: torch.Tensor,
    features: torch.Tensor,
    class_index: torch.Tensor,
    keypoints: torch.Tensor,
    model_keypoints: torch.Tensor,
) -> torch.Tensor:
    """One refinement step: the pose fitted to ``keypoints`` sets the frame of each crop
    (:func:`to_pose_frame`), the refiner regresses the keypoints in that frame, and they are
    mapped back. Crops whose keypoints are degenerate (no rotation fits) keep theirs.

    Args:
        refiner: an object network trained on crops in the frame of perturbed true poses.
        xyz: ``(B, P, 3)`` crop points, any frame.
        features: ``(B, P, 6)`` RGB and normals.
        class_index: ``(B,)`` classes.
        keypoints: ``(B, K + 1, 3)`` current keypoint estimates (centre last), frame of ``xyz``.
        model_keypoints: ``(B, K + 1, 3)`` the classes' keypoints in their object frames.

    Returns:
        ``(B, K + 1, 3)`` refined keypoints in the frame of ``xyz``.
    """
    kp_np = keypoints.detach().cpu().double().numpy()
    model_np = model_keypoints.detach().cpu().double().numpy()
    R, _, fitted = _fit_each(model_np, kp_np)
    R_t = torch.as_tensor(R, dtype=xyz.dtype, device=xyz.device)
    centre = keypoints[:, -1]
    local, local_feats = to_pose_frame(xyz, features, R_t, centre)
    param = next(refiner.parameters())
    votes = refiner(local.to(param), local_feats.to(param), class_index.to(param.device)).to(xyz.dtype)
    refined = ObjectKeypointNet.keypoints_from_votes(local, votes) @ R_t.transpose(1, 2) + centre[:, None, :]
    keep = torch.as_tensor(fitted, device=xyz.device)[:, None, None]
    return torch.where(keep, refined, keypoints)


MAX_SCORED_POINTS = 1024
"""Observed points a colour score reads per object (evenly strided where there are more). With
the 20,000-point colour cloud and 15,000 surface samples per model, 1,024 / 2,048 gave ADD(-S)
AUC 85.9 / 85.8 on the tuning scenes of ``InferenceConfig.colour_points_per_view``."""


def _pose_of(model_kp: np.ndarray, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        return fit_rigid_transform(model_kp, keypoints)
    except ValueError:
        return None


def _fit_each(model_kp: np.ndarray, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fits of ``B`` keypoint sets ``(B, K + 1, 3)`` at once: rotations ``(B, 3, 3)``,
    translations ``(B, 3)`` and which fitted ``(B,)`` (identity and zero where none does); one
    batched fit, set by set only where some set is degenerate."""
    B = len(keypoints)
    try:
        R, t = fit_rigid_transform(model_kp, keypoints)
        return R, t, np.ones(B, dtype=bool)
    except ValueError:
        R, t, fitted = np.tile(np.eye(3), (B, 1, 1)), np.zeros((B, 3)), np.ones(B, dtype=bool)
        for b in range(B):
            pose = _pose_of(model_kp[b], keypoints[b])
            if pose is None:
                fitted[b] = False
            else:
                R[b], t[b] = pose
        return R, t, fitted


def _observed_colours(
    points: torch.Tensor,
    features: torch.Tensor,
    members: Sequence[torch.Tensor],
    colour_cloud: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per object ``(n, 3)`` observed points and ``(n, 3)`` their RGB for the colour check: its
    share of ``colour_cloud`` where that is the larger, else its own points."""
    pts = points.detach().cpu().double().numpy()
    rgb = features[:, :3].detach().cpu().double().numpy()
    idx = [m.detach().cpu().numpy() for m in members]
    out_p, out_c = [pts[i] for i in idx], [rgb[i] for i in idx]
    if colour_cloud is not None:
        cloud, cloud_rgb = (np.asarray(a, dtype=np.float64) for a in colour_cloud)
        for k, share in enumerate(share_of_cloud(cloud, pts, idx)):
            if len(share) > len(idx[k]):
                out_p[k], out_c[k] = cloud[share], cloud_rgb[share]
    return out_p, out_c


def pick_colour_twins(
    refiner: ObjectKeypointNet,
    xyz: torch.Tensor,
    features: torch.Tensor,
    class_index: torch.Tensor,
    keypoints: torch.Tensor,
    model_keypoints: torch.Tensor,
    points: Sequence[np.ndarray],
    colours: Sequence[np.ndarray],
    appearance: Sequence[AppearanceModel | None],
    margin: float,
    twin_steps: int,
    final_steps: int,
    finalists: int = 5,
    finalist_steps: int = 4,
) -> torch.Tensor:
    """Replace estimates by a near-symmetric twin where the observed colours say so
    (``mv6d.pose.appearance``).

    Every twin of an estimate is refined ``twin_steps`` times and scored; the ``finalists`` best
    of each object are refined ``finalist_steps`` times more and scored again (a twin refined
    from farther away often lands beside the place it stands for), and the best of them replaces
    the estimate where it agrees better by more than ``margin``.

    Args:
        refiner, xyz, features, class_index, keypoints, model_keypoints: one crop per object,
            as in :func:`refine_keypoints` (``B`` objects).
        points: per object ``(n_b, 3)`` its observed points (frame of ``xyz``).
        colours: per object ``(n_b, 3)`` their RGB, 0..1.
        appearance: per object its model, or None (kept as it is).
        margin: how much better (>= 0) a twin's colour agreement must be than the estimate's.
        twin_steps: refiner steps on each twin before it is scored.
        final_steps: refiner steps in all on a chosen twin after its first scoring (at least
            ``finalist_steps``).
        finalists: twins per object scored again (>= 1).
        finalist_steps: refiner steps on each finalist before it is scored again.

    Returns:
        ``(B, K + 1, 3)`` the keypoints, a chosen twin's where one won.
    """
    B = len(keypoints)
    kp_np = keypoints.detach().cpu().double().numpy()
    model_np = model_keypoints.detach().cpu().double().numpy()
    owners, twins, estimates = [], [], {}
    for b in range(B):
        app = appearance[b]
        pose = None if app is None or len(app.symmetries) < 2 else _pose_of(model_np[b], kp_np[b])
        if pose is None:
            continue
        estimates[b] = pose
        Rs, ts = twin_poses(*pose, app)
        for R, t in zip(Rs[1:], ts[1:]):
            owners.append(b)
            twins.append(model_np[b] @ R.T + t)
    if not owners:
        return keypoints

    def refined(rows: list[int], kp: torch.Tensor, steps: int) -> torch.Tensor:
        r = torch.as_tensor(rows, device=xyz.device)
        for _ in range(steps):
            kp = refine_keypoints(refiner, xyz[r], features[r], class_index[r], kp, model_keypoints[r])
        return kp

    cand = refined(owners, torch.as_tensor(np.stack(twins), dtype=keypoints.dtype, device=keypoints.device), twin_steps)
    R_c, t_c, fitted = _fit_each(model_np[owners], cand.detach().cpu().double().numpy())
    owners_np = np.asarray(owners)
    seen, own_score, finals = {}, {}, []
    for b in sorted(set(owners)):
        rows_b = np.flatnonzero((owners_np == b) & fitted)
        if not len(rows_b):
            continue
        stride = max(1, -(-len(points[b]) // MAX_SCORED_POINTS))
        seen[b] = (np.asarray(points[b][::stride], dtype=np.float64), np.asarray(colours[b][::stride], dtype=np.float64))
        R, t = estimates[b]
        # the estimate first, then its fitted twins: one nearest-neighbour query for all
        scores = colour_agreements(
            *seen[b], np.concatenate([R[None], R_c[rows_b]]), np.concatenate([t[None], t_c[rows_b]]), appearance[b]
        )
        own_score[b] = scores[0]
        order = np.argsort(-scores[1:], kind="stable")[:finalists]  # ties in twin order
        finals.extend((b, int(rows_b[i])) for i in order if np.isfinite(scores[1 + i]))
    if not finals:
        return keypoints
    final_owners = [b for b, _ in finals]
    final_kp = refined(final_owners, cand[torch.as_tensor([i for _, i in finals], device=cand.device)], finalist_steps)
    R_f, t_f, fitted_f = _fit_each(model_np[final_owners], final_kp.detach().cpu().double().numpy())
    best: dict[int, tuple[float, int]] = {}
    owners_f = np.asarray(final_owners)
    for b in dict.fromkeys(final_owners):  # one nearest-neighbour query per object's finalists
        rows_f = np.flatnonzero((owners_f == b) & fitted_f)
        if not len(rows_f):
            continue
        scores = colour_agreements(*seen[b], R_f[rows_f], t_f[rows_f], appearance[b])
        j = int(rows_f[np.argmax(scores)])  # the first of equal scores, as in finalist order
        if scores.max() > own_score[b] + margin:
            best[b] = (float(scores.max()), j)
    if not best:
        return keypoints
    rows = list(best)
    picked = refined(rows, final_kp[torch.as_tensor([j for _, j in best.values()], device=final_kp.device)],
                     max(0, final_steps - finalist_steps))
    out = keypoints.clone()
    out[torch.as_tensor(rows, device=out.device)] = picked
    return out


class RunCancelled(RuntimeError):
    """A run abandoned because its ``should_stop`` callable said so (superseded or over its time)."""


def check_stop(should_stop: Callable[[], bool] | None) -> None:
    """Raise :class:`RunCancelled` when ``should_stop`` is given and returns True."""
    if should_stop is not None and should_stop():
        raise RunCancelled("the run was abandoned")


def object_net_keypoints(
    net: ObjectKeypointNet,
    points: torch.Tensor,
    features: torch.Tensor,
    refined_idx: Mapping[int, torch.Tensor],
    centres: Mapping[int, np.ndarray],
    obj_ids: list[int],
    passes: int = 1,
    draws: int = 1,
    refiner: ObjectKeypointNet | None = None,
    model_keypoints: Mapping[int, np.ndarray] | None = None,
    refine_steps: int = 0,
    should_stop: Callable[[], bool] | None = None,
    classes: Sequence[int] = CLASS_OBJ_IDS,
    appearance: Mapping[int, AppearanceModel] | None = None,
    twin_margin: float = 0.1,
    twin_refine_steps: int = 2,
    twin_finalists: int = 5,
    twin_finalist_steps: int = 4,
    colour_cloud: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[int, torch.Tensor]:
    """``obj_id -> (9, 3)`` keypoints (8, then the centre) the object network regresses from each
    object's refined points, in the frame of ``points``; all objects and draws in one batch.

    Each crop holds ``num_points`` of the refined points, like a training crop
    (:func:`crop_object`), but drawn deterministically: where there are more, evenly spaced in
    point order (the first draw) or a random subset (further draws, fixed seed); where there
    are fewer, all of them cycled (the max pool is unchanged by repeated points). The keypoints of an object's ``draws`` crops are averaged. A ``refiner`` then
    refines them ``refine_steps`` times on the same crops, recentred on the current centre.
    ``should_stop`` (None: never) is asked before every pass and refiner step: True raises
    :class:`RunCancelled`. ``classes`` is the network's class list: the one-hot of obj_id ``o`` is
    its position there.

    With a refiner and ``appearance`` (obj_id -> :class:`~mv6d.pose.appearance.AppearanceModel`),
    the refined pose's near-symmetric twins are then refined ``twin_refine_steps`` times each and
    scored by colour (:func:`pick_colour_twins`), the ``twin_finalists`` best refined
    ``twin_finalist_steps`` more and scored again; an object whose best finalist agrees with the
    observed colours by more than ``twin_margin`` over its estimate takes that twin, refined to
    ``refine_steps`` steps after its first score. The observed colours are the object's share of ``colour_cloud``
    (``(M, 3)`` points, same frame, and ``(M, 3)`` RGB 0..1; :func:`~mv6d.pose.appearance.
    share_of_cloud`) where that share holds more points than its refined points, else theirs.
    """
    if not obj_ids:
        return {}
    P = net.cfg.num_points
    gen = torch.Generator().manual_seed(0)
    crop_pts, feats, cls = [], [], []
    for o in obj_ids:
        r = refined_idx[o]
        n = r.numel()
        for d in range(draws):
            if n <= P:
                pick = torch.arange(P) % n
            elif d == 0:
                pick = torch.linspace(0, n - 1, P).round().long()
            else:
                pick = torch.randperm(n, generator=gen)[:P]
            pick = pick.to(r.device)
            crop_pts.append(points[r[pick]])
            feats.append(features[r[pick]])
            cls.append(tuple(classes).index(o))
    pts_t, feats_t = torch.stack(crop_pts), torch.stack(feats)  # (O * draws, P, 3|6)
    centre_t = torch.stack([torch.as_tensor(centres[o], dtype=points.dtype, device=points.device) for o in obj_ids])
    param = next(net.parameters())
    classes = torch.tensor(cls, dtype=torch.int64, device=param.device)
    nets = [net] if refiner is None else [net, refiner]
    was = [m.training for m in nets]
    for m in nets:
        m.eval()
    try:
        for _ in range(passes):
            check_stop(should_stop)
            crop_centres = centre_t.repeat_interleave(draws, dim=0)
            xyz = pts_t - crop_centres[:, None, :]
            offsets = net(xyz.to(param), feats_t.to(param), classes).to(points.dtype)
            per_draw = ObjectKeypointNet.keypoints_from_votes(xyz, offsets) + crop_centres[:, None, :]
            keypoints = per_draw.reshape(len(obj_ids), draws, -1, 3).mean(dim=1)
            centre_t = keypoints[:, -1]
        if refiner is not None and refine_steps:
            model_kp = torch.stack(
                [torch.tensor(np.array(model_keypoints[o]), dtype=points.dtype) for o in obj_ids]
            ).repeat_interleave(draws, dim=0)
            for _ in range(refine_steps):
                check_stop(should_stop)
                current = keypoints.repeat_interleave(draws, dim=0)
                per_draw = refine_keypoints(refiner, pts_t, feats_t, classes, current, model_kp)
                keypoints = per_draw.reshape(len(obj_ids), draws, -1, 3).mean(dim=1)
            if appearance:
                check_stop(should_stop)
                first = torch.arange(len(obj_ids)) * draws  # each object's first crop
                seen_pts, seen_rgb = _observed_colours(points, features, [refined_idx[o] for o in obj_ids], colour_cloud)
                keypoints = pick_colour_twins(
                    refiner, pts_t[first], feats_t[first], classes[first], keypoints, model_kp[first],
                    seen_pts, seen_rgb, [appearance.get(o) for o in obj_ids], twin_margin, twin_refine_steps,
                    refine_steps, twin_finalists, twin_finalist_steps,
                )
    finally:
        for m, w in zip(nets, was):
            m.train(w)
    return {o: keypoints[i] for i, o in enumerate(obj_ids)}
