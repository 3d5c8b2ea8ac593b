"""Offscreen rendering of a synthetic scene: RGB, depth and visible / full instance masks.

pyrender picks its OpenGL platform when it is imported, so this module calls
``mv6d.render_backend.configure_offscreen()`` first: it keeps ``PYOPENGL_PLATFORM`` if set,
otherwise probes EGL (Mesa llvmpipe or a GPU) and falls back to OSMesa (the probe runs in a
subprocess because a failed EGL context can leave PyOpenGL unusable; ~1.5 s once per process).

Per view, one reused ``pyrender.OffscreenRenderer`` (creating one is slow) makes: a lit RGBA
pass of the bowl and objects (4x MSAA by default), a segmentation pass (no multisampling, so its depth and
ids are exact pixel-centre values) that gives the depth and the visible masks, and a few
segmentation passes of objects alone for the full (unoccluded) masks; objects whose projected
bounding boxes do not overlap share a pass. The background panorama is not a mesh: it is looked
up per pixel by ray direction (an environment at infinity, like the paper's panorama photos)
and composited behind the RGBA render by its coverage, which keeps full-screen fragment
shading out of the software rasteriser (llvmpipe; a textured background sphere cost ~2x).
Shadows are off: pyrender 0.1.45's shadow pass uses ``np.infty``, which numpy 2 removed.

Multisampling is the main cost on llvmpipe: the lit pass takes ~2.6x longer with pyrender's
4x MSAA (about 0.36 s vs 0.14 s per 640 x 480 view of the 11 objects and the bowl, measured on
the 2 shared cores). ``SceneRenderer(msaa=False)`` trades antialiased edges for that time.

Cameras are OpenCV cameras (``T_world_cam``; x right, y down, z forward). pyrender's camera
looks along -z with y up, so its pose is ``T_world_cam @ diag(1, -1, -1, 1)``. pyrender's
intrinsics put pixel centres at half-integers; OpenCV's (conventions.md) at integers, so the
principal point is passed shifted by +0.5 px.
"""

from __future__ import annotations

import atexit
import functools
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import cv2
import numpy as np
import trimesh

from mv6d.render_backend import GL_LOCK, configure_offscreen, release_gl_context

configure_offscreen()

import pyrender  # noqa: E402  (must follow configure_offscreen)
import pyrender.renderer  # noqa: E402
from OpenGL.GL import GL_MULTISAMPLE, glDisable  # noqa: E402

from mv6d.data.synth.environment import Environment  # noqa: E402
from mv6d.data.synth.physics import BowlConfig, make_bowl_mesh  # noqa: E402
from mv6d.geometry.camera import MVYCB_INTRINSICS, Intrinsics  # noqa: E402

__all__ = ["RenderedViews", "SceneRenderer", "add_depth_noise", "panorama_background"]

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
_BOWL_ID = 255  # segmentation id of the bowl; objects are 1..K


@dataclass(frozen=True)
class RenderedViews:
    """Renders of V views of a scene with K objects (H x W images)."""

    rgb: np.ndarray
    """(V, H, W, 3) uint8 colour images."""
    depth_m: np.ndarray
    """(V, H, W) float32 z-depth in metres of the bowl and the objects; 0 where only background."""
    masks_visib: np.ndarray
    """(V, K, H, W) bool: pixels where object k is the nearest surface (disjoint over k)."""
    masks_full: np.ndarray
    """(V, K, H, W) bool: pixels object k covers when rendered alone."""


def add_depth_noise(depth_m: np.ndarray, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """Add zero-mean Gaussian noise of ``sigma_m`` metres to the valid (> 0) pixels of a depth map.

    Args:
        depth_m: (..., H, W) depth, metres, 0 = no measurement (stays 0).
        sigma_m: noise standard deviation, metres (>= 0).
        rng: random generator.

    Returns:
        float32 array of the same shape; noisy values are clipped to stay > 0.
    """
    if not (np.isfinite(sigma_m) and sigma_m >= 0):
        raise ValueError(f"sigma_m must be a finite number >= 0, got {sigma_m}")
    depth = np.asarray(depth_m, dtype=np.float32)
    valid = depth > 0
    noisy = depth + rng.normal(0.0, 1.0, size=depth.shape).astype(np.float32) * np.float32(sigma_m)
    return np.where(valid, np.maximum(noisy, np.float32(1e-4)), np.float32(0.0)).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _unit_rays_cam(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) unit camera-frame directions through the pixel centres (read-only, cached)."""
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones(u.shape)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays.setflags(write=False)
    return rays


def panorama_background(panorama: np.ndarray, T_world_cam: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """The panorama seen by a camera: each pixel shows the panorama in its ray's direction.

    Args:
        panorama: (P, 2P, 3) uint8 equirectangular image (``Environment.panorama`` layout).
        T_world_cam: (4, 4) OpenCV camera pose; only its rotation matters (panorama at infinity).
        intrinsics: the camera.

    Returns:
        (H, W, 3) uint8 image, bilinear lookup, wrapping around in azimuth.
    """
    ph, pw = panorama.shape[:2]
    if panorama.ndim != 3 or panorama.shape[2] != 3 or pw != 2 * ph:
        raise ValueError(f"panorama must have shape (P, 2P, 3), got {panorama.shape}")
    rays = _unit_rays_cam(intrinsics) @ np.asarray(T_world_cam, dtype=np.float64)[:3, :3].T
    polar = np.arccos(np.clip(rays[..., 2], -1.0, 1.0))
    azimuth = np.mod(np.arctan2(rays[..., 1], rays[..., 0]), 2.0 * np.pi)
    map_x = (azimuth / (2.0 * np.pi) * pw - 0.5).astype(np.float32)
    map_y = (polar / np.pi * ph - 0.5).astype(np.float32)
    return cv2.remap(panorama, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def _disjoint_groups(boxes: np.ndarray) -> list[list[int]]:
    """Greedy groups of indices whose (N, 4) boxes [x0, y0, x1, y1] (inclusive) do not overlap."""
    groups: list[list[int]] = []
    for i in range(len(boxes)):
        for group in groups:
            b = boxes[group]
            overlap = (b[:, 0] <= boxes[i, 2]) & (boxes[i, 0] <= b[:, 2]) & (b[:, 1] <= boxes[i, 3]) & (boxes[i, 1] <= b[:, 3])
            if not overlap.any():
                group.append(i)
                break
        else:
            groups.append([i])
    return groups


_SHARED_CONTEXTS: dict[tuple[int, int], pyrender.OffscreenRenderer] = {}


def offscreen_renderer(width: int, height: int) -> pyrender.OffscreenRenderer:
    """The process-wide offscreen renderer of one image size.

    Shared and never deleted: pyrender's EGL backend calls ``eglTerminate`` on the (shared)
    display when it deletes a context, which breaks every other context of the process.
    """
    key = (width, height)
    with GL_LOCK:
        if key not in _SHARED_CONTEXTS:
            if not _SHARED_CONTEXTS:
                atexit.register(_delete_shared_contexts)
            try:
                _SHARED_CONTEXTS[key] = pyrender.OffscreenRenderer(width, height)
            finally:
                release_gl_context()
        return _SHARED_CONTEXTS[key]


def _delete_shared_contexts() -> None:
    """At exit, while PyOpenGL still imports (its own finaliser at shutdown prints errors).
    Deleting the first context terminates the shared EGL display, so the others of a process
    that rendered several image sizes are dropped with it (the process is ending)."""
    if _SHARED_CONTEXTS:
        _SHARED_CONTEXTS.popitem()[1].delete()
        _SHARED_CONTEXTS.clear()


class SceneRenderer:
    """Renders scenes of the bowl, objects and a background panorama from OpenCV cameras.

    Reuse one instance for many scenes: model meshes are uploaded once and cached by object
    identity. All instances with the same image size share one OpenGL context, created by the
    first and kept until the process ends (see ``offscreen_renderer``). Not thread-safe.
    """

    def __init__(
        self, intrinsics: Intrinsics = MVYCB_INTRINSICS, znear_m: float = 0.05, zfar_m: float = 5.0, msaa: bool = True
    ) -> None:
        """Create a renderer (its OpenGL context is shared, see the class docstring).

        Args:
            intrinsics: the cameras' intrinsics (image size included).
            znear_m: near clipping plane, metres.
            zfar_m: far clipping plane, metres (24-bit depth: ~1e-6 m precision at 1 m).
            msaa: antialias the colour images with pyrender's 4x multisampling (~2.6x slower
                lit pass); depth and masks are exact pixel-centre values either way.
        """
        if not isinstance(intrinsics, Intrinsics):
            raise ValueError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
        if not 0 < znear_m < zfar_m:
            raise ValueError(f"need 0 < znear_m < zfar_m, got {znear_m} and {zfar_m}")
        self.intrinsics = intrinsics
        self.msaa = bool(msaa)
        self._camera = pyrender.IntrinsicsCamera(
            intrinsics.fx, intrinsics.fy, intrinsics.cx + 0.5, intrinsics.cy + 0.5, znear=znear_m, zfar=zfar_m
        )
        self._renderer: pyrender.OffscreenRenderer | None = offscreen_renderer(intrinsics.width, intrinsics.height)
        self._model_meshes: dict[int, tuple[trimesh.Trimesh, pyrender.Mesh, np.ndarray]] = {}
        self._bowl_geometry: dict[BowlConfig, trimesh.Trimesh] = {}

    def close(self) -> None:
        """Drop the cached meshes; this instance cannot render afterwards (idempotent)."""
        self._renderer = None
        self._model_meshes.clear()
        self._bowl_geometry.clear()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _model_mesh(self, mesh: trimesh.Trimesh) -> tuple[pyrender.Mesh, np.ndarray]:
        """The pyrender mesh of a model and its (N, 3) convex hull vertices (for image bounds)."""
        cached = self._model_meshes.get(id(mesh))
        if cached is None or cached[0] is not mesh:  # the cache holds the mesh: its id stays unique
            hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
            cached = (mesh, pyrender.Mesh.from_trimesh(mesh, smooth=True), hull)
            self._model_meshes[id(mesh)] = cached
        return cached[1], cached[2]

    def _image_boxes(self, hulls: list[np.ndarray], T_world_obj: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
        """(K, 4) pixel boxes [x0, y0, x1, y1] bounding each object's projection, 1 px margin.

        An object reaching behind the near plane gets the whole image (it cannot share a pass).
        """
        intr, znear = self.intrinsics, self._camera.znear
        T_cam_world = np.linalg.inv(T_world_cam)
        boxes = np.empty((len(hulls), 4))
        for k, hull in enumerate(hulls):
            T = T_cam_world @ T_world_obj[k]
            p = hull @ T[:3, :3].T + T[:3, 3]
            if p[:, 2].min() <= znear:
                boxes[k] = (0, 0, intr.width - 1, intr.height - 1)
                continue
            u = intr.fx * p[:, 0] / p[:, 2] + intr.cx
            v = intr.fy * p[:, 1] / p[:, 2] + intr.cy
            boxes[k] = (np.floor(u.min()) - 1, np.floor(v.min()) - 1, np.ceil(u.max()) + 1, np.ceil(v.max()) + 1)
        return boxes

    def _bowl_mesh(self, bowl: BowlConfig, env: Environment | None) -> pyrender.Mesh:
        geometry = self._bowl_geometry.get(bowl)
        if geometry is None:
            geometry = make_bowl_mesh(bowl, visual=True)
            self._bowl_geometry[bowl] = geometry
        v = np.asarray(geometry.vertices)
        # Top-down texture mapping over the outer diameter (glTF uv: v grows down the image).
        uv = 0.5 + np.stack([v[:, 0], -v[:, 1]], 1) / (2.0 * bowl.outer_radius_m)
        if env is None:
            material = pyrender.MetallicRoughnessMaterial(
                baseColorFactor=[0.8, 0.8, 0.8, 1.0], metallicFactor=0.0, roughnessFactor=0.6, doubleSided=True
            )
        else:
            material = pyrender.MetallicRoughnessMaterial(
                baseColorTexture=pyrender.Texture(source=env.bowl_texture, source_channels="RGB"),
                metallicFactor=0.0,
                roughnessFactor=env.bowl_roughness,
                doubleSided=True,
            )
        prim = pyrender.Primitive(
            positions=v.astype(np.float32),
            normals=np.asarray(geometry.vertex_normals, dtype=np.float32),
            texcoord_0=uv.astype(np.float32),
            indices=np.asarray(geometry.faces, dtype=np.uint32),
            material=material,
        )
        return pyrender.Mesh([prim])

    def render(
        self,
        models: Sequence[Any],
        T_world_obj: np.ndarray,
        T_world_cam: np.ndarray,
        environment: Environment | None = None,
        bowl: BowlConfig | None = BowlConfig(),
    ) -> RenderedViews:
        """Render V views of K posed models in the bowl.

        Args:
            models: K object models (``.mesh``: trimesh in metres, vertex colours or texture).
            T_world_obj: (K, 4, 4) object poses.
            T_world_cam: (V, 4, 4) OpenCV camera poses.
            environment: background, bowl texture and lights; None: grey bowl, black
                background, one head light per view (for tests).
            bowl: the bowl's shape (as simulated); None leaves the bowl out.

        Returns:
            ``RenderedViews`` with V images of the renderer's intrinsics.
        """
        # Any thread may render, one at a time; the context is released for the next one.
        with GL_LOCK:
            try:
                return self._render(models, T_world_obj, T_world_cam, environment, bowl)
            finally:
                release_gl_context()

    def _render(
        self,
        models: Sequence[Any],
        T_world_obj: np.ndarray,
        T_world_cam: np.ndarray,
        environment: Environment | None,
        bowl: BowlConfig | None,
    ) -> RenderedViews:
        if self._renderer is None:
            raise ValueError("this SceneRenderer was closed")
        K = len(models)
        if K >= _BOWL_ID:
            raise ValueError(f"models must hold fewer than {_BOWL_ID} objects, got {K}")
        T_world_obj = np.asarray(T_world_obj, dtype=np.float64)
        T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
        if len({id(m.mesh) for m in models}) != K:
            raise ValueError("models must not share a mesh object (each instance needs its own full mask)")
        if T_world_obj.shape != (K, 4, 4):
            raise ValueError(f"T_world_obj must have shape ({K}, 4, 4), got {T_world_obj.shape}")
        if T_world_cam.ndim != 3 or T_world_cam.shape[1:] != (4, 4) or len(T_world_cam) == 0:
            raise ValueError(f"T_world_cam must have shape (V, 4, 4) with V >= 1, got {T_world_cam.shape}")

        scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        obj_nodes, hulls = [], []
        for k, m in enumerate(models):
            mesh, hull = self._model_mesh(m.mesh)
            obj_nodes.append(_add(scene, mesh, T_world_obj[k]))
            hulls.append(hull)
        seg_map = {node: (k + 1, 0, 0) for k, node in enumerate(obj_nodes)}
        if bowl is not None:
            seg_map[_add(scene, self._bowl_mesh(bowl, environment), np.eye(4))] = (_BOWL_ID, 0, 0)
        head_light = None
        if environment is not None:
            scene.ambient_light = np.asarray(environment.ambient_rgb)
            for light in environment.lights:
                _add_light(scene, light)
        else:
            scene.ambient_light = np.full(3, 0.3)
            head_light = _add(scene, pyrender.DirectionalLight(intensity=3.0), np.eye(4))
        cam_node = _add(scene, self._camera, np.eye(4))

        H, W = self.intrinsics.height, self.intrinsics.width
        V = len(T_world_cam)
        rgb = np.empty((V, H, W, 3), np.uint8)
        depth = np.empty((V, H, W), np.float32)
        visib = np.empty((V, K, H, W), bool)
        full = np.zeros((V, K, H, W), bool)
        for v in range(V):
            pose_gl = T_world_cam[v] @ _GL_FROM_CV
            scene.set_pose(cam_node, pose_gl)
            if head_light is not None:
                scene.set_pose(head_light, pose_gl)
            with _multisampling(self.msaa):
                rgba, _ = self._renderer.render(scene, pyrender.RenderFlags.RGBA)
            if environment is None:
                rgb[v] = rgba[..., :3]
            else:
                # MSAA resolved against a transparent black clear: colours are premultiplied by coverage.
                back = panorama_background(environment.panorama, T_world_cam[v], self.intrinsics)
                alpha = rgba[..., 3:4].astype(np.uint16)
                rgb[v] = np.minimum(rgba[..., :3] + (back * (255 - alpha) + 127) // 255, 255).astype(np.uint8)
            ids, depth[v] = self._renderer.render(scene, pyrender.RenderFlags.SEG, seg_map)
            for k in range(K):
                visib[v, k] = ids[..., 0] == k + 1
            # Full masks: objects alone, several per pass when their image boxes are disjoint.
            boxes = self._image_boxes(hulls, T_world_obj, T_world_cam[v])
            in_view = np.flatnonzero((boxes[:, 2] >= 0) & (boxes[:, 0] < W) & (boxes[:, 3] >= 0) & (boxes[:, 1] < H))
            for group in _disjoint_groups(boxes[in_view]):
                members = in_view[group]
                ids_alone, _ = self._renderer.render(
                    scene, pyrender.RenderFlags.SEG, {obj_nodes[k]: (k + 1, 0, 0) for k in members}
                )
                for k in members:
                    full[v, k] = ids_alone[..., 0] == k + 1
        return RenderedViews(rgb=rgb, depth_m=depth, masks_visib=visib, masks_full=full)


class _StableNode(pyrender.Node):
    """A scene node whose hash is its index in the scene, not its memory address.

    pyrender keeps nodes in sets and iterates them to sum the lights and to order draws, so
    with address-based hashes the float sums (hence ~1 in 10^6 pixel values) changed from run
    to run. Index hashes make the iteration order, and the images, reproducible.
    """

    def __init__(self, index: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._index = index

    def __hash__(self) -> int:
        return self._index

    def __eq__(self, other: object) -> bool:
        return self is other


def _add(scene: pyrender.Scene, obj: Any, pose: np.ndarray) -> pyrender.Node:
    """Add a mesh, light or camera at (4, 4) ``pose`` as a ``_StableNode``; return the node."""
    kind = "mesh" if isinstance(obj, pyrender.Mesh) else "light" if isinstance(obj, pyrender.Light) else "camera"
    node = _StableNode(len(scene.nodes), matrix=pose, **{kind: obj})
    scene.add_node(node)
    return node


@contextmanager
def _multisampling(enabled: bool) -> Iterator[None]:
    """Within the block, stop pyrender from enabling GL_MULTISAMPLE if ``enabled`` is False.

    pyrender has no switch for it: its forward pass calls ``glEnable(GL_MULTISAMPLE)`` for
    every colour render, so the module's ``glEnable`` is filtered for the duration of the call.
    """
    if enabled:
        yield
        return
    original = pyrender.renderer.glEnable

    def enable(cap: int) -> None:
        if cap == GL_MULTISAMPLE:
            glDisable(cap)  # it is on in a fresh context (OpenGL's initial state)
        else:
            original(cap)

    pyrender.renderer.glEnable = enable
    try:
        yield
    finally:
        pyrender.renderer.glEnable = original


def _add_light(scene: pyrender.Scene, light: Any) -> None:
    color = np.asarray(light.color_rgb, dtype=np.float64)
    position = np.asarray(light.position_m, dtype=np.float64)
    if light.kind == "directional":
        # pyrender's directional light shines along its node's -z: point +z back towards the light.
        z = position / np.linalg.norm(position)
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        _add(scene, pyrender.DirectionalLight(color=color, intensity=light.intensity), pose)
    elif light.kind == "point":
        pose = np.eye(4)
        pose[:3, 3] = position
        _add(scene, pyrender.PointLight(color=color, intensity=light.intensity), pose)
    else:
        raise ValueError(f"light.kind must be 'directional' or 'point', got {light.kind!r}")
