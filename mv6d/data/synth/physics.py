"""Drop objects into a shallow bowl with pybullet and return their resting poses.

The world frame is z up with its origin at the lowest point of the bowl's inner surface. The
bowl is a static concave triangle mesh (``GEOM_FORCE_CONCAVE_TRIMESH``) with large, uniform
triangles; every object collides through a simplified convex hull of its mesh (a polytope of
45..120 vertices that contains the hull and is at most ``hull_tolerance_m`` larger).

Convex hulls, not a V-HACD decomposition: the 11 YCB objects are nearly convex except the
banana (its hull is up to ~2 cm off the inner curve) and the drill's handle gap; decomposition
costs seconds per object plus a disk cache, multiplies the contact pairs per step (physics is
half of a scene's time), and hulls rest more stably on each other. Meshes therefore never
interpenetrate; at worst one floats a little above a neighbour's concave side. Resting
objects sit 1.5..3.5 mm above what carries them (Bullet's contact margin plus the hull
tolerance).

Each call runs in its own pybullet DIRECT client, which is always disconnected, so calls are
independent and the result depends only on the models, the generator state and the config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import pybullet as pb
import trimesh
from scipy.spatial import ConvexHull, Delaunay, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from mv6d.geometry.se3 import invert_transform, make_transform, matrix_to_quat_wxyz, rotation_angle_rad

__all__ = [
    "BowlConfig",
    "PhysicsConfig",
    "DropResult",
    "SceneGenerationError",
    "bowl_inner_height_m",
    "make_bowl_mesh",
    "drop_objects",
]


class SceneGenerationError(RuntimeError):
    """A scene could not be generated (objects kept leaving the bowl or would not settle)."""


@dataclass(frozen=True)
class BowlConfig:
    """A shallow bowl: a paraboloid shell with a flat rim, lowest inner point at the world origin."""

    rim_radius_m: float = 0.28
    """Radius of the inner surface at the rim, metres."""
    depth_m: float = 0.09
    """Height of the rim above the inner bottom, metres (wall slope at the rim: 33 degrees; at
    8 cm late drops rolled onto the rim in 1 of 6 scenes)."""
    rim_width_m: float = 0.015
    """Width of the flat ring on top of the wall, metres."""
    thickness_m: float = 0.012
    """Wall thickness below the inner bottom, metres (only the rendered outer surface has it)."""
    physics_spacing_m: float = 0.04
    """Vertex spacing of the collision mesh, metres. Uniform, fairly large triangles keep contact
    generation cheap: an object touches a handful of triangles (a polar mesh with tiny triangles
    at the centre was 12x slower per step)."""
    visual_spacing_m: float = 0.01
    """Vertex spacing of the rendered mesh, metres (chord error of the paraboloid < 0.1 mm)."""

    def __post_init__(self) -> None:
        for name in ("rim_radius_m", "depth_m", "rim_width_m", "thickness_m", "physics_spacing_m", "visual_spacing_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"BowlConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("physics_spacing_m", "visual_spacing_m"):
            if getattr(self, name) > self.rim_radius_m / 2:
                raise ValueError(
                    f"BowlConfig.{name} must be <= rim_radius_m / 2 = {self.rim_radius_m / 2}, got {getattr(self, name)}"
                )

    @property
    def outer_radius_m(self) -> float:
        """Radius of the outer edge of the rim, metres."""
        return self.rim_radius_m + self.rim_width_m


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation and spawning parameters of :func:`drop_objects`."""

    bowl: BowlConfig = field(default_factory=BowlConfig)
    """The bowl the objects fall into."""
    time_step_s: float = 1.0 / 240.0
    """Simulation step, seconds (pybullet's default)."""
    solver_iterations: int = 20
    """Constraint solver iterations per step (pybullet's default 50 costs 2x per step in a pile)."""
    gravity_mps2: float = 9.81
    """Gravity along -z, m/s^2."""
    density_kg_m3: float = 500.0
    """Uniform density of the objects' convex hulls (YCB objects: roughly 200..1000)."""
    hull_tolerance_m: float = 0.002
    """Collision shapes are convex polytopes containing the model's hull, at most this much
    larger (about 45..120 vertices instead of 300..3400: contact generation is 2..4x faster)."""
    friction: float = 1.0
    """Lateral friction coefficient of objects and bowl (high: at 0.7 piles kept creeping)."""
    friction_anchor: bool = True
    """Bullet friction anchors: keep resting contacts from drifting (slow creep in a pile)."""
    rolling_friction: float = 0.002
    """Rolling friction (stops cans from rolling forever), metres."""
    linear_damping: float = 0.04
    """Velocity damping of the objects, 1/s (pybullet's default)."""
    angular_damping: float = 0.04
    """Angular velocity damping of the objects, 1/s (pybullet's default)."""
    spawn_height_m: float = 0.30
    """Nominal spawn height of an object's centre above the bowl bottom, metres."""
    sigma_spawn_m: tuple[float, float, float] = (0.04, 0.04, 0.03)
    """Standard deviation of the 3D normal spawn offset along world x, y, z, metres."""
    spawn_clearance_m: float = 0.02
    """Minimum gap between a new object's bounding sphere and everything already spawned, metres."""
    drop_interval_s: float = 0.18
    """Simulated time between two consecutive drops, seconds."""
    settle_motion_m: float = 0.002
    """An object is at rest if its centre moved less than this over the last ``settle_hold_s``,
    metres. Bullet piles keep creeping by a few mm/s for seconds; 5 mm/s is at rest to a camera."""
    settle_rotation_rad: float = 0.02
    """...and it turned less than this (1.1 degrees), radians."""
    settle_hold_s: float = 0.4
    """Length of the window in which every object must be at rest, simulated seconds (0.2 s let
    slowly starting slides through: objects then moved up to 8 cm in the next second)."""
    max_settle_s: float = 4.0
    """Simulated time allowed after the last drop for everything to settle, seconds."""
    max_redrops: int = 3
    """Rounds of re-dropping objects that left the bowl or kept moving before giving up."""

    def __post_init__(self) -> None:
        positive = ("time_step_s", "hull_tolerance_m", "gravity_mps2", "density_kg_m3", "spawn_height_m", "drop_interval_s",
                    "settle_motion_m", "settle_rotation_rad", "settle_hold_s", "max_settle_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PhysicsConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("friction", "rolling_friction", "linear_damping", "angular_damping", "spawn_clearance_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PhysicsConfig.{name} must be >= 0, got {getattr(self, name)}")
        if len(self.sigma_spawn_m) != 3 or min(self.sigma_spawn_m) < 0:
            raise ValueError(f"PhysicsConfig.sigma_spawn_m must be 3 numbers >= 0, got {self.sigma_spawn_m}")
        if self.solver_iterations < 1 or self.max_redrops < 0:
            raise ValueError(
                "PhysicsConfig needs solver_iterations >= 1 and max_redrops >= 0, got "
                f"{self.solver_iterations} and {self.max_redrops}"
            )


@dataclass(frozen=True)
class DropResult:
    """Outcome of :func:`drop_objects` for K objects."""

    T_world_obj: np.ndarray
    """(K, 4, 4) resting object poses (object frame: the model's bbox-centred frame)."""
    lin_speed_mps: np.ndarray
    """(K,) speed of each centre of mass at the end, m/s."""
    ang_speed_radps: np.ndarray
    """(K,) angular speed of each object at the end, rad/s."""
    sim_time_s: float
    """Simulated time in total, seconds."""
    num_redrops: int
    """Objects re-dropped in total (0 when every object landed and settled at the first try)."""
    verify_motion_m: np.ndarray | None = None
    """(K,) distance each object's centre moved in ``verify_s`` more simulated seconds after
    settling (``drop_objects(..., verify_s > 0)``), metres; None when not asked for."""


def bowl_inner_height_m(r_m: np.ndarray, bowl: BowlConfig) -> np.ndarray:
    """Height of the bowl's inner surface at radius ``r_m`` (any shape, metres, <= rim radius)."""
    return bowl.depth_m * (np.asarray(r_m, dtype=np.float64) / bowl.rim_radius_m) ** 2


def _disk_mesh(radius_m: float, spacing_m: float, up: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat triangulated disk with near-uniform triangles.

    Interior points follow a sunflower spiral (even density), the boundary is a ring of points
    ``spacing_m`` apart, and the triangles are the 2D Delaunay triangulation.

    Returns:
        xy (N, 2) metres, faces (F, 3) counter-clockwise seen from +z if ``up`` else clockwise,
        and the indices (B,) of the boundary ring, in angular order.
    """
    n_inner = max(1, int(math.pi * radius_m**2 / spacing_m**2))
    i = np.arange(n_inner) + 0.5
    r = (radius_m - 0.5 * spacing_m) * np.sqrt(i / n_inner)
    theta = i * math.pi * (3.0 - math.sqrt(5.0))  # golden angle
    n_ring = max(8, math.ceil(2.0 * math.pi * radius_m / spacing_m))
    phi = 2.0 * math.pi * np.arange(n_ring) / n_ring
    xy = np.concatenate(
        [np.stack([r * np.cos(theta), r * np.sin(theta)], 1), radius_m * np.stack([np.cos(phi), np.sin(phi)], 1)]
    )
    faces = Delaunay(xy).simplices.copy()
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    ccw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 0
    flip = ccw != up
    faces[flip] = faces[flip][:, ::-1]
    return xy, faces, n_inner + np.arange(n_ring)


def _ring_strip(inner: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """Faces (2B, 3) joining two rings of B vertex indices each (same angular order)."""
    inner1, outer1 = np.roll(inner, -1), np.roll(outer, -1)
    return np.concatenate([np.stack([inner, outer, outer1], 1), np.stack([inner, outer1, inner1], 1)])


def make_bowl_mesh(bowl: BowlConfig, visual: bool = False) -> trimesh.Trimesh:
    """The bowl in world coordinates (metres), front faces pointing out of the material.

    Args:
        bowl: the bowl's shape.
        visual: False: the collision mesh (inner surface and flat rim, ``physics_spacing_m``);
            True: the rendered mesh (``visual_spacing_m``), with the outer surface too. Its
            parts have separate vertices so smooth shading keeps the rim's edges sharp.

    Returns:
        A mesh (not watertight; pybullet's static concave trimesh and the renderer need not).
    """
    spacing = bowl.visual_spacing_m if visual else bowl.physics_spacing_m
    xy, faces, ring = _disk_mesh(bowl.rim_radius_m, spacing, up=True)
    r = np.linalg.norm(xy, axis=1)
    inner = np.concatenate([xy, bowl_inner_height_m(r, bowl)[:, None]], axis=1)
    phi = np.arctan2(xy[ring, 1], xy[ring, 0])
    rim_outer = np.stack(
        [bowl.outer_radius_m * np.cos(phi), bowl.outer_radius_m * np.sin(phi), np.full(len(ring), bowl.depth_m)], 1
    )
    # The rim: its own copy of the inner boundary ring plus the outer boundary ring.
    n = len(inner)
    rim_vertices = np.concatenate([inner[ring], rim_outer])
    rim_faces = _ring_strip(n + np.arange(len(ring)), n + len(ring) + np.arange(len(ring)))
    vertices = [inner, rim_vertices]
    all_faces = [faces, rim_faces]
    if visual:
        xy_o, faces_o, ring_o = _disk_mesh(bowl.outer_radius_m, spacing, up=False)
        r_o = np.linalg.norm(xy_o, axis=1)
        z_o = -bowl.thickness_m + (bowl.depth_m + bowl.thickness_m) * (r_o / bowl.outer_radius_m) ** 2
        vertices.append(np.concatenate([xy_o, z_o[:, None]], axis=1))
        all_faces.append(faces_o + n + len(rim_vertices))
    return trimesh.Trimesh(np.concatenate(vertices), np.concatenate(all_faces), process=False)


def _conservative_hull(points: np.ndarray, tol_m: float, max_planes: int = 256) -> np.ndarray:
    """Vertices (N, 3) of a convex polytope with few vertices that CONTAINS the hull of ``points``.

    Starts from the bounding box and greedily adds the hull's face plane that the current
    polytope violates most, until no polytope vertex lies more than ``tol_m`` outside the hull.
    Dropping half-spaces can only enlarge the polytope, so the mesh never pokes through its
    collision shape (unlike a vertex subset), and contact points are off by at most ``tol_m``.
    """
    hull = ConvexHull(points)
    planes = np.unique(np.round(hull.equations, 9), axis=0)  # rows (n, d): n . x + d <= 0 inside
    lo, hi = points.min(0), points.max(0)
    eye = np.eye(3)
    chosen = [np.append(e, -hi[i]) for i, e in enumerate(eye)] + [np.append(-e, lo[i]) for i, e in enumerate(eye)]
    inside = points.mean(0)
    for _ in range(max_planes):
        verts = HalfspaceIntersection(np.array(chosen), inside).intersections
        violation = verts @ planes[:, :3].T + planes[:, 3]
        if violation.max() <= tol_m:
            break
        chosen.append(planes[np.unravel_index(np.argmax(violation), violation.shape)[1]])
    verts = HalfspaceIntersection(np.array(chosen), inside).intersections
    return verts[ConvexHull(verts).vertices]


@dataclass(frozen=True)
class _BodyShape:
    """Collision data of one object model, in its body frame B (centre of mass, principal axes)."""

    hull_vertices_B: np.ndarray  # (N, 3) metres
    mass_kg: float
    inertia_diag: np.ndarray  # (3,) kg m^2
    T_B_obj: np.ndarray  # (4, 4) maps model coordinates to body coordinates
    radius_m: float  # bounding-sphere radius about the model origin


_shape_cache: dict[int, tuple[trimesh.Trimesh, tuple[float, float], _BodyShape]] = {}


def _body_shape(mesh: trimesh.Trimesh, density: float, hull_tolerance_m: float) -> _BodyShape:
    """Collision shape of a model (cached per mesh object: the hull takes up to ~1 s)."""
    key = id(mesh)
    params = (density, hull_tolerance_m)
    cached = _shape_cache.get(key)
    # The cache keeps a reference to the mesh, so its id cannot be reused by another object.
    if cached is not None and cached[0] is mesh and cached[1] == params:
        return cached[2]
    points = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    hull = trimesh.Trimesh(_conservative_hull(points, hull_tolerance_m)).convex_hull
    hull.density = density
    com = np.asarray(hull.center_mass, dtype=np.float64)
    moments, axes = np.linalg.eigh(np.asarray(hull.moment_inertia, dtype=np.float64))
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    # Body frame B: centre of mass and principal axes, so pybullet's base frame is its inertial frame.
    T_B_obj = invert_transform(make_transform(axes, com))
    shape = _BodyShape(
        hull_vertices_B=(np.asarray(hull.vertices) - com) @ axes,
        mass_kg=float(hull.mass),
        inertia_diag=np.maximum(moments, 1e-9),
        T_B_obj=T_B_obj,
        radius_m=float(np.linalg.norm(np.asarray(mesh.vertices), axis=1).max()),
    )
    _shape_cache[key] = (mesh, params, shape)
    return shape


def _quat_xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = matrix_to_quat_wxyz(R)
    return [float(x), float(y), float(z), float(w)]  # pybullet's order


class _World:
    """A pybullet DIRECT world with the bowl and one body per object (not yet placed)."""

    def __init__(self, shapes: Sequence[_BodyShape], config: PhysicsConfig) -> None:
        self.config = config
        self.shapes = shapes
        self.cid = pb.connect(pb.DIRECT)
        try:
            self._build()
        except BaseException:
            pb.disconnect(self.cid)
            raise

    def _build(self) -> None:
        c, cid = self.config, self.cid
        pb.setGravity(0.0, 0.0, -c.gravity_mps2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=c.time_step_s,
            numSolverIterations=c.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        bowl = make_bowl_mesh(c.bowl)
        bowl_shape = pb.createCollisionShape(
            pb.GEOM_MESH,
            vertices=np.asarray(bowl.vertices).tolist(),
            indices=np.asarray(bowl.faces).reshape(-1).tolist(),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=cid,
        )
        self.bowl_id = pb.createMultiBody(0.0, bowl_shape, physicsClientId=cid)
        pb.changeDynamics(self.bowl_id, -1, lateralFriction=c.friction, physicsClientId=cid)
        self.body_ids: list[int] = []
        for k, s in enumerate(self.shapes):
            col = pb.createCollisionShape(pb.GEOM_MESH, vertices=s.hull_vertices_B.tolist(), physicsClientId=cid)
            # Park bodies far apart below the world until they are dropped.
            body = pb.createMultiBody(s.mass_kg, col, basePosition=[10.0 * (k + 1), 0.0, -50.0], physicsClientId=cid)
            pb.changeDynamics(
                body,
                -1,
                lateralFriction=c.friction,
                rollingFriction=c.rolling_friction,
                spinningFriction=c.rolling_friction,
                linearDamping=c.linear_damping,
                angularDamping=c.angular_damping,
                frictionAnchor=int(c.friction_anchor),
                localInertiaDiagonal=s.inertia_diag.tolist(),
                physicsClientId=cid,
            )
            self.body_ids.append(body)
        self.active = np.zeros(len(self.shapes), dtype=bool)

    def close(self) -> None:
        pb.disconnect(self.cid)

    def __enter__(self) -> _World:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def set_pose(self, k: int, T_world_obj: np.ndarray) -> None:
        """Place object k at (4, 4) ``T_world_obj`` with zero velocity, and make it active."""
        T_world_B = T_world_obj @ invert_transform(self.shapes[k].T_B_obj)
        body = self.body_ids[k]
        pb.resetBasePositionAndOrientation(
            body, T_world_B[:3, 3].tolist(), _quat_xyzw(T_world_B[:3, :3]), physicsClientId=self.cid
        )
        pb.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.cid)
        self.active[k] = True

    def poses(self) -> np.ndarray:
        """(K, 4, 4) current T_world_obj of all objects."""
        out = np.empty((len(self.body_ids), 4, 4))
        for k, body in enumerate(self.body_ids):
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            R = np.asarray(pb.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)
            out[k] = make_transform(R, np.asarray(pos)) @ self.shapes[k].T_B_obj
        return out

    def speeds(self) -> tuple[np.ndarray, np.ndarray]:
        """(K,) linear speeds (m/s) and (K,) angular speeds (rad/s)."""
        lin, ang = np.zeros(len(self.body_ids)), np.zeros(len(self.body_ids))
        for k, body in enumerate(self.body_ids):
            v, w = pb.getBaseVelocity(body, physicsClientId=self.cid)
            lin[k], ang[k] = np.linalg.norm(v), np.linalg.norm(w)
        return lin, ang

    def top_z(self) -> float:
        """Highest point of all active objects' collision boxes, metres (bowl rim if none)."""
        top = self.config.bowl.depth_m
        for k in np.flatnonzero(self.active):
            lo, hi = pb.getAABB(self.body_ids[k], physicsClientId=self.cid)
            top = max(top, hi[2])
        return top

    def step(self, n: int) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.cid)


def _check_models(models: Sequence[Any]) -> None:
    if len(models) == 0:
        raise ValueError("models must hold at least one object model, got an empty sequence")
    for i, m in enumerate(models):
        if not isinstance(getattr(m, "mesh", None), trimesh.Trimesh):
            raise ValueError(f"models[{i}] must have a trimesh.Trimesh .mesh, got {type(getattr(m, 'mesh', None)).__name__}")


def _spawn_pose(world: _World, k: int, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) random spawn pose of object k: above the bowl centre plus a 3D normal offset,
    uniformly random orientation, high enough to clear everything already in the world."""
    c = world.config
    R = Rotation.random(random_state=rng).as_matrix()
    offset = rng.normal(0.0, 1.0, size=3) * np.asarray(c.sigma_spawn_m)
    radius = world.shapes[k].radius_m
    z = max(c.spawn_height_m + offset[2], world.top_z() + radius + c.spawn_clearance_m)
    return make_transform(R, np.array([offset[0], offset[1], z]))


def _outside(world: _World, T_world_obj: np.ndarray) -> np.ndarray:
    """(K,) bool: active objects whose centre left the bowl (beyond the rim or below the bottom)."""
    b = world.config.bowl
    r = np.linalg.norm(T_world_obj[:, :2, 3], axis=1)
    z = T_world_obj[:, 2, 3]
    return world.active & ((r > b.rim_radius_m) | (z < -b.thickness_m))


def drop_objects(
    models: Sequence[Any],
    rng: np.random.Generator,
    config: PhysicsConfig | None = None,
    scene_name: str = "scene",
    verify_s: float = 0.0,
) -> DropResult:
    """Drop every model, one after another in random order, into the bowl and let them settle.

    Object k spawns above the bowl centre with a 3D normal offset (``config.sigma_spawn_m``) and
    a uniformly random orientation, and never overlapping what is already there. After the last
    drop the world is simulated until no object moves (more than ``settle_motion_m`` and
    ``settle_rotation_rad``) for ``settle_hold_s``. Objects
    that leave the bowl (immediately) or are still moving after ``max_settle_s`` are dropped
    again, for at most ``max_redrops`` rounds.

    Args:
        models: K object models (``.mesh``: trimesh in metres, origin at the bbox centre).
        rng: the scene's "physics" stream; the result is a pure function of its state.
        config: simulation parameters (defaults: ``PhysicsConfig()``).
        scene_name: label used in error messages, e.g. "fixcam scene 7".
        verify_s: a stability check: simulate this much longer after settling and report how far
            each object moved (``DropResult.verify_motion_m``); the poses returned are those at
            settling. 0 skips it.

    Returns:
        A ``DropResult`` with the (K, 4, 4) resting poses ``T_world_obj``.

    Raises:
        SceneGenerationError: objects still left the bowl or moved after all re-drop rounds.
    """
    _check_models(models)
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (math.isfinite(verify_s) and verify_s >= 0):
        raise ValueError(f"verify_s must be a finite number >= 0, got {verify_s}")
    config = config or PhysicsConfig()
    shapes = [_body_shape(m.mesh, config.density_kg_m3, config.hull_tolerance_m) for m in models]
    check_every = max(1, round(0.05 / config.time_step_s))  # settle checks every 50 ms
    hold_checks = max(1, math.ceil(config.settle_hold_s / (check_every * config.time_step_s)))
    max_checks = math.ceil(config.max_settle_s / (check_every * config.time_step_s))
    drop_steps = max(1, round(config.drop_interval_s / config.time_step_s))
    steps = 0
    redrops = 0
    with _World(shapes, config) as world:
        pending = list(rng.permutation(len(models)))
        for round_index in range(config.max_redrops + 1):
            for k in pending:
                world.set_pose(int(k), _spawn_pose(world, int(k), rng))
                world.step(drop_steps)
                steps += drop_steps
                for j in np.flatnonzero(_outside(world, world.poses())):  # fell out while others dropped
                    world.active[j] = False
                    world.set_pose(int(j), _spawn_pose(world, int(j), rng))
                    redrops += 1
            # Settled = no object moved more than the thresholds over the last hold window. Not
            # instantaneous velocities: contact jitter in a pile reaches ~1 rad/s with no net motion.
            history = [world.poses()]
            out = moving = np.zeros(len(models), dtype=bool)
            for _ in range(max_checks):
                world.step(check_every)
                steps += check_every
                history.append(world.poses())
                out = _outside(world, history[-1])
                if out.any():
                    break
                if len(history) > hold_checks:
                    moving = _moved(history[-hold_checks - 1], history[-1], config)
                    if not moving.any():
                        T, (lin, ang) = history[-1], world.speeds()
                        motion = None
                        if verify_s > 0:
                            world.step(round(verify_s / config.time_step_s))
                            motion = np.linalg.norm(world.poses()[:, :3, 3] - T[:, :3, 3], axis=1)
                        return DropResult(T, lin, ang, steps * config.time_step_s, redrops, motion)
            failed = np.flatnonzero(out if out.any() else moving)
            if round_index == config.max_redrops:
                reason = "left the bowl" if out.any() else f"were still moving {config.max_settle_s} s after the drop"
                raise SceneGenerationError(
                    f"{scene_name}: objects {[_name(models[i], i) for i in failed]} {reason} "
                    f"after {config.max_redrops} re-drop rounds"
                )
            for j in failed:
                world.active[j] = False
            pending = list(failed)
            redrops += len(pending)
    raise AssertionError("unreachable")


def _moved(T_before: np.ndarray, T_after: np.ndarray, config: PhysicsConfig) -> np.ndarray:
    """(K,) bool: objects whose pose changed by more than the settle thresholds."""
    shift = np.linalg.norm(T_after[:, :3, 3] - T_before[:, :3, 3], axis=1)
    turn = rotation_angle_rad(T_before[:, :3, :3], T_after[:, :3, :3])
    return (shift > config.settle_motion_m) | (turn > config.settle_rotation_rad)


def _name(model: Any, index: int) -> str:
    return str(getattr(model, "name", f"#{index}"))
