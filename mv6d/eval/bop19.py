"""BOP challenge (BOP19) files and scores of an eval document: what the BOP toolkit reads, and
the average recall it would report (``mv6d.metrics.bop19``).

Per run (method, view count) of the document, under ``OUT_DIR`` (in ``OUT_DIR/{V}views/`` when
the document has several view counts, whose objects differ):

- ``METHOD_DATASET-SPLIT.csv``: the estimates in the BOP results format (``mv6d.eval.bop_csv``).
  The toolkit splits the name at ``_`` into method and dataset info, and the dataset info at
  ``-`` into dataset, split and an optional split type; so the method name holds no ``_`` (the
  run's method and view count joined by ``-``, e.g. ``mv6d-3views``) and the dataset name
  neither ``_`` nor ``-`` (the dataset folder's name, letters and digits only, e.g.
  ``mvycbfixcam`` for ``data/mv-ycb-fixcam``).
- ``SPLIT_targets_bop19.json`` (one per view count): the toolkit's targets list, one record
  ``{"im_id", "inst_count", "obj_id", "scene_id"}`` per scene, image and object scored; the image
  is the reference view, in whose camera every pose is expressed. The objects are those the run
  scores (seen in at least one listed view, ``mv6d.metrics.scoring``); one hidden in the
  reference image has no visible surface there and fails VSD, as the toolkit scores it.
- ``RESULT_NAME/scores_bop19.json``: the toolkit's final scores (``bop19_average_recall``,
  ``..._vsd``, ``..._mssd``, ``..._mspd``, ``bop19_average_time_per_image``) and, per object,
  AR and the three average recalls with the instance count.

The toolkit needs the dataset registered in its ``dataset_params.py`` and the targets file in
the dataset folder; the scores here are computed the same way (the module docstring of
``mv6d.metrics.bop19``), with the project's meshes (their vertices for MSSD / MSPD, rendered
for VSD) and the dataset's depth images.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.data.format import load_scene, scene_dir

from mv6d.data.models import DEFAULT_MODELS_DIR, YCB_OBJECTS, ObjectModel, bop_object_ids, models_dir_layout
from mv6d.eval.bop_csv import bop_estimates_of_run, write_bop_csv
from mv6d.eval.document import EvalDocument, EvalRun, ObjectRecord
from mv6d.geometry.camera import Intrinsics
from mv6d.io import write_json_atomic
from mv6d.metrics.bop19 import (
    MSPD_REFERENCE_WIDTH_PX,
    VSD_TAUS,
    InstanceErrors,
    RecallReport,
    average_recalls,
    mspd,
    mssd,
    symmetry_transforms,
    vsd,
)

__all__ = [
    "bop_dataset_name",
    "format_scores",
    "parse_results_filename",
    "results_filename",
    "score_run",
    "scores_dict",
    "symmetries_of_models_dir",
    "targets_of_run",
    "write_bop19",
]

_TOKEN = re.compile(r"^[A-Za-z0-9]+$")


def results_filename(method: str, dataset: str, split: str) -> str:
    """``METHOD_DATASET-SPLIT.csv`` as the BOP toolkit parses it.

    Raises:
        ValueError: ``method`` empty or holding ``_``; ``dataset`` or ``split`` not made of
            letters and digits alone.
    """
    if not method or "_" in method or not re.fullmatch(r"[A-Za-z0-9-]+", method):
        raise ValueError(f"the method name must be letters, digits and '-' (no '_'), got {method!r}")
    for what, value in (("dataset", dataset), ("split", split)):
        if not _TOKEN.fullmatch(value):
            raise ValueError(f"the {what} name must be letters and digits only (no '_' or '-'), got {value!r}")
    return f"{method}_{dataset}-{split}.csv"


def parse_results_filename(name: str) -> tuple[str, str, str, str | None]:
    """``(method, dataset, split, split_type)`` of a results file name, by the toolkit's rule."""
    stem = Path(name).name.rsplit(".", 1)[0]
    parts = stem.split("_")
    if len(parts) < 2:
        raise ValueError(f"{name!r} is not METHOD_DATASET-SPLIT[-TYPE].csv")
    info = parts[1].split("-")
    if len(info) < 2:
        raise ValueError(f"{name!r}: the part after '_' must be DATASET-SPLIT[-TYPE], got {parts[1]!r}")
    return parts[0], info[0], info[1], info[2] if len(info) > 2 else None


def bop_dataset_name(data: str | Path) -> str:
    """The dataset name for the results file: the dataset folder's name, letters and digits only."""
    name = re.sub(r"[^a-z0-9]", "", Path(data).name.lower())
    return name or "mvycb"


def _method_name(run: EvalRun) -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", f"{run.method}-{run.views}views")


def _image_key(o: ObjectRecord) -> tuple[int, int, int]:
    return int(o.scene_id), int(o.view_list[0]), int(o.obj_id)


def targets_of_run(run: EvalRun) -> list[dict[str, int]]:
    """The BOP targets of a run: ``{"im_id", "inst_count", "obj_id", "scene_id"}`` per scene,
    reference image and object scored, sorted by scene, image and object."""
    counts: dict[tuple[int, int, int], int] = defaultdict(int)
    for o in run.objects:
        counts[_image_key(o)] += 1
    return [
        {"im_id": im, "inst_count": n, "obj_id": obj, "scene_id": scene} for (scene, im, obj), n in sorted(counts.items())
    ]


def symmetries_of_models_dir(models_dir: Path | None) -> dict[int, np.ndarray]:
    """``obj_id -> (S, 4, 4)`` symmetry transforms (metres) from a BOP folder's ``models_info.json``.

    The fields ``symmetries_discrete`` / ``symmetries_continuous`` of each entry are expanded by
    :func:`mv6d.metrics.bop19.symmetry_transforms`; an object without them (every object of the
    project's ``assets/models``, and every one of a YCB google_16k tree, which has no such
    file) has the identity alone.
    """
    d = Path(models_dir) if models_dir is not None else DEFAULT_MODELS_DIR
    if models_dir_layout(d) != "bop":
        return {i: np.eye(4)[None] for i in range(1, len(YCB_OBJECTS) + 1)}
    info = json.loads((d / "models_info.json").read_text())
    out = {}
    for obj_id in bop_object_ids(d):
        try:
            out[obj_id] = symmetry_transforms(info[str(obj_id)])
        except ValueError as exc:
            raise ValueError(f"{d / 'models_info.json'}, object {obj_id}: {exc}") from None
    return out


def _crop(depths: Sequence[np.ndarray], K: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """The depth maps cut to the box of the pixels the first two cover, and the shifted ``K``."""
    cover = (depths[0] > 0) | (depths[1] > 0)
    if not cover.any():
        return [d[:1, :1] for d in depths], K
    rows, cols = np.flatnonzero(cover.any(axis=1)), np.flatnonzero(cover.any(axis=0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    K = K.copy()
    K[0, 2] -= c0
    K[1, 2] -= r0
    return [d[r0:r1, c0:c1] for d in depths], K


def score_run(
    run: EvalRun,
    root: Path,
    models: Mapping[int, ObjectModel],
    symmetries: Mapping[int, np.ndarray] | None = None,
    renderers: dict[Intrinsics, Any] | None = None,
) -> RecallReport:
    """The BOP19 average recalls of one run of an eval document.

    Args:
        run: the run; every object needs its ground truth (``T_ref_obj_gt``); found objects are
            the estimates (score None counts as 1, as in the results file).
        root: the dataset root (the reference views' depth images and intrinsics).
        models: ``obj_id -> ObjectModel`` (mesh vertices and diameter, metres).
        symmetries: ``obj_id -> (S, 4, 4)``; None or a missing id = no symmetry.
        renderers: a cache ``Intrinsics -> ObjectDepthRenderer`` to reuse between calls.

    Raises:
        ValueError: an object without ground truth or model.
    """
    from mv6d.metrics.bop19_depth import ObjectDepthRenderer

    renderers = {} if renderers is None else renderers
    groups: dict[tuple[int, int, int], list[ObjectRecord]] = defaultdict(list)
    for o in run.objects:
        if o.T_gt is None:
            raise ValueError(
                f"{run.method} on {run.views} views: scene {o.scene_id}, obj_id {o.obj_id} has no ground-truth pose "
                "(T_ref_obj_gt); regenerate the document with `mv6d eval ... --json PATH`"
            )
        if o.obj_id not in models:
            raise ValueError(f"no object model for obj_id {o.obj_id} (have {sorted(models)})")
        groups[_image_key(o)].append(o)
    by_image: dict[tuple[int, int], list[tuple[int, int, int]]] = defaultdict(list)
    for key in groups:
        by_image[key[:2]].append(key)
    errors: list[InstanceErrors] = []
    for (scene_id, im_id), keys in sorted(by_image.items()):
        if not any(o.T_est is not None for k in keys for o in groups[k]):
            errors.extend(InstanceErrors.missed(*k, inst_count=len(groups[k])) for k in keys)
            continue
        scene = load_scene(scene_dir(root, scene_id), scene_id=scene_id, views=[im_id], with_full_masks=False)
        intr = scene.intrinsics
        if intr not in renderers:
            renderers[intr] = ObjectDepthRenderer(intr)
        renderer = renderers[intr]
        depth_test = scene.depth_m[0]
        K = intr.K
        scale = MSPD_REFERENCE_WIDTH_PX / intr.width
        for key in sorted(keys):
            records = groups[key]
            obj = key[2]
            model = models[obj]
            pts = np.asarray(model.mesh.vertices, dtype=np.float64)
            syms = None if symmetries is None else symmetries.get(obj)
            found = sorted((o for o in records if o.T_est is not None), key=lambda o: -(1.0 if o.score is None else o.score))
            found = found[: len(records)]  # the inst_count best: the toolkit's n_top = -1
            E, G = len(found), len(records)
            e_vsd = np.ones((E, G, len(VSD_TAUS)))
            e_mssd = np.full((E, G), np.inf)
            e_mspd = np.full((E, G), np.inf)
            if E:
                T_gt = np.stack([o.T_gt for o in records])
                T_est = np.stack([o.T_est for o in found])
                depth = renderer.render(model.mesh, np.concatenate([T_est, T_gt]))
                for e in range(E):
                    for g in range(G):
                        Re, te, Rg, tg = T_est[e, :3, :3], T_est[e, :3, 3], T_gt[g, :3, :3], T_gt[g, :3, 3]
                        e_mssd[e, g] = mssd(Re, te, Rg, tg, pts, syms) / model.diameter_m
                        with np.errstate(divide="ignore", invalid="ignore"):  # vertices at z = 0: inf or NaN, a failure
                            e_mspd[e, g] = mspd(Re, te, Rg, tg, K, pts, syms) * scale
                        crops, K_crop = _crop([depth[e], depth[E + g], depth_test], K)
                        e_vsd[e, g] = vsd(*crops, K_crop, model.diameter_m)
            scores = np.array([1.0 if o.score is None else o.score for o in found])
            errors.append(InstanceErrors(*key, G, scores, e_vsd, e_mssd, e_mspd))
    return average_recalls(errors)


def _average_time(run: EvalRun) -> float:
    """The toolkit's ``bop19_average_time_per_image``: -1 unless every estimate has a time."""
    times: dict[tuple[int, int], float] = {}
    for e in bop_estimates_of_run(run):
        if e.time_s < 0:
            return -1.0
        times[(e.scene_id, e.im_id)] = e.time_s
    return float(np.mean(list(times.values()))) if times else -1.0


def scores_dict(report: RecallReport, run: EvalRun, names: Mapping[int, str]) -> dict[str, Any]:
    """The ``scores_bop19.json`` content of one run."""
    return {
        "bop19_average_recall": report.ar,
        "bop19_average_recall_vsd": report.ar_vsd,
        "bop19_average_recall_mssd": report.ar_mssd,
        "bop19_average_recall_mspd": report.ar_mspd,
        "bop19_average_time_per_image": _average_time(run),
        "method": run.method,
        "views": run.views,
        "instances": report.instances,
        "objects": {
            str(obj): {"name": names.get(obj, str(obj)), **{k: v for k, v in row.items()}}
            for obj, row in sorted(report.per_object.items())
        },
        "recalls": {k: list(v) for k, v in report.recalls.items()},
    }


def format_scores(report: RecallReport, names: Mapping[int, str], title: str) -> str:
    """A table of AR_VSD, AR_MSSD, AR_MSPD and AR per object and over all instances."""
    lines = [title, f"{'object':24s} {'n':>5s} {'AR_VSD':>7s} {'AR_MSSD':>7s} {'AR_MSPD':>7s} {'AR':>7s}"]
    for obj, row in sorted(report.per_object.items()):
        lines.append(
            f"{names.get(obj, str(obj)):24s} {row['instances']:5d} {row['ar_vsd']:7.3f} {row['ar_mssd']:7.3f} "
            f"{row['ar_mspd']:7.3f} {row['ar']:7.3f}"
        )
    lines.append(
        f"{'ALL':24s} {report.instances:5d} {report.ar_vsd:7.3f} {report.ar_mssd:7.3f} {report.ar_mspd:7.3f} {report.ar:7.3f}"
    )
    return "\n".join(lines)


def write_bop19(
    out_dir: Path,
    doc: EvalDocument,
    models: Sequence[ObjectModel],
    symmetries: Mapping[int, np.ndarray] | None = None,
    root: Path | None = None,
    dataset: str | None = None,
    echo: Callable[[str], None] = print,
) -> list[Path]:
    """Write the results files, targets and scores of every run of ``doc`` (module docstring)
    and print each run's table with ``echo``.

    Args:
        out_dir: the folder to write (created).
        doc: the eval document.
        models: the object models evaluated (``load_object_models``).
        symmetries: ``obj_id -> (S, 4, 4)`` (:func:`symmetries_of_models_dir`); None = none.
        root: the dataset root; default ``doc.data``.
        dataset: the dataset name in the file names; default :func:`bop_dataset_name` of the root.

    Returns:
        The paths written.
    """
    root = Path(doc.data if root is None else root)
    dataset = bop_dataset_name(root) if dataset is None else dataset
    split = re.sub(r"[^A-Za-z0-9]", "", doc.split) or "test"
    by_id = {m.obj_id: m for m in models}
    names = {m.obj_id: m.name for m in models}
    view_counts = sorted({r.views for r in doc.runs})
    renderers: dict[Intrinsics, Any] = {}
    written: list[Path] = []
    for views in view_counts:
        folder = Path(out_dir) if len(view_counts) == 1 else Path(out_dir) / f"{views}views"
        runs = [r for r in doc.runs if r.views == views]
        targets = targets_of_run(runs[0])
        written.append(write_json_atomic(folder / f"{split}_targets_bop19.json", targets))
        for run in runs:
            if targets_of_run(run) != targets:
                raise ValueError(f"runs on {views} views score different objects ({run.method} differs from {runs[0].method})")
            name = results_filename(_method_name(run), dataset, split)
            written.append(write_bop_csv(folder / name, bop_estimates_of_run(run)))
            report = score_run(run, root, by_id, symmetries, renderers)
            scores_path = folder / name[: -len(".csv")] / "scores_bop19.json"
            written.append(write_json_atomic(scores_path, scores_dict(report, run, names)))
            echo(format_scores(report, names, f"BOP19 average recall: {run.method}, {views} views ({name})"))
    return written
