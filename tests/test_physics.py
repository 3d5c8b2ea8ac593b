"""Dropping the 11 MV-YCB objects into the bowl with pybullet."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from mv6d.data.synth.physics import (
    BowlConfig,
    PhysicsConfig,
    SceneGenerationError,
    _conservative_hull,
    bowl_inner_height_m,
    drop_objects,
    make_bowl_mesh,
)
from mv6d.data.synth.rigs import scene_rng



@pytest.fixture(scope="module")
def drops(models):
    """Scenes 0 and 1 of FixCam, with a 1 s stability check after settling, and their wall time."""
    out = []
    for scene_id in (0, 1):
        start = time.perf_counter()
        result = drop_objects(models, scene_rng("fixcam", scene_id, "physics"), verify_s=1.0)
        out.append((result, time.perf_counter() - start))
    return out


def _posed_vertices(models, T_world_obj):
    return [np.asarray(m.mesh.vertices) @ T[:3, :3].T + T[:3, 3] for m, T in zip(models, T_world_obj)]


def test_bowl_meshes_follow_the_profile():
    bowl = BowlConfig()
    R, Ro, h, t = bowl.rim_radius_m, bowl.outer_radius_m, bowl.depth_m, bowl.thickness_m
    for visual in (False, True):
        mesh = make_bowl_mesh(bowl, visual=visual)
        v = np.asarray(mesh.vertices)
        r = np.linalg.norm(v[:, :2], axis=1)
        assert r.max() == pytest.approx(Ro)
        # Every vertex lies on the inner paraboloid, the flat rim or (visual only) the outer paraboloid.
        on_inner = (r <= R + 1e-9) & np.isclose(v[:, 2], h * (r / R) ** 2, atol=1e-12)
        on_rim = (r >= R - 1e-9) & np.isclose(v[:, 2], h, atol=1e-12)
        on_outer = np.isclose(v[:, 2], -t + (h + t) * (r / Ro) ** 2, atol=1e-12)
        assert np.all(on_inner | on_rim | (on_outer if visual else False))
        assert on_outer[~on_rim].any() == visual
        # Faces on the inner surface point up (into the bowl).
        centres = mesh.triangles_center
        rc = np.linalg.norm(centres[:, :2], axis=1)
        inner_faces = (rc < 0.9 * R) & (centres[:, 2] > h * (rc / R) ** 2 - 1e-3)
        assert inner_faces.sum() > 100
        assert np.all(mesh.face_normals[inner_faces, 2] > 0)
    physics_mesh, visual_mesh = make_bowl_mesh(bowl), make_bowl_mesh(bowl, visual=True)
    assert len(physics_mesh.faces) < 1500 < len(visual_mesh.faces)  # coarse collision mesh
    assert np.asarray(visual_mesh.vertices)[:, 2].min() == pytest.approx(-t, abs=1e-4)
    np.testing.assert_allclose(bowl_inner_height_m(np.array([0.0, R / 2, R]), bowl), [0.0, h / 4, h])


def test_conservative_hull_contains_the_hull_and_stays_close(models):
    for m in (models[9], models[10]):  # banana and drill: the least box-like hulls
        points = np.asarray(m.mesh.convex_hull.vertices)
        tol = 0.002
        poly = _conservative_hull(points, tol)
        assert len(poly) < len(points) / 2
        # Contains every hull point: none lies outside the polytope's face planes.
        eq = ConvexHull(poly).equations
        assert (points @ eq[:, :3].T + eq[:, 3]).max() < 1e-9
        # At most tol larger: no polytope vertex lies more than tol outside the original hull.
        eq0 = ConvexHull(points).equations
        assert (poly @ eq0[:, :3].T + eq0[:, 3]).max(axis=1).max() <= tol + 1e-9


def test_objects_rest_inside_the_bowl(models, drops):
    bowl = BowlConfig()
    for result, _ in drops:
        T = result.T_world_obj
        assert T.shape == (len(models), 4, 4)
        np.testing.assert_allclose(T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.broadcast_to(np.eye(3), (11, 3, 3)), atol=1e-9)
        assert np.all(np.linalg.norm(T[:, :2, 3], axis=1) < bowl.rim_radius_m)
        heights = []
        for v in _posed_vertices(models, T):
            r = np.linalg.norm(v[:, :2], axis=1)
            assert v[:, 2].min() > -1e-3  # never below the bowl bottom
            inside = r < bowl.rim_radius_m
            clearance = v[inside, 2] - bowl_inner_height_m(r[inside], bowl)
            assert clearance.min() > -5e-3  # no vertex sinks more than 5 mm into the bowl (seen: <= 4 mm)
            heights.append(clearance.min())
        heights = np.array(heights)
        # The pile touches the bowl: contact margin + collision hulls up to 2 mm larger leave 2-3 mm.
        assert heights.min() < 5e-3
        assert np.sum(heights > 0.01) >= 2  # and some objects rest on others


def test_objects_are_at_rest(drops):
    for result, _ in drops:
        # One more simulated second moves no object by more than 5 mm (most by ~1 mm).
        assert result.verify_motion_m.max() < 5e-3, result.verify_motion_m
        assert np.median(result.verify_motion_m) < 2e-3
        assert result.lin_speed_mps.max() < 0.05


def test_objects_do_not_interpenetrate(models, drops):
    hulls = [ConvexHull(np.asarray(m.mesh.convex_hull.vertices)).equations for m in models]
    radii = [np.linalg.norm(np.asarray(m.mesh.vertices), axis=1).max() for m in models]
    for result, _ in drops:
        T = result.T_world_obj
        verts = _posed_vertices(models, T)
        worst = 0.0
        for j, eq in enumerate(hulls):
            T_obj_world = np.linalg.inv(T[j])
            for i, v in enumerate(verts):
                if i == j:
                    continue
                p = v @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
                p = p[np.linalg.norm(p, axis=1) < radii[j]]  # only points that can be inside hull j
                if len(p):
                    depth = -(p @ eq[:, :3].T + eq[:, 3]).max(axis=1)  # > 0: inside hull j by this much
                    worst = max(worst, float(depth.max()))
        assert worst < 4e-3  # contact slop only


def test_drop_is_deterministic_and_timed(models, drops):
    again = drop_objects(models, scene_rng("fixcam", 0, "physics"), verify_s=1.0)
    np.testing.assert_array_equal(again.T_world_obj, drops[0][0].T_world_obj)
    other = drops[1][0].T_world_obj
    assert np.abs(other[:, :3, 3] - again.T_world_obj[:, :3, 3]).max() > 0.01
    for result, wall_s in drops:
        print(f"physics: {wall_s:.2f} s wall (incl. 1 s check), {result.sim_time_s:.2f} s simulated, "
              f"{result.num_redrops} re-drops")
        assert wall_s < 20.0


@dataclass(frozen=True)
class _Box:
    obj_id: int
    name: str
    mesh: trimesh.Trimesh


def test_scene_generation_errors_name_the_scene_and_reason():
    boxes = [_Box(1, "box_a", trimesh.creation.box((0.05, 0.05, 0.05))), _Box(2, "box_b", trimesh.creation.box((0.04, 0.06, 0.03)))]
    # A bowl narrower than the objects: they cannot stay inside.
    tiny = PhysicsConfig(bowl=BowlConfig(rim_radius_m=0.02, depth_m=0.005, physics_spacing_m=0.01), max_redrops=1)
    with pytest.raises(SceneGenerationError, match=r"fixcam scene 5: objects .*box_.* left the bowl"):
        drop_objects(boxes, np.random.default_rng(0), tiny, scene_name="fixcam scene 5")
    # No time to settle: still moving.
    hurried = PhysicsConfig(max_settle_s=0.05, max_redrops=0)
    with pytest.raises(SceneGenerationError, match="scene 9: objects .* were still moving"):
        drop_objects(boxes, np.random.default_rng(0), hurried, scene_name="scene 9")


def test_input_errors():
    box = _Box(1, "box", trimesh.creation.box((0.05, 0.05, 0.05)))
    with pytest.raises(ValueError, match="models must hold at least one"):
        drop_objects([], np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"models\[0\] must have a trimesh.Trimesh .mesh"):
        drop_objects([object()], np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        drop_objects([box], 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="verify_s must be a finite number >= 0"):
        drop_objects([box], np.random.default_rng(0), verify_s=-1.0)
    with pytest.raises(ValueError, match="PhysicsConfig.time_step_s must be > 0"):
        PhysicsConfig(time_step_s=0.0)
    with pytest.raises(ValueError, match="sigma_spawn_m must be 3 numbers >= 0"):
        PhysicsConfig(sigma_spawn_m=(0.1, 0.1))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="BowlConfig.depth_m must be > 0"):
        BowlConfig(depth_m=0.0)
    with pytest.raises(ValueError, match="physics_spacing_m must be <= rim_radius_m / 2"):
        BowlConfig(physics_spacing_m=0.2)
