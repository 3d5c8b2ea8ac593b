"""Generate an MV-YCB dataset on disk: many scenes, several worker processes, resumable.

Each scene is written into ``DATASET/.tmp/`` and renamed into place only when complete, so a
killed run leaves no half scene; a rerun skips the complete scenes. A scene that cannot be made is
reported with its id and the run goes on.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from mv6d.data import format as fmt

_worker_state: dict[str, object] = {}


@dataclass
class SceneOutcome:
    """What one worker reports about one scene."""

    scene_id: int
    status: str  # "written", "skipped" or "failed"
    message: str = ""
    obj_ids: list[int] = field(default_factory=list)
    visib_fract: list[list[float]] = field(default_factory=list)  # (V, K)


@dataclass
class GenerationReport:
    """Summary of a :func:`generate_dataset` run."""

    written: list[int]
    skipped: list[int]
    failed: dict[int, str]
    visib_fract_by_obj: dict[int, float]  # mean over views and scenes written in this run


def parse_scene_range(text: str) -> list[int]:
    """Parse "A:B" (B exclusive), "N" or "A:B,C" into a sorted list of scene ids."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if ":" in part:
                start, stop = (int(x) for x in part.split(":"))
                if stop <= start:
                    raise ValueError
                ids.update(range(start, stop))
            else:
                ids.add(int(part))
        except ValueError:
            raise ValueError(f"bad scene range {part!r}: expected 'A:B' with A < B, or an integer") from None
    if any(i < 0 for i in ids):
        raise ValueError(f"scene ids must be >= 0, got {text!r}")
    return sorted(ids)


def _init_worker(rig: str, models_dir: str, depth_noise_m: float, intrinsics: tuple | None = None) -> None:
    from mv6d.data.models import load_object_models
    from mv6d.data.synth.render import SceneRenderer
    from mv6d.geometry.camera import Intrinsics

    _worker_state["rig"] = rig
    _worker_state["models"] = load_object_models(Path(models_dir))
    _worker_state["renderer"] = SceneRenderer(Intrinsics(*intrinsics)) if intrinsics else SceneRenderer()
    _worker_state["depth_noise_m"] = depth_noise_m


def _close_worker() -> None:
    renderer = _worker_state.pop("renderer", None)
    if renderer is not None:
        renderer.close()  # type: ignore[attr-defined]
    _worker_state.clear()


def _make_scene(args: tuple[str, int]) -> SceneOutcome:
    from mv6d.data.synth.scene import synthesize_scene

    root, scene_id = Path(args[0]), args[1]
    final = fmt.scene_dir(root, scene_id)
    if final.is_dir() and fmt.is_complete_scene(final):
        return SceneOutcome(scene_id, "skipped")
    tmp = root / ".tmp" / f"{scene_id:06d}-{os.getpid()}"
    try:
        sample = synthesize_scene(
            str(_worker_state["rig"]),
            scene_id,
            _worker_state["models"],  # type: ignore[arg-type]
            renderer=_worker_state["renderer"],
            depth_noise_m=float(_worker_state["depth_noise_m"]),  # type: ignore[arg-type]
        )
        record = sample.to_record()
        shutil.rmtree(tmp, ignore_errors=True)
        fmt.save_scene(tmp, record)
        if final.exists():  # an incomplete leftover (e.g. edited by hand): replace it
            shutil.rmtree(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp, final)  # atomic on one file system: the scene appears complete or not at all
        return SceneOutcome(
            scene_id, "written", obj_ids=[int(i) for i in record.obj_ids], visib_fract=record.visib_fract().tolist()
        )
    except Exception as exc:  # report and go on with the other scenes
        shutil.rmtree(tmp, ignore_errors=True)
        detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        return SceneOutcome(scene_id, "failed", message=detail)


_INFO_NAMES = {"rig": "rig", "rig_config": "rig config", "models": "models folder (texture set)"}


def render_models_dir(models_dir: Path | None = None, textures: str | None = None) -> Path:
    """The models folder scenes are rendered with: ``models_dir`` where given, else the texture
    set ``textures`` (``mv6d.data.models.TEXTURE_SETS``; None: ``DEFAULT_TEXTURES``)."""
    from mv6d.data.models import DEFAULT_TEXTURES, TEXTURE_SETS

    if models_dir is not None:
        if textures is not None:
            raise ValueError("give a models folder or a texture set, not both")
        return Path(models_dir)
    name = DEFAULT_TEXTURES if textures is None else textures
    if name not in TEXTURE_SETS:
        raise ValueError(f"unknown texture set {name!r}; choose one of {sorted(TEXTURE_SETS)}")
    return TEXTURE_SETS[name]


def _texture_set_labels() -> dict[str, str]:
    """Texture set name -> how dataset_info.json names its folder: relative to the repository
    (a clone elsewhere names it alike)."""
    from mv6d.data.models import TEXTURE_SETS

    return {name: f"assets/{path.name}" for name, path in TEXTURE_SETS.items()}


def models_label(models_dir: Path) -> str:
    """How dataset_info.json names a models folder: one of :func:`_texture_set_labels` for the
    project's texture sets, else the folder as given."""
    from mv6d.data.models import TEXTURE_SETS

    for name, path in TEXTURE_SETS.items():
        if Path(models_dir).resolve() == path.resolve():
            return _texture_set_labels()[name]
    return str(models_dir)


def texture_set_of(label: str) -> str:
    """The texture set name (``real``, ``procedural``) of a ``models`` label of dataset_info.json,
    else the label itself (a user's models folder)."""
    return {v: k for k, v in _texture_set_labels().items()}.get(str(label), str(label))


def dataset_models_dir(root: Path | str) -> Path | None:
    """The models folder a generated dataset was rendered with (its ``dataset_info.json``
    ``models``: a texture set of this project, or a user's folder that still exists); None
    where the dataset does not record one."""
    from mv6d.data.models import TEXTURE_SETS

    try:
        label = json.loads((Path(root) / "dataset_info.json").read_text()).get("models")
    except (OSError, ValueError, AttributeError):
        return None
    if label is None:
        return None
    name = texture_set_of(label)
    if name in TEXTURE_SETS:
        return TEXTURE_SETS[name]
    return Path(label) if Path(label).is_dir() else None


def dataset_looks(root: Path | str):  # -> list[ObjectModel] | None
    """The object models a generated dataset's scenes were rendered with
    (:func:`dataset_models_dir`), whose colours the scenes show (``model_info(looks=)``); None
    where the dataset records none or they do not load (the metric models' colours serve)."""
    from mv6d.data.models import load_object_models

    d = dataset_models_dir(root)
    if d is None:
        return None
    try:
        return load_object_models(d)
    except (ValueError, OSError):
        return None


def write_dataset_files(root: Path, rig: str, models_dir: Path, intrinsics=None) -> None:
    """Dataset-level files: camera.json, dataset_info.json and a copy of the models folder (a
    BOP folder; a google_16k tree is not copied, the project's geometry scores it alike)."""
    from mv6d.data.synth.rigs import RIGS
    from mv6d.geometry.camera import MVYCB_INTRINSICS

    info = {"generator": "mv6d", "rig": rig, "rig_config": asdict(RIGS[rig]), "models": models_label(models_dir)}
    info_path = root / "dataset_info.json"
    if info_path.is_file():
        # completing a dataset must not mix scenes of two rigs or texture sets (e.g. after a default changed)
        old = json.loads(info_path.read_text())
        new = json.loads(json.dumps(info))  # tuples as lists, as stored
        for key in ("rig", "rig_config", "models"):
            if key in old and old[key] != new[key]:
                raise ValueError(
                    f"{root} holds scenes of another {_INFO_NAMES[key]} ({old[key]}, now {new[key]}); "
                    "choose another --out"
                )
    root.mkdir(parents=True, exist_ok=True)
    fmt.save_camera_json(root, intrinsics or MVYCB_INTRINSICS)
    fmt.dump_json(root / "dataset_info.json", info)
    source = Path(models_dir)
    target = root / "models"
    if not target.exists() and (source / "models_info.json").is_file():
        shutil.copytree(source, target)


def generate_dataset(
    rig: str,
    scene_ids: Sequence[int],
    out: Path,
    workers: int = 2,
    models_dir: Path | None = None,
    depth_noise_m: float = 0.0,
    progress: bool = True,
    textures: str | None = None,
    intrinsics=None,
) -> GenerationReport:
    """Generate (or complete) a dataset of ``scene_ids`` for ``rig`` under ``out``, rendering the
    objects of ``models_dir``, or of the texture set ``textures`` (see :func:`render_models_dir`),
    with ``intrinsics`` (an ``Intrinsics``; None: the MV-YCB camera)."""
    from tqdm import tqdm

    from mv6d.data.synth.rigs import RIGS

    if rig not in RIGS:
        raise ValueError(f"unknown rig {rig!r}; choose one of {sorted(RIGS)}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    models_dir = render_models_dir(models_dir, textures)
    write_dataset_files(out, rig, models_dir, intrinsics)
    shutil.rmtree(out / ".tmp", ignore_errors=True)  # leftovers of a killed run
    (out / ".tmp").mkdir(parents=True)

    outcomes: list[SceneOutcome] = []
    tasks = [(str(out), int(i)) for i in scene_ids]
    camera = None if intrinsics is None else (
        intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height
    )  # fmt: skip
    init_args = (rig, str(models_dir), depth_noise_m, camera)
    bar = tqdm(total=len(tasks), unit="scene", desc=f"generate {rig}", disable=not progress, dynamic_ncols=True)

    def record(outcome: SceneOutcome) -> None:
        outcomes.append(outcome)
        if outcome.status == "failed":
            bar.write(f"scene {outcome.scene_id} FAILED: {outcome.message}")
        bar.update(1)
        bar.set_postfix(failed=sum(o.status == "failed" for o in outcomes))

    if workers == 1:  # in this process: no start-up cost, and easy to debug
        _init_worker(*init_args)
        try:
            for task in tasks:
                record(_make_scene(task))
        finally:
            _close_worker()
    else:
        # spawn, not fork: OpenGL contexts and pybullet do not survive a fork.
        with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=init_args) as pool:
            for outcome in pool.imap_unordered(_make_scene, tasks):
                record(outcome)
    bar.close()
    shutil.rmtree(out / ".tmp", ignore_errors=True)
    fmt.save_split_json(out)

    sums: dict[int, list[float]] = {}
    for o in outcomes:
        for k, obj_id in enumerate(o.obj_ids):
            sums.setdefault(obj_id, []).extend(float(v[k]) for v in o.visib_fract)
    return GenerationReport(
        written=sorted(o.scene_id for o in outcomes if o.status == "written"),
        skipped=sorted(o.scene_id for o in outcomes if o.status == "skipped"),
        failed={o.scene_id: o.message for o in outcomes if o.status == "failed"},
        visib_fract_by_obj={k: float(np.mean(v)) for k, v in sorted(sums.items())},
    )
