"""Object models: geometry, metric points, keypoints, diameter and symmetry of an object set.

Two kinds of ``models_dir`` are read, and both give models in metres:

- a BOP models folder (``models_info.json`` + ``obj_{id:06d}.ply`` in millimetres): any number of
  objects with any BOP ids (YCB-V numbers the drill 15; T-LESS has 30 objects), each in the
  folder's own object frame (the frame of its ground-truth poses). The project's own
  ``assets/models`` (written by ``scripts/build_models.py``, procedural vertex colours, see
  ``mv6d.data.textures``) is one: the 11 MV-YCB objects, ids 1..11, centred at their
  bounding-box centres. A models_info entry's ``name`` names its object (else
  ``obj_{id:06d}``); ``symmetries_discrete`` / ``symmetries_continuous`` mark it symmetric.
  Optional files: ``obj_{id:06d}_points.xyz`` (metric points, mm, one ``x y z`` per line) and
  ``keypoints.json`` (``{"<obj_id>": [[x, y, z] * 9]}``, mm, 8 keypoints then the centre). Where
  they are missing they are computed once and written beside the models (where the folder is
  writable), so the next load is fast.
- a YCB ``google_16k`` tree (``DIR/<name>/google_16k/textured.obj`` + ``texture_map.png``), the
  layout of the YCB downloads: the real scans with their UV texture, in metres in the original YCB
  frame. They are re-centred at the bounding-box centre; ``ObjectModel.t_obj_ycb`` records the
  offset (``p_obj = p_ycb + t_obj_ycb``). An optional ``DIR/keypoints.json`` (same schema as
  above, in the re-centred frame) and optional metric points ``DIR/<name>/points.xyz`` (the
  YCB-Video layout: metres, the original YCB frame, one ``x y z`` per line) are used where
  present. The project ships the real models in this layout in ``assets/ycb_google16k``, with the
  keypoints and metric points of ``assets/models`` (the same geometry), so both sets score alike.

Where a folder has no points or keypoints, they are computed deterministically from the mesh:
points by :func:`model_points`, keypoints by ``mv6d.pose.keypoints.object_keypoints(mesh, 8,
10000, seed=0)``. ``diameter_m`` is always the largest distance between two of ``points``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import cdist

from mv6d.assets import ASSETS_DIR
from mv6d.io import write_json_atomic, write_text_atomic
from mv6d.pose.keypoints import farthest_point_sampling, object_keypoints

# BOP obj_id = index + 1 (the MV-YCB order).
YCB_OBJECTS: tuple[str, ...] = (
    "002_master_chef_can",
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "007_tuna_fish_can",
    "008_pudding_box",
    "009_gelatin_box",
    "010_potted_meat_can",
    "011_banana",
    "035_power_drill",
)

DEFAULT_MODELS_DIR: Path = ASSETS_DIR / "models"
"""The 11 objects as a BOP models folder with procedural vertex colours: geometry, metric points
and keypoints for every metric, and the ``procedural`` texture set of the generator."""
REAL_TEXTURES_DIR: Path = ASSETS_DIR / "ycb_google16k"
"""The same 11 objects as the real textured YCB scans (google_16k tree): the ``real`` texture set."""
TEXTURE_SETS: dict[str, Path] = {"real": REAL_TEXTURES_DIR, "procedural": DEFAULT_MODELS_DIR}
"""What the generator renders the objects with, by name (``mv6d generate --textures``)."""
DEFAULT_TEXTURES = "real"
"""The texture set scenes are rendered with unless a models folder is given: the scanned YCB
textures, which the paper's MV-YCB renders and the objects on a user's table have."""

NUM_MODEL_POINTS = 3000  # metric points per model (YCB-Video's points.xyz has 2620)
NUM_KEYPOINTS = 8


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One object model in its ``obj`` frame, metres.

    Attributes:
        obj_id: BOP object id (>= 1).
        name: e.g. the YCB name ``"002_master_chef_can"``, or ``obj_{id:06d}`` for an unnamed
            BOP entry.
        mesh: Render mesh, metres, with vertex colours or a UV texture.
        points: ``(M, 3)`` float64 fixed surface points for the metrics, metres.
        keypoints: ``(9, 3)`` float64: 8 FPS keypoints, then the bounding-box centre last
            (the origin for the project's centred models), metres.
        diameter_m: Largest distance between two of ``points``, metres.
        symmetric: Whether the folder declares a BOP symmetry (``symmetries_discrete`` or
            ``symmetries_continuous``; False for all 11 MV-YCB objects). Which objects the
            ADD(-S) metric treats as symmetric is a separate rule (``mv6d.data.objects``).
        t_obj_ycb: ``(3,)`` translation from the original YCB scan frame to ``obj``, metres
            (``p_obj = p_ycb + t_obj_ycb``), or None where the folder does not record it.
    """

    obj_id: int
    name: str
    mesh: trimesh.Trimesh
    points: np.ndarray
    keypoints: np.ndarray
    diameter_m: float
    symmetric: bool
    t_obj_ycb: np.ndarray | None = None


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _check_points(points: np.ndarray, name: str, min_count: int = 1) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < min_count:
        raise ValueError(f"{name} must have shape (N, 3) with N >= {min_count}, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} must be finite, got NaN or inf")
    return p


def diameter_pair(points: np.ndarray) -> tuple[int, int]:
    """Indices ``(i, j)`` of the two points farthest apart.

    The pair is searched among the convex-hull vertices only (a farthest pair always lies on the
    hull), by brute force.

    Args:
        points: ``(N, 3)`` points spanning a volume (not all coplanar), any unit.
    """
    p = _check_points(points, "points", min_count=4)
    try:
        hull = ConvexHull(p).vertices
    except QhullError:
        raise ValueError("points must span a volume, got coplanar or repeated points") from None
    q = p[hull]
    best, pair = -1.0, (0, 0)
    for start in range(0, len(q), 512):  # blocks of rows keep the memory small
        d2 = cdist(q[start : start + 512], q, "sqeuclidean")
        r, c = divmod(int(np.argmax(d2)), len(q))
        if d2[r, c] > best:
            best, pair = float(d2[r, c]), (start + r, c)
    return int(hull[pair[0]]), int(hull[pair[1]])


def max_pairwise_distance(points: np.ndarray) -> float:
    """Largest distance between two of ``points`` (``(N, 3)``, not all coplanar), same unit."""
    p = _check_points(points, "points", min_count=4)
    i, j = diameter_pair(p)
    return float(np.linalg.norm(p[i] - p[j]))


def model_points(
    mesh: trimesh.Trimesh, num_points: int = NUM_MODEL_POINTS, num_samples: int = 10000, seed: int = 0
) -> np.ndarray:
    """Fixed, evenly spread surface points of a model, for the ADD / ADD-S metrics.

    Candidates are the mesh vertices plus ``num_samples`` area-uniform surface samples
    (``trimesh.sample.sample_surface`` with ``seed``). Farthest point sampling picks
    ``num_points`` of them, starting from one end of the vertices' farthest pair: the other end is
    then picked first, so the points keep the model's exact (vertex) diameter.

    Args:
        mesh: Model mesh, metres.
        num_points: Number of points ``M``, at most the number of candidates.
        num_samples: Surface samples added to the vertices as candidates.
        seed: Seed of the surface sampling.

    Returns:
        ``(M, 3)`` float64 surface points, metres, in the mesh frame; the same on every call.
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh must be a trimesh.Trimesh with faces, got {type(mesh).__name__}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    samples, _ = trimesh.sample.sample_surface(mesh, int(num_samples), seed=seed)
    candidates = np.concatenate([vertices, samples], axis=0)
    if not 2 <= num_points <= len(candidates):
        raise ValueError(f"num_points must be in [2, {len(candidates)}], got {num_points}")
    first, _ = diameter_pair(vertices)
    rest = farthest_point_sampling(candidates, int(num_points) - 1, candidates[first])
    return candidates[np.concatenate([[first], rest])]


# ----------------------------------------------------------------------------------------------
# BOP PLY output (the loader reads PLY with trimesh).


def save_model_ply(path: Path, mesh: trimesh.Trimesh, comment: str = "") -> None:
    """Write a mesh with vertex colours as a binary little-endian BOP PLY in millimetres.

    Vertex properties ``x y z nx ny nz red green blue`` (float32 / uint8), faces as
    ``vertex_indices`` lists; the bytes depend only on the mesh and ``comment``.

    Args:
        path: Output ``.ply`` file.
        mesh: Mesh in metres with per-vertex colours (``mesh.visual.vertex_colors``).
        comment: One header comment line (no newline).
    """
    if "\n" in comment:
        raise ValueError("comment must be one line, got a newline in it")
    if mesh.visual.kind != "vertex":
        raise ValueError(f"mesh must have per-vertex colours, got visual kind {mesh.visual.kind!r}")
    n_v, n_f = len(mesh.vertices), len(mesh.faces)
    vertex = np.empty(n_v, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    vertex["p"] = np.asarray(mesh.vertices) * 1000.0
    vertex["n"] = mesh.vertex_normals
    vertex["c"] = np.asarray(mesh.visual.vertex_colors)[:, :3]
    face = np.empty(n_f, dtype=[("k", "u1"), ("i", "<i4", 3)])
    face["k"] = 3
    face["i"] = mesh.faces
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {comment}"] if comment else []
    header += [f"element vertex {n_v}"]
    header += [f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")]
    header += [f"property uchar {a}" for a in ("red", "green", "blue")]
    header += [f"element face {n_f}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vertex.tobytes())
        f.write(face.tobytes())


# ----------------------------------------------------------------------------------------------
# Loading.


def _check_obj_id(obj_id: int) -> int:
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 1:
        raise ValueError(f"obj_id must be an int >= 1, got {obj_id!r}")
    return int(obj_id)


def _google_obj_path(models_dir: Path, name: str) -> Path:
    return models_dir / name / "google_16k" / "textured.obj"


def models_dir_layout(models_dir: Path) -> str:
    """``"bop"`` or ``"google_16k"``: which kind of models folder ``models_dir`` is."""
    d = Path(models_dir)
    if not d.is_dir():
        raise ValueError(f"models_dir must be an existing folder, got {d} (not a directory)")
    if (d / "models_info.json").is_file():
        return "bop"
    if any(_google_obj_path(d, name).is_file() for name in YCB_OBJECTS):
        return "google_16k"
    raise ValueError(
        f"models_dir {d} is neither a BOP models folder (models_info.json + obj_XXXXXX.ply) "
        f"nor a YCB google_16k tree (<name>/google_16k/textured.obj for the 11 MV-YCB objects)"
    )


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None


def _keypoints_from_file(path: Path, obj_id: int, name: str) -> np.ndarray:
    table = _read_json(path)
    if str(obj_id) not in table:
        raise ValueError(f"{path} has no keypoints for obj_id {obj_id} ({name})")
    kp = np.asarray(table[str(obj_id)], dtype=np.float64) / 1000.0
    if kp.shape != (NUM_KEYPOINTS + 1, 3):
        raise ValueError(f"{path}: keypoints of obj_id {obj_id} must have shape (9, 3), got {kp.shape}")
    return kp


def _finish(
    obj_id: int,
    name: str,
    mesh: trimesh.Trimesh,
    points: np.ndarray | None,
    keypoints: np.ndarray | None,
    symmetric: bool,
    t_obj_ycb: np.ndarray | None,
) -> ObjectModel:
    if points is None:
        points = model_points(mesh)
    if keypoints is None:
        keypoints = object_keypoints(mesh, num_keypoints=NUM_KEYPOINTS, num_samples=10000, seed=0)
    return ObjectModel(
        obj_id=obj_id,
        name=name,
        mesh=mesh,
        points=_readonly(points),
        keypoints=_readonly(keypoints),
        diameter_m=max_pairwise_distance(points),
        symmetric=symmetric,
        t_obj_ycb=None if t_obj_ycb is None else _readonly(t_obj_ycb),
    )


def bop_object_ids(models_dir: Path) -> list[int]:
    """The obj_ids of a BOP models folder's ``models_info.json``, ascending.

    Raises:
        ValueError: a key that is not a positive integer, or an entry that is not an object
            (the file and the key are named).
    """
    path = Path(models_dir) / "models_info.json"
    info = _read_json(path)
    if not isinstance(info, dict) or not info:
        raise ValueError(f"{path} must map obj_ids to entries, got {type(info).__name__} with no objects")
    ids = []
    for key, entry in info.items():
        if not (key.isdigit() and int(key) >= 1):
            raise ValueError(f"{path}: keys must be obj_ids >= 1, got {key!r}")
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: entry {key} must be an object, got {type(entry).__name__}")
        ids.append(int(key))
    return sorted(ids)


def _bop_name(entry: dict, obj_id: int) -> str:
    name = entry.get("name")
    return name if isinstance(name, str) and name else f"obj_{obj_id:06d}"


def _cache_beside(write: Callable[[], object], path: Path) -> None:
    """Write a computed file beside the models; a read-only folder is left as it is."""
    try:
        write()
    except OSError as exc:
        warnings.warn(f"could not cache {path} ({exc}); it is computed again on every load", stacklevel=3)


def _load_bop(models_dir: Path, obj_id: int, info: dict) -> ObjectModel:
    if str(obj_id) not in info:
        raise ValueError(
            f"{models_dir / 'models_info.json'} has no entry for obj_id {obj_id} "
            f"(it lists {', '.join(map(str, bop_object_ids(models_dir)))})"
        )
    entry = info[str(obj_id)]
    name = _bop_name(entry, obj_id)
    ply = models_dir / f"obj_{obj_id:06d}.ply"
    if not ply.is_file():
        raise ValueError(f"{ply} is missing: the models folder lacks obj_id {obj_id} ({name})")
    mesh = trimesh.load(ply, process=False, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{ply} holds no triangle mesh")
    mesh.apply_scale(1e-3)
    if mesh.visual.kind is None:
        raise ValueError(f"{ply} has neither vertex colours nor a texture")
    points_file = models_dir / f"obj_{obj_id:06d}_points.xyz"
    points = None
    if points_file.is_file():
        points = _check_points(np.loadtxt(points_file, ndmin=2) / 1000.0, str(points_file), min_count=4)
    kp_file = models_dir / "keypoints.json"
    kp_table = _read_json(kp_file) if kp_file.is_file() else {}
    keypoints = _keypoints_from_file(kp_file, obj_id, name) if str(obj_id) in kp_table else None
    symmetric = bool(entry.get("symmetries_discrete")) or bool(entry.get("symmetries_continuous"))
    t = entry.get("t_obj_ycb")
    t_obj_ycb = None if t is None else np.asarray(t, dtype=np.float64) / 1000.0
    model = _finish(obj_id, name, mesh, points, keypoints, symmetric, t_obj_ycb)
    if points is None:
        _cache_beside(lambda: write_text_atomic(points_file, _xyz_text(model.points * 1000.0)), points_file)
    if keypoints is None:

        def add_keypoints() -> None:
            # Re-read: another process may have added its objects meanwhile.
            table = _read_json(kp_file) if kp_file.is_file() else {}
            table[str(obj_id)] = np.round(model.keypoints * 1000.0, 6).tolist()
            write_json_atomic(kp_file, dict(sorted(table.items(), key=lambda kv: int(kv[0]))))

        _cache_beside(add_keypoints, kp_file)
    return model


def _xyz_text(points_mm: np.ndarray) -> str:
    return "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in points_mm)


def _load_google(models_dir: Path, obj_id: int) -> ObjectModel:
    if obj_id > len(YCB_OBJECTS):
        raise ValueError(f"a google_16k tree holds the obj_ids 1..{len(YCB_OBJECTS)} (YCB_OBJECTS), got {obj_id}")
    name = YCB_OBJECTS[obj_id - 1]
    path = _google_obj_path(models_dir, name)
    if not path.is_file():
        raise ValueError(f"{path} is missing: the google_16k tree lacks {name} (obj_id {obj_id})")
    mesh = trimesh.load(path, process=False, force="mesh")
    image = getattr(getattr(mesh.visual, "material", None), "image", None)
    if mesh.visual.kind != "texture" or image is None:
        raise ValueError(f"{path} has no UV texture (expected textured.mtl + texture_map.png next to it)")
    t_obj_ycb = -0.5 * (mesh.bounds[0] + mesh.bounds[1])
    mesh.apply_translation(t_obj_ycb)
    kp_file = models_dir / "keypoints.json"
    keypoints = _keypoints_from_file(kp_file, obj_id, name) if kp_file.is_file() else None
    points_file = models_dir / name / "points.xyz"
    points = None
    if points_file.is_file():
        points = _check_points(np.loadtxt(points_file, ndmin=2), str(points_file), min_count=4) + t_obj_ycb
    return _finish(obj_id, name, mesh, points, keypoints, False, t_obj_ycb)


def load_object_model(obj_id: int, models_dir: Path | None = None) -> ObjectModel:
    """Load one object model.

    Args:
        obj_id: BOP object id; in a google_16k tree 1..11 (``YCB_OBJECTS[obj_id - 1]``).
        models_dir: A BOP models folder or a YCB google_16k tree (see the module docstring);
            None for the project's ``assets/models``.
    """
    obj_id = _check_obj_id(obj_id)
    d = Path(models_dir) if models_dir is not None else DEFAULT_MODELS_DIR
    if models_dir_layout(d) == "bop":
        return _load_bop(d, obj_id, _read_json(d / "models_info.json"))
    return _load_google(d, obj_id)


def dataset_models_dir(data: Path | str) -> Path | None:
    """A dataset's own ``DATA/models`` folder where it has one, else None (the project's models)."""
    d = Path(data) / "models"
    return d if d.is_dir() else None


def load_object_models(models_dir: Path | None = None) -> list[ObjectModel]:
    """Load every object of a models folder, in obj_id order (see :func:`load_object_model`):
    each entry of a BOP folder's ``models_info.json``, the 11 MV-YCB objects of a google_16k tree.

    Raises:
        ValueError: if the folder is of neither kind, or lacks a listed object's files (named).
    """
    d = Path(models_dir) if models_dir is not None else DEFAULT_MODELS_DIR
    layout = models_dir_layout(d)
    if layout == "google_16k":
        missing = [n for n in YCB_OBJECTS if not _google_obj_path(d, n).is_file()]
        if missing:
            raise ValueError(f"google_16k tree {d} lacks {', '.join(missing)}")
        return [_load_google(d, i) for i in range(1, len(YCB_OBJECTS) + 1)]
    info = _read_json(d / "models_info.json")
    ids = bop_object_ids(d)
    missing = [f"{i} ({_bop_name(info[str(i)], i)})" for i in ids if not (d / f"obj_{i:06d}.ply").is_file()]
    if missing:
        raise ValueError(f"BOP models folder {d} lacks the mesh of obj_id {', '.join(missing)}")
    return [_load_bop(d, i, info) for i in ids]
