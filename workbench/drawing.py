"""The workbench's 3D scene as a function of the state and the last result.

:class:`SceneDrawing` owns the viser scene nodes. :meth:`SceneDrawing.draw` brings them to
``(state, result)``: nodes are created once and updated in place (positions, colours, images,
visibility), and a layer is sent again only when what it shows changed (a new scene, a new
result, another colour mode, object or mesh style), so a display change costs only its own data.
It is called from one thread (the app's painter); the gizmo's callbacks, which viser runs in its
own threads, only read the gizmo and hand its pose to ``on_drag``.

Frames: everything is drawn in the scene's world frame (z up). The fused cloud and the estimates,
which live in the reference frame (the TRUE frame of the first chosen camera), are placed with the
true reference pose; a camera's GIVEN pose is drawn where the model believes it is relative to
the reference camera (``T_world_ref @ T_ref_cam_given``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import viser

from mv6d.data.camera_noise import base_camera_poses
from mv6d.data.format import SceneRecord
from mv6d.data.models import ObjectModel
from mv6d.data.objects import CLASS_OBJ_IDS
from mv6d.geometry.se3 import (
    compose,
    quat_wxyz_to_matrix,
    rotation_angle_rad,
    transform_points,
)
from mv6d.pipeline import SceneRun
from workbench.layers import (
    cluster_points,
    decimate_mesh,
    metrics_markdown,
    object_colour,
    point_colours,
    pose_to_viser,
    raw_view_cloud,
    vote_segments,
    wire_faces,
)
from workbench.state import ALL_OBJECTS, LAYERS, WorkbenchState

__all__ = ["SceneDrawing", "metrics_text", "object_names"]

_TRUE, _REFERENCE, _UNUSED = (40, 40, 40), (20, 110, 230), (170, 170, 170)  # true-frustum colours
_GIVEN = (230, 30, 30)
_WIRE = (235, 235, 235)
_SOLID_CELL_M = 0.008  # display meshes: vertex clustering cells (see layers.decimate_mesh)
_WIRE_CELL_M = 0.016  # the GT wireframe: a quarter of the 8 mm mesh's lines, still each object's outline
_PRECISION = "float16"
"""Point positions on the wire: half the bytes of float32; within 1 m of the origin (the scenes'
objects and cameras) a step is at most 0.5 mm, an eighth of the smallest point drawn (2-4 mm)."""


def object_names(scene: SceneRecord, models: Mapping[int, ObjectModel]) -> list[str]:
    """Model names of the objects in ``scene``, by ascending obj_id (what the object choice offers)."""
    return [models[o].name for o in sorted(int(i) for i in scene.obj_ids) if o in models]


def metrics_text(ran: WorkbenchState, result: SceneRun, models: Mapping[int, ObjectModel] | None = None) -> str:
    """The metrics panel of ``result``, run for the state ``ran``: the per-object table and a
    line per camera dragged by hand (how far its given pose is from the unperturbed one);
    ``models`` name the objects of a live frame."""
    text = metrics_markdown(result, names=None if models is None else {o: m.name for o, m in models.items()})
    base = base_camera_poses(result.scene, result.settings.cameras)
    lines = []
    for view, T in sorted(ran.pose_overrides().items()):
        lines.append(
            f"- view {view}: {np.linalg.norm(T[:3, 3] - base[view][:3, 3]) * 1000:.1f} mm, "
            f"{math.degrees(float(rotation_angle_rad(base[view][:3, :3], T[:3, :3]))):.2f} deg"
        )
    if lines:
        text += "\n\n**Dragged by hand** (given pose vs unperturbed):\n" + "\n".join(lines)
    return text


class SceneDrawing:
    """The scene layers (cameras, clouds, votes, clusters, meshes, labels) and the gizmo."""

    def __init__(
        self,
        server: viser.ViserServer,
        models: Mapping[int, ObjectModel],
        keypoints: Mapping[int, np.ndarray],
        camera_poses: str,
        on_drag: Callable[[int, np.ndarray], None],
        on_error: Callable[[BaseException], None],
        classes: Sequence[int] = CLASS_OBJ_IDS,
    ) -> None:
        """
        Args:
            server: the viser server whose scene is drawn.
            models: object models by obj_id (meshes and names).
            keypoints: ``obj_id -> (8, 3)`` model keypoints (the true keypoints' layer).
            camera_poses: base of the given poses, "true" or "nominal" (where the gizmo starts).
            on_drag: ``(camera, (4, 4) world pose)`` when the gizmo is dragged (viser's thread).
            on_error: gets the exceptions of the gizmo's callback.
            classes: the network's classes (``ModelConfig.classes``): the objects drawn, in
                label order (their colours).
        """
        self.classes = tuple(classes)
        self.server = server
        self.models = models
        self.keypoints = dict(keypoints)
        self.camera_poses = camera_poses
        self._on_drag = on_drag
        self._on_error = on_error
        self.nodes: dict[str, Any] = {}
        """Scene nodes by path (created on first use)."""
        self.gizmo: Any = None
        """The transform gizmo (created when a camera is first chosen to drag)."""
        self._gizmo_view: int | None = None
        self._gizmo_key: tuple[int, int] | None = None  # (camera, id of the scene) it was placed for
        self._gizmo_dragged = False  # it shows a pose dragged by hand (not the given one)
        self._scene: SceneRecord | None = None  # what each group of layers shows now
        self._result: SceneRun | None = None
        self._colour_key: tuple[Any, ...] | None = None
        self._vote_key: tuple[Any, ...] | None = None
        self._wire: bool | None = None
        # obj_id -> {style: (vertices, faces)} of the GT meshes' two styles
        self._gt_shapes: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        server.scene.set_up_direction("+z")
        # Nothing here casts or receives shadows (the meshes are made without), so the default
        # light's shadow maps show nothing; without them software WebGL renders a frame faster
        # (one light instead of three shadow cascades, no shadow passes).
        server.scene.configure_default_lights(True, cast_shadow=False)
        for path, _ in LAYERS:
            self.nodes[path] = server.scene.add_frame(path, show_axes=False)

    def draw(self, state: WorkbenchState, result: SceneRun) -> None:
        """Show ``result`` with the display options of ``state`` (layers, colours, object, gizmo)."""
        if result.scene is not self._scene:
            self._draw_scene(result.scene)
            self._scene = result.scene
        if result is not self._result:
            self._draw_result(result)
            self._result = result
        with self.server.atomic():
            for path, _ in LAYERS:
                visible = path not in state.hidden_layers
                if self.nodes[path].visible != visible:
                    self.nodes[path].visible = visible
            self._draw_display(state, result)
        self._place_gizmo(state, result.scene)

    def _node(self, key: str, make: Callable[[], Any]) -> Any:
        """The scene node ``key``, created by ``make`` the first time."""
        if key not in self.nodes:
            self.nodes[key] = make()
        return self.nodes[key]

    def _draw_scene(self, scene: SceneRecord) -> None:
        """Per-scene layers: true cameras with images, raw clouds, GT meshes, the initial view."""
        scn = self.server.scene
        K = scene.intrinsics
        fov = 2.0 * math.atan(K.height / (2.0 * K.fy))
        thumb = scene.rgb[:, ::4, ::4]  # 4x smaller images: what a frustum needs, a 16th of the bytes
        with self.server.atomic():
            stale = [
                k for k in self.nodes
                if k.startswith(("/cameras/true/view", "/cameras/given/view", "/clouds/raw/view"))
                and int(k.rsplit("view", 1)[1].split("/")[0]) >= scene.num_views
            ]  # fmt: skip
            removed: list[str] = []
            for key in sorted(stale):  # a parent sorts before its children, which go with it
                node = self.nodes.pop(key)
                if not any(key.startswith(parent + "/") for parent in removed):
                    node.remove()
                removed.append(key)
            for v in range(scene.num_views):
                wxyz, pos = pose_to_viser(scene.T_world_cam[v])
                true = self._node(
                    f"/cameras/true/view{v}",
                    lambda v=v: scn.add_camera_frustum(
                        f"/cameras/true/view{v}", fov=fov, aspect=K.width / K.height, scale=0.08,
                        color=_TRUE, image=thumb[v], thickness=0.002,
                    ),
                )  # fmt: skip
                true.image = thumb[v]
                true.wxyz, true.position = wxyz, pos
                self._node(
                    f"/cameras/true/view{v}/label",
                    lambda v=v: scn.add_label(f"/cameras/true/view{v}/label", f"view {v}", anchor="bottom-center"),
                )
                given = self._node(
                    f"/cameras/given/view{v}",
                    lambda v=v: scn.add_camera_frustum(
                        f"/cameras/given/view{v}", fov=fov, aspect=K.width / K.height, scale=0.08,
                        color=_GIVEN, thickness=0.002, visible=False,
                    ),
                )  # fmt: skip
                given.visible = False
                pts, cols = raw_view_cloud(scene, v)
                raw = self._node(
                    f"/clouds/raw/view{v}",
                    lambda v=v, pts=pts, cols=cols: scn.add_point_cloud(
                        f"/clouds/raw/view{v}", pts, cols, point_size=0.002, precision=_PRECISION
                    ),
                )
                raw.points, raw.colors = pts, cols
            present = {int(o): k for k, o in enumerate(scene.obj_ids)}
            for obj_id in self.classes:
                for kind in ("gt", "pred"):
                    mesh = self._mesh_node(kind, obj_id)
                    if mesh is None:
                        continue
                    if kind == "gt":
                        mesh.visible = obj_id in present
                        if obj_id in present:
                            mesh.wxyz, mesh.position = pose_to_viser(scene.T_world_obj[present[obj_id]])
                    else:
                        mesh.visible = False
                label = self._node(f"/labels/obj{obj_id}", lambda o=obj_id: scn.add_label(f"/labels/obj{o}", "", visible=False))
                label.visible = False
        centre = scene.T_world_obj[:, :3, 3].mean(axis=0) if len(scene.obj_ids) else np.zeros(3)
        self.server.initial_camera.position = tuple(centre + _overview_offset(scene))
        self.server.initial_camera.look_at = tuple(centre)

    def _mesh_node(self, kind: str, obj_id: int) -> Any:
        """The (created once) mesh node of one class: ``kind`` "gt" or "pred"."""
        model = self.models.get(obj_id)
        if model is None:
            return None
        key = f"/meshes/{kind}/obj{obj_id}"
        if key not in self.nodes:
            vertices, faces = decimate_mesh(model.mesh.vertices, model.mesh.faces, cell_m=_SOLID_CELL_M)
            colour = object_colour(self.classes, obj_id)
            # No shadows: they cost most of a frame in software WebGL and show nothing here.
            if kind == "gt":
                # Lines are what software WebGL draws slowest (an 8 mm wireframe of the 11 objects
                # took over half of a 0.6 s frame): the wireframe style is a coarser mesh whose
                # faces hold each of its edges once or twice; the translucent style the solid mesh.
                wire_v, wire_f = decimate_mesh(model.mesh.vertices, model.mesh.faces, cell_m=_WIRE_CELL_M)
                self._gt_shapes[obj_id] = {"wireframe": (wire_v, wire_faces(wire_f)), "translucent": (vertices, faces)}
                self.nodes[key] = self.server.scene.add_mesh_simple(
                    key, wire_v, self._gt_shapes[obj_id]["wireframe"][1], color=_WIRE, wireframe=True, visible=False,
                    cast_shadow=False, receive_shadow=False,
                )  # fmt: skip
            else:
                self.nodes[key] = self.server.scene.add_mesh_simple(
                    key, vertices, faces, color=colour, visible=False, cast_shadow=False, receive_shadow=False
                )
        return self.nodes[key]

    def _draw_result(self, result: SceneRun) -> None:
        """Per-run layers: given cameras, true-frustum colours, predicted meshes, labels, fused points."""
        T_wr = result.trace.T_world_ref
        assert T_wr is not None  # the pipeline always passes the true reference pose
        scn = self.server.scene
        with self.server.atomic():
            T_ref_cam_given = result.sample.T_ref_cam.double().numpy()
            for v in range(result.scene.num_views):
                node = self.nodes[f"/cameras/given/view{v}"]
                if v in result.view_list:
                    T_given = compose(T_wr, T_ref_cam_given[result.view_list.index(v)])
                    node.wxyz, node.position = pose_to_viser(T_given)
                    node.visible = not np.allclose(T_given, result.scene.T_world_cam[v], atol=1e-6)
                else:
                    node.visible = False
                colour = _REFERENCE if v in result.view_list[:1] else (_TRUE if v in result.view_list else _UNUSED)
                self.nodes[f"/cameras/true/view{v}"].color = colour
            errors = {r.obj_id: r.errors for r in result.results}
            for obj_id in self.classes:
                obj = result.trace.objects[obj_id]
                mesh = self._mesh_node("pred", obj_id)
                label = self.nodes[f"/labels/obj{obj_id}"]
                if mesh is not None:
                    mesh.visible = obj.found
                    if obj.found and obj.T_world_obj is not None:
                        mesh.wxyz, mesh.position = pose_to_viser(obj.T_world_obj)
                if obj_id in errors and obj_id in self.models:
                    e = errors[obj_id]
                    add = "missed" if not math.isfinite(e.add_m) else f"ADD {e.add_m * 1000:.0f} mm"
                    present = list(result.scene.obj_ids)  # a scored object is one of the scene's
                    anchor_T = obj.T_world_obj if obj.found else result.scene.T_world_obj[present.index(obj_id)]
                    label.text = f"{self.models[obj_id].name} {add}"
                    label.position = anchor_T[:3, 3] + np.array([0.0, 0.0, 0.06])
                    label.visible = True
                else:
                    label.visible = False
            points = transform_points(T_wr, result.trace.points.astype(np.float64)).astype(np.float32)
            fused = self.nodes.get("/clouds/fused/points")
            if fused is None:
                colours = np.zeros_like(points, dtype=np.uint8)  # coloured by _draw_display
                self.nodes["/clouds/fused/points"] = scn.add_point_cloud(
                    "/clouds/fused/points", points, colours, point_size=0.004, precision=_PRECISION
                )
            else:
                fused.points = points

    def _selected_objects(self, state: WorkbenchState, result: SceneRun) -> list[int]:
        if state.selected_object == ALL_OBJECTS:
            return [o for o in self.classes if result.trace.objects[o].found]
        return [o for o, m in self.models.items() if m.name == state.selected_object]

    def _draw_display(self, state: WorkbenchState, result: SceneRun) -> None:
        """Display-dependent layers: GT mesh style, fused-cloud colours, votes and clusters."""
        scn = self.server.scene
        wire = state.gt_style == "wireframe"
        if wire != self._wire:
            for obj_id in self.classes:
                mesh = self._mesh_node("gt", obj_id)
                if mesh is not None:
                    mesh.vertices, mesh.faces = self._gt_shapes[obj_id]["wireframe" if wire else "translucent"]
                    mesh.wireframe = wire
                    mesh.opacity = None if wire else 0.35
                    mesh.color = _WIRE if wire else object_colour(self.classes, obj_id)
            self._wire = wire
        colour_key = (id(result), state.colour_mode)
        if colour_key != self._colour_key:
            self.nodes["/clouds/fused/points"].colors = point_colours(result, state.colour_mode)
            self._colour_key = colour_key
        selected = self._selected_objects(state, result)
        vote_key = (id(result), tuple(selected))
        if vote_key == self._vote_key:
            return
        self._vote_key = vote_key
        T_wr = result.trace.T_world_ref
        per_object = 80 if len(selected) == 1 else 15
        segments, seg_colours = vote_segments(result.trace, selected, max_points=per_object)
        if len(segments):
            world = transform_points(T_wr, segments.reshape(-1, 3).astype(np.float64)).reshape(-1, 2, 3).astype(np.float32)
            votes = self._node(
                "/votes/lines",
                lambda: scn.add_line_segments("/votes/lines", world, seg_colours, thickness=1.5, thickness_units="screen"),
            )
            votes.points, votes.colors = world, seg_colours
            votes.visible = True
        elif "/votes/lines" in self.nodes:
            self.nodes["/votes/lines"].visible = False
        pred, pred_c, gt, gt_c = cluster_points(result.trace, result.sample, self.keypoints, selected or list(self.classes))
        for name, pts, cols, shape in (("pred", pred, pred_c, "circle"), ("gt", gt, gt_c, "diamond")):
            key = f"/clusters/{name}"
            if len(pts) == 0:
                if key in self.nodes:
                    self.nodes[key].visible = False
                continue
            world = transform_points(T_wr, pts.astype(np.float64)).astype(np.float32)
            node = self._node(
                key,
                lambda k=key, w=world, c=cols, s=shape: scn.add_point_cloud(k, w, c, point_size=0.012, point_shape=s, precision=_PRECISION),
            )
            node.points, node.colors = world, cols
            node.visible = True

    # -- the gizmo ----------------------------------------------------------------------------

    def _place_gizmo(self, state: WorkbenchState, scene: SceneRecord) -> None:
        """Show the gizmo at the dragged camera's given pose (dragged or not), or hide it.

        It is moved only when the camera or the scene changes, or when a dragged pose was reset:
        during a drag the browser owns its pose, and setting it back to a slightly older one
        would make it jump.
        """
        view = state.drag_view
        if view is None or view >= scene.num_views:
            if self.gizmo is not None and self.gizmo.visible:
                self.gizmo.visible = False
            self._gizmo_key = None
            return
        T = state.manual_pose(view)
        key = (view, id(scene))
        if key == self._gizmo_key and (T is not None or not self._gizmo_dragged):
            self._gizmo_dragged = T is not None
            return
        self._gizmo_dragged = T is not None
        if self.gizmo is None:
            self.gizmo = self.server.scene.add_transform_controls("/gizmo", scale=0.12, depth_test=False)
            self.gizmo.on_update(self._on_gizmo)
        if T is None:
            T = base_camera_poses(scene, self.camera_poses)[view]
        self._gizmo_view = view
        self.gizmo.wxyz, self.gizmo.position = pose_to_viser(T)
        self.gizmo.visible = True
        self._gizmo_key = key

    def _on_gizmo(self, event: Any = None) -> None:
        """The gizmo moved: hand its pose to ``on_drag`` (viser's thread)."""
        view = self._gizmo_view
        if view is None or getattr(event, "phase", "update") == "start":
            return
        try:
            T = np.eye(4)
            T[:3, :3] = quat_wxyz_to_matrix(np.asarray(self.gizmo.wxyz, dtype=np.float64))
            T[:3, 3] = np.asarray(self.gizmo.position, dtype=np.float64)
            self._on_drag(view, T)
        except Exception as exc:
            self._on_error(exc)


def _overview_offset(scene: SceneRecord, distance_m: float = 0.75, elevation_deg: float = 60.0) -> np.ndarray:
    """``(3,)`` viewer offset from the objects: high above, between the first two cameras' azimuths
    (so that no frustum's image plane sits in front of the viewer)."""
    centres = scene.T_world_cam[:, :3, 3]
    azimuths = np.arctan2(centres[:, 1], centres[:, 0])
    if len(azimuths) > 1:
        # Half way along the shorter arc from camera 0 to camera 1.
        delta = (azimuths[1] - azimuths[0] + np.pi) % (2 * np.pi) - np.pi
        azimuth = azimuths[0] + delta / 2
    else:
        azimuth = azimuths[0] + np.pi / 4
    elevation = math.radians(elevation_deg)
    return distance_m * np.array(
        [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
    )
