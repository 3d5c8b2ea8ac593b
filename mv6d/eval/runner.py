"""Evaluate methods and view counts on the scenes of a dataset; the eval JSON document.

Which objects count: the project's one rule (``mv6d.metrics.scoring``), an object with at least
one visible pixel in a listed view; every method is scored on that same set, so a method that
cannot see an object (``pvn3d`` on the reference view) fails it, as in the paper's comparison.
A missed object has distance ``null`` (infinite: a failure at every threshold).

View lists. ``views = v`` uses cameras ``(0, 1, ..., v - 1)``, camera 0 being the reference, on
every scene, so all methods and counts share the reference frame.

Unreadable scenes. A scene that fails to load is listed in every run's ``failures``; its objects
(read from ``scene_gt.json`` and ``scene_gt_info.json`` where those can still be read) count as
not found. A method that raises on a readable scene is listed the same way, for that run only.

The result is an :class:`mv6d.eval.document.EvalDocument` (its JSON form, the schema and the
meaning of every field: ``mv6d.eval.document``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from mv6d.data.format import load_scene_gt, load_scene_gt_info, pose_from_bop
from mv6d.data.generate import parse_scene_range
from mv6d.data.layouts import DatasetLayout, MvYcbLayout, open_dataset
from mv6d.eval.document import EvalDocument, EvalRun, ObjectRecord, as_pose
from mv6d.eval.methods import METHODS, MethodEstimate, MethodSettings, SingleViewCache, estimate_poses
from mv6d.metrics import ObjectResult
from mv6d.metrics.scoring import MISSED, OBJECT_RULE, score_poses
from mv6d.data.objects import ModelInfo

__all__ = [
    "SPLITS",
    "evaluate_scenes",
    "select_scene_ids",
    "view_list_of",
]

SPLITS: tuple[str, ...] = ("train", "test", "all")

_NO_SCENE_NOTE = "{m} (no scene could be evaluated)"


def select_scene_ids(root: Path | DatasetLayout, split: str, scenes: str | None = None) -> list[int]:
    """Scene ids of ``split`` ("train", "test" or "all" = both) of a dataset.

    Args:
        root: dataset root (any layout, ``mv6d.data.layouts``) or the opened dataset.
        split: which split.
        scenes: optional id filter, ``"A:B"`` (B exclusive), ``"N"`` or a comma list of both:
            the split's ids among these (e.g. ``"0:100"`` of the test split: 9, 19, ..., 99).

    Returns:
        Sorted scene ids.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    dataset = open_dataset(root)
    root = dataset.root
    ids = dataset.scene_ids(split)  # type: ignore[arg-type]
    if scenes is not None:
        wanted = set(parse_scene_range(scenes))
        ids = [s for s in ids if s in wanted]
    if not ids:
        where = "" if scenes is None else f" among scenes {scenes!r}"
        raise ValueError(f"split {split!r} of {root} holds no scenes{where}")
    return ids


def view_list_of(views: int) -> tuple[int, ...]:
    """The view list of a view count: cameras ``0 .. views - 1``, camera 0 the reference."""
    if isinstance(views, bool) or not isinstance(views, (int, np.integer)) or views < 1:
        raise ValueError(f"views must be an int >= 1, got {views!r}")
    return tuple(range(int(views)))


def _objects_from_files(
    dataset: DatasetLayout, scene_id: int, view_list: Sequence[int]
) -> tuple[list[tuple[int, np.ndarray]], str]:
    """``[(obj_id, T_ref_obj_gt)]`` of an unreadable scene from its JSON files, and a remark."""
    if not isinstance(dataset, MvYcbLayout):
        return [], "; no object is counted (its ground truth is read with its images in this layout)"
    path = dataset.where(scene_id)
    try:
        gts = load_scene_gt(path)
        ref = gts[int(view_list[0])]
        objects = [(int(g["obj_id"]), pose_from_bop(g["cam_R_m2c"], g["cam_t_m2c"])) for g in ref]
    except Exception as exc:  # noqa: BLE001 - any broken file: the objects cannot be counted
        return [], f"; its ground truth is unreadable too ({type(exc).__name__}: {exc}), so no object is counted"
    try:
        infos = load_scene_gt_info(path)
        seen = [any(infos[int(c)][k]["px_count_visib"] > 0 for c in view_list) for k in range(len(objects))]
        return [o for o, s in zip(objects, seen) if s], ""
    except Exception:  # noqa: BLE001 - no visibility: count every ground-truth object
        return objects, "; scene_gt_info.json unreadable, every ground-truth object counted"


def _finite_or_none(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def _object_record(view_list: tuple[int, ...], result: ObjectResult, estimate: MethodEstimate | None) -> ObjectRecord:
    """One object of one run from its scoring (``mv6d.metrics.scoring``); ``estimate`` None when
    the method failed on the scene (or the scene was unreadable)."""
    errors, T_est = result.errors, result.T_ref_obj_est
    score = None if T_est is None or estimate is None else estimate.scores.get(result.obj_id)
    return ObjectRecord(
        scene_id=int(result.scene_id),
        view_list=tuple(int(v) for v in view_list),
        obj_id=int(result.obj_id),
        name=result.name,
        found=result.found,
        add_m=_finite_or_none(errors.add_m),
        adds_m=_finite_or_none(errors.adds_m),
        add_or_adds_m=_finite_or_none(errors.add_or_adds_m),
        T_ref_obj_est=as_pose(T_est),
        T_ref_obj_gt=as_pose(result.T_ref_obj_gt),
        score=None if score is None else float(score),
        time_s=None if estimate is None else float(estimate.timings_ms.get("total", 0.0)) / 1e3,
    )


def _missed(scene_id: int, obj_id: int, T_gt: np.ndarray, info: ModelInfo) -> ObjectResult:
    """An object of an unreadable scene: counted, not found."""
    return ObjectResult(int(scene_id), int(obj_id), info.names[obj_id], MISSED, T_gt, None)


def check_objects_known(
    root: Path | DatasetLayout, scene_ids: Sequence[int], classes: Sequence[int], models: set[int]
) -> None:
    """Refuse, in one message, scenes with objects the network or the models do not know.

    Raises:
        ValueError: naming the unknown obj_ids and a scene of each (the scenes' scene_gt.json).
    """
    dataset = open_dataset(root)
    root = dataset.root
    unknown: dict[int, int] = {}
    for scene_id in scene_ids:
        try:
            listed = dataset.object_ids(scene_id)
        except (OSError, ValueError, KeyError, TypeError):
            continue  # an unreadable scene is reported as such by the evaluation
        for obj_id in listed:
            if obj_id not in classes or obj_id not in models:
                unknown.setdefault(obj_id, scene_id)
    if unknown:
        listed = ", ".join(f"{o} (scene {s})" for o, s in sorted(unknown.items()))
        raise ValueError(
            f"{root} holds objects the checkpoint or the models do not know: obj_id {listed}; "
            f"the checkpoint's classes are {tuple(classes)}, the models' obj_ids {tuple(sorted(models))}"
        )


def evaluate_scenes(
    model: torch.nn.Module,
    root: Path | DatasetLayout,
    scene_ids: Sequence[int],
    methods: Sequence[str],
    view_counts: Sequence[int],
    info: ModelInfo,
    settings: MethodSettings,
    *,
    checkpoint: str = "",
    split: str = "test",
    notes: Mapping[str, str] | None = None,
    progress: bool = True,
    symmetric_rule: str | None = "bop",
) -> EvalDocument:
    """Run every method at every view count on every scene; return the eval document.

    Args:
        model: the network serving every method.
        root: dataset root (any layout) or the opened dataset.
        scene_ids: scenes to evaluate.
        methods: names from ``METHODS``.
        view_counts: view counts (each uses ``view_list_of(count)``).
        info: object tables (``model_info``).
        settings: the run chain's (points per view, GIVEN camera poses and their noise,
            inference) and the fusion baselines' settings.
        checkpoint: recorded in the document.
        split: recorded in the document.
        notes: extra text per method, appended to the method's own notes.
        progress: show a tqdm bar over the scenes.
        symmetric_rule: the name of the rule ``info.symmetric`` was chosen by, recorded in the
            document (``mv6d.data.objects.symmetry_rule_name``).

    Returns:
        The document, one run per (method, view count) in the given order.

    Raises:
        ValueError: a run in which no scene could be scored (every scene unreadable, too few
            views, or the method failing on all of them: e.g. a network that outputs NaN).
    """
    methods = list(methods)
    bad = [m for m in methods if m not in METHODS]
    if not methods or bad:
        raise ValueError(f"methods must be a non-empty list of {METHODS}, got {methods}")
    counts = [int(v) for v in view_counts]
    if not counts or len(set(counts)) != len(counts):
        raise ValueError(f"view_counts must be a non-empty list of distinct counts, got {list(view_counts)}")
    lists = {v: view_list_of(v) for v in counts}
    ids = [int(s) for s in scene_ids]
    if not ids or len(set(ids)) != len(ids):
        raise ValueError(f"scene_ids must be a non-empty list of distinct ids, got {list(scene_ids)[:8]}")
    dataset = open_dataset(root)
    root = dataset.root
    notes = dict(notes or {})
    runs = {
        (m, v): {
            "method": m, "views": v, "notes": "", "report": None, "objects": [], "failures": [], "scene_extra": [],
        }  # fmt: skip
        for m in methods
        for v in counts
    }
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(ids, desc=f"eval {root.name}", unit="scene", dynamic_ncols=True)
    failed_scenes = 0
    for scene_id in bar if bar is not None else ids:
        try:
            scene = dataset.load(scene_id, with_full_masks=False)
            too_few = [v for v in counts if v > scene.num_views]
            if too_few:
                raise ValueError(f"scene has {scene.num_views} views, fewer than the view counts {too_few}")
            unknown = sorted({int(o) for o in scene.obj_ids} - set(info.names))
            if unknown:
                raise ValueError(
                    f"scene_gt.json lists obj_id {unknown}, which the object tables lack (they hold {sorted(info.names)})"
                )
        except Exception as exc:  # noqa: BLE001 - any unreadable scene is reported, not fatal
            failed_scenes += 1
            for (m, v), run in runs.items():
                objects, remark = _objects_from_files(dataset, scene_id, lists[v])
                if any(o not in info.names for o, _ in objects):
                    objects = [(o, T) for o, T in objects if o in info.names]
                    remark += "; objects of unknown ids are not counted"
                error = f"unreadable scene: {type(exc).__name__}: {exc}{remark}"
                run["failures"].append({"scene_id": scene_id, "error": error})
                run["objects"].extend(_object_record(lists[v], _missed(scene_id, o, T, info), None) for o, T in objects)
            message = f"scene {scene_id}: unreadable ({type(exc).__name__}: {exc}); its objects count as failures"
            if bar is not None:
                bar.write(message)
                bar.set_postfix(unreadable=failed_scenes)
            else:
                print(message)
            continue
        cache = SingleViewCache()
        for (m, v), run in runs.items():
            view_list = lists[v]
            try:
                estimate = estimate_poses(m, model, scene, view_list, info, settings, cache)
                run["notes"] = estimate.notes
                if estimate.extra:
                    run["scene_extra"].append({"scene_id": scene_id, **estimate.extra})
            except Exception as exc:  # noqa: BLE001 - one method failing on one scene is a result
                estimate = None
                run["failures"].append({"scene_id": scene_id, "error": f"{m}: {type(exc).__name__}: {exc}"})
            for result in score_poses(scene, view_list, {} if estimate is None else estimate.T_ref_obj, info):
                run["objects"].append(_object_record(view_list, result, estimate))
    if bar is not None:
        bar.close()
    for (m, v), run in runs.items():
        if len({f["scene_id"] for f in run["failures"]}) == len(ids):
            raise ValueError(
                f"no scene could be scored by {m} at {v} views (e.g. scene {ids[0]}: {run['failures'][0]['error']})"
            )

    out_runs = []
    for (m, v), run in runs.items():
        extra = notes.get(m, "")
        text = "; ".join(x for x in (run["notes"] or _NO_SCENE_NOTE.format(m=m), extra) if x)
        out_runs.append(EvalRun.of(m, v, run["objects"], text, run["failures"], run["scene_extra"]))
    return EvalDocument(
        checkpoint=str(checkpoint),
        data=str(root),
        split=split,
        cameras=settings.run.cameras,
        camera_noise_m=float(settings.run.noise.sigma_t_m),
        scene_ids=tuple(ids),
        points_per_view=settings.run.loader.points_per_view,
        inference=asdict(settings.run.inference),
        fusion=asdict(settings.fusion),
        camera_estimation=asdict(settings.camera_estimation),
        object_rule=f"{OBJECT_RULE}; view list = cameras 0..views-1",
        symmetric_rule=symmetric_rule,
        runs=tuple(out_runs),
    )
