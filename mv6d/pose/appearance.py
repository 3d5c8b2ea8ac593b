"""Near-symmetric poses told apart by colour.

Many objects look nearly alike under some rotations: a can turned about its axis, a box turned
half a turn. Keypoints regressed from a crop often land on such a twin of the true pose, and only
the texture says which one is right (on 60 FixCam scenes with the real YCB textures, a third of
the tomato soup, tuna and gelatin box estimates were off by 60 to 180 degrees, most of them with
an ADD-S under 2 cm). This module

1. finds an object's near-symmetries from its geometry alone (:func:`near_symmetries`): the
   rotations about the model's centre, among the 24 turns of its principal-axis box and the
   30-degree steps about each principal axis, that move its surface by less than a tolerance;
2. samples its surface colours once (:func:`appearance_model`, from vertex colours or the UV
   texture);
3. scores a pose by how well the observed colours of the object's points agree with the model's
   colours at the same places (:func:`colour_agreement`: the per-channel Pearson correlation,
   which ignores the light's overall brightness and tint).

``mv6d.model.object_keypoints.object_net_keypoints`` uses it after the refiner: every twin of the
estimate is refined and scored, the best few again after more refiner steps, and the estimate is
replaced only where a twin agrees clearly better (``InferenceConfig.twin_margin``). The observed
colours are the object's share of a denser cloud of the same views (:func:`share_of_cloud`,
``InferenceConfig.colour_points_per_view``): at the network's 2,048 points per view a small
object has only a few dozen points, too few to score.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

__all__ = [
    "AppearanceModel",
    "appearance_model",
    "candidate_rotations",
    "colour_agreement",
    "colour_agreements",
    "near_symmetries",
    "share_of_cloud",
    "twin_poses",
]

DEFAULT_TOLERANCE = 0.07
"""Near-symmetry tolerance: mean surface displacement under the rotation, as a fraction of the
diameter. 0.03 admits the turns of the YCB cans about their axis and the half turns of the boxes;
0.07 also the quarter turns of the flat boxes, whose estimates are often off by one. On 60 fresh
real-texture FixCam scenes (docs/experiments.md, "Telling near-symmetric poses apart by colour")
0.03 / 0.05 / 0.07 / 0.1 / every candidate gave ADD(-S) AUC 82.5 / 84.3 / 84.7 / 84.8 / 83.9."""


@functools.cache
def candidate_rotations(step_deg: float = 30.0) -> np.ndarray:
    """``(K, 3, 3)`` rotations tried as symmetries, in a principal-axis frame: the 23 proper
    turns of a box (signed axis permutations) and the multiples of ``step_deg`` about each axis,
    without the identity and without repeats."""
    if not 0 < step_deg < 180:
        raise ValueError(f"step_deg must lie in (0, 180), got {step_deg}")
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            M = np.zeros((3, 3))
            M[np.arange(3), perm] = signs
            if np.linalg.det(M) > 0:
                mats.append(M)
    steps = np.arange(1, int(np.ceil(360.0 / step_deg)))
    steps = steps[steps * step_deg < 360.0 - 1e-9]
    for axis in np.eye(3):
        mats.extend(Rotation.from_rotvec(axis * np.radians(step_deg * k)).as_matrix() for k in steps)
    unique: list[np.ndarray] = []
    for M in mats:
        if np.allclose(M, np.eye(3), atol=1e-9) or any(np.allclose(M, u, atol=1e-9) for u in unique):
            continue
        unique.append(M)
    out = np.stack(unique)
    out.setflags(write=False)
    return out


def near_symmetries(points: np.ndarray, tolerance_m: float, max_points: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """The rotations that map a model's surface nearly onto itself.

    Args:
        points: ``(M, 3)`` surface points of the model in its object frame, metres, M >= 4.
        tolerance_m: largest mean distance from a rotated point to the nearest surface point.
        max_points: the rotated points are at most this many of ``points``, evenly strided.

    Returns:
        ``centre (3,)``, the points' mean (the rotations turn about it), and ``(K, 3, 3)``
        rotations in the object frame, the identity first (K >= 1), then the kept candidates
        of :func:`candidate_rotations` by increasing displacement.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 or not np.isfinite(p).all():
        raise ValueError(f"points must be a finite (M, 3) array with M >= 4, got {p.shape}")
    if not tolerance_m >= 0:
        raise ValueError(f"tolerance_m must be >= 0, got {tolerance_m}")
    centre = p.mean(axis=0)
    x = p - centre
    _, axes = np.linalg.eigh(x.T @ x)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1
    tree = cKDTree(x)
    probe = x[:: max(1, -(-len(x) // max_points))]
    kept = []
    for Q in candidate_rotations():
        S = axes @ Q @ axes.T
        moved = float(tree.query(probe @ S.T)[0].mean())
        if moved < tolerance_m:
            kept.append((moved, S))
    kept.sort(key=lambda k: k[0])
    return centre, np.stack([np.eye(3), *(S for _, S in kept)])


@dataclass(frozen=True)
class AppearanceModel:
    """One object's surface colours and near-symmetries, object frame, metres."""

    surface: np.ndarray
    """``(S, 3)`` surface samples."""
    colours: np.ndarray
    """``(S, 3)`` their RGB, 0..1."""
    centre: np.ndarray
    """``(3,)`` the point the symmetries turn about."""
    symmetries: np.ndarray
    """``(K, 3, 3)`` near-symmetries, the identity first."""
    tree: cKDTree = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.surface.shape != self.colours.shape or self.surface.ndim != 2 or self.surface.shape[1] != 3:
            raise ValueError(f"surface and colours must both be (S, 3), got {self.surface.shape}, {self.colours.shape}")
        if self.symmetries.ndim != 3 or self.symmetries.shape[1:] != (3, 3) or len(self.symmetries) < 1:
            raise ValueError(f"symmetries must be (K, 3, 3) with K >= 1, got {self.symmetries.shape}")
        if self.tree is None:
            object.__setattr__(self, "tree", cKDTree(self.surface))


def appearance_model(
    mesh, points: np.ndarray, diameter_m: float, tolerance: float = DEFAULT_TOLERANCE, samples: int = 15_000, seed: int = 0
) -> AppearanceModel | None:
    """The :class:`AppearanceModel` of an object; None where its mesh has no colours (nothing
    to tell its twins apart by) or the colours are all one (the same).

    Args:
        mesh: a ``trimesh.Trimesh`` in the object frame, metres, with vertex colours or a UV
            texture.
        points: ``(M, 3)`` its metric surface points (for the near-symmetries).
        diameter_m: its diameter; the tolerance is ``tolerance * diameter_m``.
        samples: surface colour samples. 15,000 scored as well as 30,000 on the tuning
            scenes (ADD(-S) AUC 85.9 against 85.4 with 1,024 scored points) and make each
            nearest-sample lookup cheaper.
        seed: the sampling seed.
    """
    import trimesh

    kind = getattr(mesh.visual, "kind", None)
    if kind not in ("vertex", "face", "texture"):
        return None
    surface, _, colours = trimesh.sample.sample_surface(mesh, samples, sample_color=True, seed=seed)
    rgb = np.asarray(colours, dtype=np.float64)[:, :3] / 255.0
    if float(rgb.std(axis=0).max()) < 1e-3:
        return None
    centre, symmetries = near_symmetries(points, tolerance * diameter_m)
    return AppearanceModel(np.asarray(surface, dtype=np.float64), rgb, centre, symmetries)


def share_of_cloud(
    cloud: np.ndarray, points: np.ndarray, members: Sequence[np.ndarray], gate_m: float = 0.01
) -> list[np.ndarray]:
    """Each object's share of a denser cloud of the same surfaces: the cloud points whose
    nearest point of ``points`` is one of the object's members, within ``gate_m`` (a
    nearest-neighbour transfer of the segmentation to the denser cloud).

    Args:
        cloud: ``(M, 3)`` the denser cloud.
        points: ``(N, 3)`` the segmented points, same frame.
        members: per object the indices into ``points`` of its points; an index listed for
            several objects belongs to the first.
        gate_m: largest distance to the nearest segmented point, metres (> 0).

    Returns:
        Per object the indices into ``cloud`` of its share, ascending.
    """
    c = np.asarray(cloud, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"cloud and points must be (M, 3) and (N, 3), got {c.shape} and {p.shape}")
    if not gate_m > 0:
        raise ValueError(f"gate_m must be > 0, got {gate_m}")
    owner = np.full(len(p), -1, dtype=np.int64)
    boxes = []
    for i, m in enumerate(members):
        m = np.asarray(m, dtype=np.int64)
        owner[m[owner[m] < 0]] = i
        if len(m):
            boxes.append((p[m].min(axis=0) - gate_m, p[m].max(axis=0) + gate_m))
    out = [np.zeros(0, dtype=np.int64) for _ in members]
    if not boxes or not len(c):
        return out
    # only cloud points inside some member box are looked up; (M, boxes) tests, one axis at a time
    lo, hi = (np.stack(b) for b in zip(*boxes))
    inside = (c[:, :1] >= lo[None, :, 0]) & (c[:, :1] <= hi[None, :, 0])
    for axis in (1, 2):
        inside &= (c[:, axis : axis + 1] >= lo[None, :, axis]) & (c[:, axis : axis + 1] <= hi[None, :, axis])
    candidates = np.flatnonzero(inside.any(axis=1))
    dist, nearest = cKDTree(p).query(c[candidates], distance_upper_bound=gate_m)
    hit = np.isfinite(dist)
    owners = owner[nearest[hit]]
    candidates = candidates[hit]
    return [candidates[owners == i] for i in range(len(members))]


def twin_poses(R: np.ndarray, t: np.ndarray, model: AppearanceModel) -> tuple[np.ndarray, np.ndarray]:
    """``(K, 3, 3)`` rotations and ``(K, 3)`` translations of a pose's twins: the pose
    ``x -> R x + t`` composed with each near-symmetry about the model's centre (the identity
    first, i.e. the pose itself)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    Rs = R @ model.symmetries  # (K, 3, 3)
    ts = t + R @ model.centre - Rs @ model.centre
    return Rs, ts


def colour_agreements(
    points: np.ndarray, rgb: np.ndarray, R: np.ndarray, t: np.ndarray, model: AppearanceModel,
    gate_m: float = 0.01, min_matches: int = 20,
) -> np.ndarray:
    """How well observed colours agree with the model's under each pose ``x -> R_k x + t_k``:
    the mean over R, G and B of the Pearson correlation between each observed point's colour and
    the colour of the model surface sample nearest to it (points farther than ``gate_m`` from
    the surface are left out; a channel constant on either side counts 0). ``-inf`` where fewer
    than ``min_matches`` points lie on the surface.

    Args:
        points: ``(n, 3)`` the object's observed points, same frame as the poses.
        rgb: ``(n, 3)`` their colours, 0..1.
        R: ``(K, 3, 3)`` rotations.
        t: ``(K, 3)`` translations.

    Returns:
        ``(K,)`` the agreements, -1..1 or -inf.
    """
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(rgb, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    local = p @ R - t[:, None, :] @ R  # (K, n, 3): R_k^T (p - t_k)
    dist, idx = model.tree.query(local.reshape(-1, 3), distance_upper_bound=gate_m, workers=-1)
    on = np.isfinite(dist).reshape(len(R), len(p))  # (K, n)
    w = on.astype(np.float64)
    count = w.sum(axis=1)
    b = model.colours[np.where(on, idx.reshape(on.shape), 0)] * w[..., None]  # (K, n, 3), 0 off the surface
    # Pearson's r from the sums over the matched points (one pass over the (K, n, 3) colours)
    n = np.maximum(count, 1)[:, None]
    sa, sb = w @ a, b.sum(axis=1)  # (K, 3)
    var_a = w @ (a * a) - sa * sa / n
    var_b = np.einsum("knc,knc->kc", b, b) - sb * sb / n
    cov = np.einsum("knc,nc->kc", b, a) - sa * sb / n
    varies = (var_a > 1e-9 * n) & (var_b > 1e-9 * n)  # a channel constant to rounding counts 0
    corr = np.where(varies, cov / np.sqrt(np.where(varies, var_a * var_b, 1.0)), 0.0)
    return np.where(count >= min_matches, corr.mean(axis=1), -np.inf)


def colour_agreement(
    points: np.ndarray, rgb: np.ndarray, R: np.ndarray, t: np.ndarray, model: AppearanceModel,
    gate_m: float = 0.01, min_matches: int = 20,
) -> float:
    """:func:`colour_agreements` of one pose ``(3, 3)``, ``(3,)``."""
    return float(colour_agreements(points, rgb, R[None], np.asarray(t)[None], model, gate_m, min_matches)[0])
