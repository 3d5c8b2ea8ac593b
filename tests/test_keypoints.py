"""Tests of mv6d.pose.keypoints: FPS against its naive twin and keypoints on real meshes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from mv6d.pose.keypoints import (
    bbox_centre,
    farthest_point_sampling,
    farthest_point_sampling_naive,
    object_keypoints,
)


def _distance_to_surface(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact distance ``(P,)`` from each point to the mesh surface, by brute force over all faces
    (trimesh's closest-point query per triangle; no spatial index needed)."""
    tris = np.repeat(mesh.triangles[None], len(points), axis=0).reshape(-1, 3, 3)
    query = np.repeat(points, len(mesh.faces), axis=0)
    closest = trimesh.triangles.closest_point(tris, query)
    return np.linalg.norm(closest - query, axis=1).reshape(len(points), -1).min(axis=1)


def test_bbox_centre() -> None:
    pts = np.array([[0.0, -1.0, 2.0], [1.0, 3.0, 2.5], [0.2, 0.0, 4.0]])
    np.testing.assert_allclose(bbox_centre(pts), [0.5, 1.0, 3.0])


def test_fps_matches_naive_twin() -> None:
    rng = np.random.default_rng(0)
    for _ in range(3):
        pts = rng.normal(0.0, 0.1, (200, 3))
        start = rng.normal(0.0, 0.05, 3)
        fast = farthest_point_sampling(pts, 12, start)
        naive = farthest_point_sampling_naive(pts, 12, start)
        assert fast.dtype == np.int64 and fast.shape == (12,)
        np.testing.assert_array_equal(fast, naive)
    # k = N visits every point once.
    all_idx = farthest_point_sampling(pts[:30], 30, start)
    np.testing.assert_array_equal(np.sort(all_idx), np.arange(30))


def test_fps_first_pick_is_farthest_from_start() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.0, 1.0, (500, 3))
    start = np.array([0.3, -0.2, 0.1])
    idx = farthest_point_sampling(pts, 3, start)
    assert idx[0] == np.argmax(np.linalg.norm(pts - start, axis=1))


def _off_centre_meshes() -> list[trimesh.Trimesh]:
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    box.apply_translation([0.3, -0.1, 0.05])
    cone = trimesh.creation.cone(radius=0.04, height=0.12, sections=32)  # bbox centre != centroid
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    sphere.apply_translation([-0.02, 0.01, 0.2])
    return [box, cone, sphere]


def test_keypoints_shape_determinism_and_centre_last() -> None:
    for mesh in _off_centre_meshes():
        kps = object_keypoints(mesh)
        assert kps.shape == (9, 3) and kps.dtype == np.float64
        np.testing.assert_array_equal(kps, object_keypoints(mesh))
        expected_centre = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
        np.testing.assert_allclose(kps[-1], expected_centre, atol=1e-15)
    box = _off_centre_meshes()[0]
    assert object_keypoints(box, num_keypoints=4).shape == (5, 3)
    assert not np.array_equal(object_keypoints(box, seed=1), object_keypoints(box, seed=0))


def test_keypoints_lie_on_the_surface() -> None:
    for mesh in _off_centre_meshes():
        kps = object_keypoints(mesh, num_samples=3000)
        assert _distance_to_surface(mesh, kps[:-1]).max() < 1e-9


def test_keypoints_are_spread_over_a_box() -> None:
    half = np.array([0.05, 0.1, 0.15])
    box = trimesh.creation.box(extents=2 * half)
    kps = object_keypoints(box)
    corners = np.array(list(itertools.product(*[(-h, h) for h in half])))
    # The surface point farthest from the centre is a corner, so the first keypoint is a sample next
    # to one (10,000 samples on 0.22 m^2 lie a few mm apart).
    assert np.linalg.norm(corners - kps[0], axis=1).min() < 0.01
    # Greedy FPS leaves a set that is as separated as it is covering: no two selected points
    # (centre included) are closer than the farthest any surface sample is from the selected set.
    samples, _ = trimesh.sample.sample_surface(box, 20000, seed=5)
    coverage = np.linalg.norm(samples[:, None] - kps[None], axis=2).min(axis=1).max()
    pairwise = np.linalg.norm(kps[:, None] - kps[None], axis=2)[np.triu_indices(len(kps), 1)]
    assert (
        pairwise.min() >= coverage - 0.01
    )  # 0.01: the 20,000 check samples vs the 10,000 FPS ones
    # And far better separated than a typical random choice of 8 surface points.
    rng = np.random.default_rng(6)
    random_min = [
        np.linalg.norm(s[:, None] - s[None], axis=2)[np.triu_indices(8, 1)].min()
        for s in (samples[rng.choice(len(samples), 8, replace=False)] for _ in range(200))
    ]
    assert pairwise.min() > np.percentile(random_min, 99)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros((5, 2)), 2, np.zeros(3)), r"points must have shape \(N, 3\)"),
        ((np.zeros((0, 3)), 1, np.zeros(3)), "at least one point"),
        ((np.full((5, 3), np.nan), 2, np.zeros(3)), "points must be finite"),
        ((np.zeros((5, 3)), 2, np.zeros(2)), r"start_point must have shape \(3,\)"),
        ((np.zeros((5, 3)), 2, np.array([0.0, np.inf, 0.0])), "start_point must be finite"),
        ((np.zeros((5, 3)), 6, np.zeros(3)), r"k must be in \[1, N=5\]"),
        ((np.zeros((5, 3)), 0, np.zeros(3)), r"k must be in \[1, N=5\]"),
        ((np.zeros((5, 3)), 2.0, np.zeros(3)), "k must be an int"),
    ],
)
def test_fps_invalid_arguments(args: tuple, match: str) -> None:
    for fps in (farthest_point_sampling, farthest_point_sampling_naive):
        with pytest.raises(ValueError, match=match):
            fps(*args)


def test_keypoints_invalid_arguments() -> None:
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match="trimesh.Trimesh"):
        object_keypoints(np.zeros((8, 3)))
    with pytest.raises(ValueError, match="positive area"):
        object_keypoints(trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]]))
    with pytest.raises(ValueError, match="num_keypoints must be a positive int"):
        object_keypoints(box, num_keypoints=0)
    with pytest.raises(ValueError, match="num_samples must be a positive int"):
        object_keypoints(box, num_samples=-5)
    with pytest.raises(ValueError, match="must not exceed num_samples"):
        object_keypoints(box, num_keypoints=20, num_samples=10)
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        bbox_centre(np.zeros((4, 4)))
