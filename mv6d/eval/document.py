"""The eval JSON document (``mv6d eval --json``) as typed, immutable records.

The JSON keeps its schema and key names (files written by earlier versions load)::

    {"checkpoint", "data", "split", "cameras", "camera_noise_m", "scene_ids", "points_per_view",
     "inference", "fusion", "camera_estimation", "object_rule", "symmetric_rule",
     "runs": [{"method", "views", "notes", "report": AccuracyReport.to_dict() | null,
               "objects": [{"scene_id", "view_list", "obj_id", "name", "found",
                            "add_m", "adds_m", "add_or_adds_m", "T_ref_obj_est", "T_ref_obj_gt",
                            "score", "time_s"}],
               "failures": [{"scene_id", "error"}],
               "scene_extra": [{"scene_id", ...}]}]}

- Distances are metres, ``null`` when the object was not found (infinite: a failure at every
  threshold); poses are ``(4, 4)`` nested lists, object -> reference camera, metres.
- ``score`` (0..1) and ``time_s`` (the method's seconds on the scene) feed the BOP results file.
- ``report`` is null only for a run without any object; it is computed from the objects.
- ``scene_extra`` holds, per evaluated scene, a method's own diagnostics (``cosypose-unknown``:
  ``"camera_poses"``); empty for the other methods.
- ``symmetric_rule`` names which objects ADD(-S) scored with ADD-S (``bop``, ``posecnn`` or
  ``ids 13,16``; ``mv6d.data.objects``).
- The settings (``camera_noise_m`` ... ``symmetric_rule``) are null in documents of versions that did
  not record them; other top-level keys (e.g. the workbench cache's ``cache_key``) are kept as
  they are in :attr:`EvalDocument.extra`.

Documents written before the ADD(-S) keys were renamed (``adds_or_add_auc`` ...) load: their
reports are recomputed from the objects, whose distances always had today's names.

:class:`CheckpointSummary` is the small ``*.eval.json`` shipped beside a checkpoint: its reports
per view count on the FixCam and MovingCam test scenes (``scripts/make_results.py --summary``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.io import write_json_atomic
from mv6d.metrics import AccuracyReport, AccuracyRow, ObjectResult, PoseErrors, summarize

__all__ = [
    "DISTANCE_KEYS",
    "CheckpointSummary",
    "EvalDocument",
    "EvalRun",
    "Failure",
    "ObjectRecord",
    "SummaryPart",
    "as_pose",
    "load",
    "report_from_dict",
    "report_of_objects",
]

DISTANCE_KEYS: tuple[str, ...] = ("add_m", "adds_m", "add_or_adds_m")
"""The per-object distances (metres, None when not found)."""

_REGENERATE = "regenerate it with `mv6d eval ... --json PATH`"

Pose = tuple[tuple[float, ...], ...]
"""A ``(4, 4)`` transform as nested tuples (immutable, compares by value, JSON-shaped)."""

# Report keys of the versions before ADD(-S) was spelled add_or_adds everywhere.
_OLD_REPORT_KEYS = ("adds_or_add_auc", "adds_or_add_below_pct")


# -- checks that name the field ------------------------------------------------------------------


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _int(value: Any, where: str) -> int:
    if not _is_int(value):
        raise ValueError(f"{where} must be an int, got {value!r}")
    return int(value)


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{where} must be a string, got {value!r}")
    return value


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} must be a JSON object, got {type(value).__name__}")
    return value


def _list(value: Any, where: str) -> Sequence[Any]:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{where} must be a list, got {type(value).__name__}")
    return value


def _require(mapping: Any, keys: Iterable[str], where: str) -> Mapping[str, Any]:
    mapping = _mapping(mapping, where)
    missing = [k for k in keys if k not in mapping]
    if missing:
        names = ", ".join(repr(k) for k in missing)
        raise ValueError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {names}")
    return mapping


def _optional_number(value: Any, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number or null, got {value!r}")
    return float(value)


def _distance(value: Any, where: str) -> float | None:
    """A JSON distance: a number >= 0 (metres), or None = not found."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
        math.isfinite(value) and value >= 0
    ):
        raise ValueError(f"{where} must be a number >= 0 (metres) or null, got {value!r}")
    return float(value)


def as_pose(value: Any, where: str = "pose") -> Pose | None:
    """A ``(4, 4)`` transform (array or nested lists) as a :data:`Pose`; None stays None."""
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be a 4x4 list of numbers, got {value!r:.80}") from None
    if array.shape != (4, 4) or not np.isfinite(array).all():
        raise ValueError(f"{where} must be a finite 4x4 transform, got shape {array.shape}")
    return tuple(tuple(float(x) for x in row) for row in array)


def _pose_list(pose: Pose | None) -> list[list[float]] | None:
    return None if pose is None else [list(row) for row in pose]


def _at(where: str, exc: ValueError) -> ValueError:
    """``exc`` with its location in the document put in front (once)."""
    text = str(exc)
    return ValueError(text if text.startswith(where) else f"{where}: {text}")


def _plain(value: Any) -> Any:
    """A deep copy of JSON-shaped data (so a document does not share lists with its input)."""
    return json.loads(json.dumps(value, allow_nan=False))


# -- records -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectRecord:
    """One object scored in one run: its distances and poses in the reference camera's frame."""

    scene_id: int
    view_list: tuple[int, ...]
    """Camera indices of the run on this scene; the first is the reference frame."""
    obj_id: int
    name: str
    found: bool
    add_m: float | None
    adds_m: float | None
    add_or_adds_m: float | None
    """ADD(-S): ADD-S for symmetric classes, ADD otherwise; metres, None when not found."""
    T_ref_obj_est: Pose | None
    """The estimate, None when not found."""
    T_ref_obj_gt: Pose | None
    """The ground truth (None in documents that lack it)."""
    score: float | None = None
    """The method's confidence 0..1, None when not found or unknown."""
    time_s: float | None = None
    """The method's seconds on the scene, None when unknown."""

    def __post_init__(self) -> None:
        _int(self.scene_id, "scene_id")
        _int(self.obj_id, "obj_id")
        _str(self.name, "name")
        if not (isinstance(self.view_list, tuple) and self.view_list and all(_is_int(v) for v in self.view_list)):
            raise ValueError(f"view_list must be a non-empty tuple of ints, got {self.view_list!r}")
        if not isinstance(self.found, bool):
            raise ValueError(f"found must be true or false, got {self.found!r}")
        for key in DISTANCE_KEYS:
            _distance(getattr(self, key), key)
        for key in ("score", "time_s"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, float) and math.isfinite(value)):
                raise ValueError(f"{key} must be a finite float or None, got {value!r}")
        if self.found and (self.add_or_adds_m is None or self.T_ref_obj_est is None):
            raise ValueError("a found object needs a number for 'add_or_adds_m' and a pose 'T_ref_obj_est', got null")
        if not self.found and (self.T_ref_obj_est is not None or any(getattr(self, k) is not None for k in DISTANCE_KEYS)):
            raise ValueError("an object not found must have null distances and a null 'T_ref_obj_est'")

    def distance(self, key: str) -> float:
        """Distance ``key`` (one of ``DISTANCE_KEYS``) in metres, ``inf`` when not found."""
        if key not in DISTANCE_KEYS:
            raise ValueError(f"key must be one of {DISTANCE_KEYS}, got {key!r}")
        value = getattr(self, key)
        return math.inf if value is None else float(value)

    @property
    def errors(self) -> PoseErrors:
        """The three distances, ``inf`` when not found."""
        return PoseErrors(*(self.distance(k) for k in DISTANCE_KEYS))

    @property
    def T_est(self) -> np.ndarray | None:
        """``(4, 4)`` estimate as an array, or None."""
        return None if self.T_ref_obj_est is None else np.array(self.T_ref_obj_est)

    @property
    def T_gt(self) -> np.ndarray | None:
        """``(4, 4)`` ground truth as an array, or None."""
        return None if self.T_ref_obj_gt is None else np.array(self.T_ref_obj_gt)

    @classmethod
    def from_dict(cls, data: Any, where: str = "object") -> ObjectRecord:
        keys = ("scene_id", "view_list", "obj_id", "name", "found", *DISTANCE_KEYS, "T_ref_obj_est", "T_ref_obj_gt")
        d = _require(data, keys, where)
        try:
            views = _list(d["view_list"], "'view_list'")
            if not views or not all(_is_int(v) for v in views):
                raise ValueError(f"'view_list' must be a non-empty list of ints, got {views!r}")
            return cls(
                scene_id=_int(d["scene_id"], "'scene_id'"),
                view_list=tuple(int(v) for v in views),
                obj_id=_int(d["obj_id"], "'obj_id'"),
                name=_str(d["name"], "'name'"),
                found=d["found"],
                **{k: _distance(d[k], repr(k)) for k in DISTANCE_KEYS},
                T_ref_obj_est=as_pose(d["T_ref_obj_est"], "'T_ref_obj_est'"),
                T_ref_obj_gt=as_pose(d["T_ref_obj_gt"], "'T_ref_obj_gt'"),
                score=_optional_number(d.get("score"), "'score'"),
                time_s=_optional_number(d.get("time_s"), "'time_s'"),
            )
        except ValueError as exc:
            raise _at(where, exc) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_id": self.scene_id,
            "view_list": list(self.view_list),
            "obj_id": self.obj_id,
            "name": self.name,
            "found": self.found,
            **{k: getattr(self, k) for k in DISTANCE_KEYS},
            "T_ref_obj_est": _pose_list(self.T_ref_obj_est),
            "T_ref_obj_gt": _pose_list(self.T_ref_obj_gt),
            "score": self.score,
            "time_s": self.time_s,
        }


@dataclass(frozen=True)
class Failure:
    """A scene a run could not evaluate (its objects count as not found), and why."""

    scene_id: int
    error: str

    def __post_init__(self) -> None:
        _int(self.scene_id, "scene_id")
        _str(self.error, "error")

    @property
    def unreadable(self) -> bool:
        """Whether the scene itself could not be read (rather than a method failing on it)."""
        return self.error.startswith("unreadable")

    @classmethod
    def from_dict(cls, data: Any, where: str = "failure") -> Failure:
        d = _require(data, ("scene_id", "error"), where)
        try:
            return cls(_int(d["scene_id"], "'scene_id'"), _str(d["error"], "'error'"))
        except ValueError as exc:
            raise _at(where, exc) from None

    def to_dict(self) -> dict[str, Any]:
        return {"scene_id": self.scene_id, "error": self.error}


def report_from_dict(data: Any, where: str = "report") -> AccuracyReport:
    """Rebuild an ``AccuracyReport`` from its ``to_dict()`` form."""
    d = _require(data, ("max_threshold_m", "threshold_m", "classes", "all", "mean_of_classes"), where)
    try:
        return AccuracyReport(
            classes=tuple(AccuracyRow(**_mapping(row, "classes[]")) for row in _list(d["classes"], "'classes'")),
            all=AccuracyRow(**_mapping(d["all"], "'all'")),
            mean_of_classes=AccuracyRow(**_mapping(d["mean_of_classes"], "'mean_of_classes'")),
            max_threshold_m=float(d["max_threshold_m"]),
            threshold_m=float(d["threshold_m"]),
        )
    except TypeError as exc:
        raise ValueError(f"{where} must be an AccuracyReport.to_dict() mapping: {exc}") from None
    except ValueError as exc:
        raise _at(where, exc) from None


def _has_old_report_keys(data: Any) -> bool:
    return isinstance(data, Mapping) and isinstance(data.get("all"), Mapping) and any(k in data["all"] for k in _OLD_REPORT_KEYS)


def report_of_objects(objects: Sequence[ObjectRecord]) -> AccuracyReport | None:
    """The accuracy report of a run's objects (None when there are none)."""
    results = [ObjectResult(scene_id=o.scene_id, obj_id=o.obj_id, name=o.name, errors=o.errors) for o in objects]
    return summarize(results) if results else None


@dataclass(frozen=True)
class EvalRun:
    """One method on one view count over the document's scenes."""

    method: str
    views: int
    notes: str
    report: AccuracyReport | None
    """From ``objects`` (``report_of_objects``); None only when there are none."""
    objects: tuple[ObjectRecord, ...]
    failures: tuple[Failure, ...] = ()
    scene_extra: tuple[Mapping[str, Any], ...] = ()
    """Per evaluated scene, ``{"scene_id", ...}``: the method's own diagnostics."""

    def __post_init__(self) -> None:
        _str(self.method, "method")
        if not _is_int(self.views) or self.views < 1:
            raise ValueError(f"views must be an int >= 1, got {self.views!r}")
        _str(self.notes, "notes")
        if self.report is not None and not isinstance(self.report, AccuracyReport):
            raise ValueError(f"report must be an AccuracyReport or None, got {type(self.report).__name__}")
        for name, kind in (("objects", ObjectRecord), ("failures", Failure)):
            items = getattr(self, name)
            if not isinstance(items, tuple) or not all(isinstance(x, kind) for x in items):
                raise ValueError(f"{name} must be a tuple of {kind.__name__}")
        extra_ok = all(isinstance(x, Mapping) and "scene_id" in x for x in self.scene_extra)
        if not isinstance(self.scene_extra, tuple) or not extra_ok:
            raise ValueError("scene_extra must be a tuple of mappings, each with a 'scene_id'")

    @classmethod
    def of(
        cls,
        method: str,
        views: int,
        objects: Iterable[ObjectRecord],
        notes: str = "",
        failures: Iterable[Failure | Mapping[str, Any]] = (),
        scene_extra: Iterable[Mapping[str, Any]] = (),
    ) -> EvalRun:
        """A run with its report computed from ``objects`` (failures as records or plain dicts)."""
        objects = tuple(objects)
        return cls(
            method=method, views=views, notes=notes, report=report_of_objects(objects), objects=objects,
            failures=tuple(f if isinstance(f, Failure) else Failure.from_dict(f) for f in failures),
            scene_extra=tuple(_plain(dict(e)) for e in scene_extra),
        )  # fmt: skip

    @property
    def key(self) -> tuple[str, int]:
        return self.method, self.views

    def distances(self, key: str) -> np.ndarray:
        """``(n,)`` distances ``key`` (one of ``DISTANCE_KEYS``) of the objects, ``inf`` = missed."""
        if key not in DISTANCE_KEYS:
            raise ValueError(f"key must be one of {DISTANCE_KEYS}, got {key!r}")
        return np.array([o.distance(key) for o in self.objects], dtype=np.float64)

    @classmethod
    def from_dict(cls, data: Any, where: str = "run") -> EvalRun:
        d = _require(data, ("method", "views", "objects"), where)
        try:
            method = _str(d["method"], "'method'")
            views = _int(d["views"], "'views'")
        except ValueError as exc:
            raise _at(where, exc) from None
        objects = tuple(
            ObjectRecord.from_dict(o, f"{where}.objects[{j}]") for j, o in enumerate(_list(d["objects"], f"{where}: 'objects'"))
        )
        failures = tuple(
            Failure.from_dict(f, f"{where}.failures[{j}]")
            for j, f in enumerate(_list(d.get("failures", []), f"{where}: 'failures'"))
        )
        extra = _list(d.get("scene_extra", []), f"{where}: 'scene_extra'")
        for j, e in enumerate(extra):
            _require(e, ("scene_id",), f"{where}.scene_extra[{j}]")
        stored = d.get("report")
        if stored is None or _has_old_report_keys(stored):
            report = report_of_objects(objects)  # absent, or the keys before the rename: recompute
        else:
            report = report_from_dict(stored, f"{where}.report")
        notes = d.get("notes", "")
        try:
            return cls(method, views, _str(notes, "'notes'"), report, objects, failures, tuple(_plain(e) for e in extra))
        except ValueError as exc:
            raise _at(where, exc) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "views": self.views,
            "notes": self.notes,
            "report": None if self.report is None else self.report.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
            "failures": [f.to_dict() for f in self.failures],
            "scene_extra": [_plain(e) for e in self.scene_extra],
        }


_SETTINGS = (
    "camera_noise_m", "points_per_view", "inference", "fusion", "camera_estimation", "object_rule", "symmetric_rule",
)  # fmt: skip
_TOP_KEYS = ("checkpoint", "data", "split", "cameras", "scene_ids", "runs")


@dataclass(frozen=True)
class EvalDocument:
    """Every method and view count of one evaluation (``mv6d eval``), on one set of scenes."""

    checkpoint: str
    data: str
    """The dataset root evaluated."""
    split: str
    cameras: str
    """The camera poses given to the methods: "true" or "nominal"."""
    scene_ids: tuple[int, ...]
    runs: tuple[EvalRun, ...]
    camera_noise_m: float | None = None
    """Std of the Gaussian offsets on the given camera centres, metres (None: not recorded)."""
    points_per_view: int | None = None
    inference: Mapping[str, Any] | None = None
    """``InferenceConfig`` as a dict."""
    fusion: Mapping[str, Any] | None = None
    camera_estimation: Mapping[str, Any] | None = None
    object_rule: str | None = None
    symmetric_rule: str | None = None
    """Which objects ADD(-S) scored with ADD-S (``mv6d.data.objects.symmetry_rule_name``)."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Other top-level keys, kept as they are (e.g. the workbench cache's ``cache_key``)."""

    def __post_init__(self) -> None:
        for name in ("checkpoint", "data", "split", "cameras"):
            _str(getattr(self, name), name)
        if not isinstance(self.scene_ids, tuple) or not all(_is_int(s) for s in self.scene_ids):
            raise ValueError(f"scene_ids must be a tuple of ints, got {self.scene_ids!r:.80}")
        if not isinstance(self.runs, tuple) or not all(isinstance(r, EvalRun) for r in self.runs):
            raise ValueError("runs must be a tuple of EvalRun")
        twice = sorted({r.key for r in self.runs if sum(s.key == r.key for s in self.runs) > 1})
        if twice:
            raise ValueError(f"runs: (method, views) {twice} given more than once")
        if self.camera_noise_m is not None and not (math.isfinite(self.camera_noise_m) and self.camera_noise_m >= 0):
            raise ValueError(f"camera_noise_m must be a finite number >= 0 or None, got {self.camera_noise_m!r}")
        clash = sorted(set(self.extra) & {*_TOP_KEYS, *_SETTINGS})
        if clash:
            raise ValueError(f"extra must not hold the document's own keys, got {clash}")

    # -- runs

    def available(self) -> list[tuple[str, int]]:
        """``(method, views)`` of every run, in the document's order."""
        return [r.key for r in self.runs]

    def find_run(self, method: str, views: int) -> EvalRun | None:
        """The run of ``method`` on ``views`` views, or None."""
        return next((r for r in self.runs if r.method == method and r.views == views), None)

    def run(self, method: str, views: int | None = None) -> EvalRun:
        """The run of ``method`` on ``views`` views (any view count when None and only one matches).

        Raises:
            ValueError: no such run, or several match and ``views`` was not given; the message
                lists the runs the document has.
        """
        runs = [r for r in self.runs if r.method == method and (views is None or r.views == views)]
        have = ", ".join(f"{m} on {v} view{'s' if v != 1 else ''}" for m, v in self.available()) or "none"
        if not runs:
            on = "" if views is None else f" on {views} view{'s' if views != 1 else ''}"
            raise ValueError(f"the eval document of {self.data!r} has no run of {method!r}{on} (it has: {have})")
        if len(runs) > 1:
            raise ValueError(f"{len(runs)} runs of {method!r} in the eval document of {self.data!r}: pass views (it has: {have})")
        return runs[0]

    @property
    def unreadable_scenes(self) -> set[int]:
        """Scenes that could not be read (listed in the runs' failures)."""
        return {f.scene_id for r in self.runs for f in r.failures if f.unreadable}

    def with_extra(self, **extra: Any) -> EvalDocument:
        """The same document with these top-level keys set in ``extra`` (None removes one)."""
        merged = {k: v for k, v in {**self.extra, **extra}.items() if v is not None}
        return replace(self, extra=_plain(merged))

    # -- JSON

    @classmethod
    def from_dict(cls, data: Any) -> EvalDocument:
        """Check a parsed eval JSON and build the document; a ValueError names the bad field and
        where it is (e.g. ``runs[0].objects[3]: missing key 'obj_id'``)."""
        d = _require(data, _TOP_KEYS, "eval JSON")
        try:
            head = {k: _str(d[k], repr(k)) for k in ("checkpoint", "data", "split", "cameras")}
            ids = _list(d["scene_ids"], "'scene_ids'")
            if not all(_is_int(s) for s in ids):
                raise ValueError(f"'scene_ids' must be a list of ints, got {list(ids)[:8]}")
            noise = _optional_number(d.get("camera_noise_m"), "'camera_noise_m'")
            ppv = d.get("points_per_view")
            if ppv is not None and not _is_int(ppv):
                raise ValueError(f"'points_per_view' must be an int or null, got {ppv!r}")
            settings = {
                k: None if d.get(k) is None else _plain(dict(_mapping(d[k], repr(k))))
                for k in ("inference", "fusion", "camera_estimation")
            }
            rule = d.get("object_rule")
            if rule is not None:
                _str(rule, "'object_rule'")
            symmetric_rule = d.get("symmetric_rule")
            if symmetric_rule is not None:
                _str(symmetric_rule, "'symmetric_rule'")
        except ValueError as exc:
            raise _at("eval JSON", exc) from None
        runs = tuple(EvalRun.from_dict(r, f"runs[{i}]") for i, r in enumerate(_list(d["runs"], "eval JSON: 'runs'")))
        extra = {k: _plain(v) for k, v in d.items() if k not in _TOP_KEYS and k not in _SETTINGS}
        try:
            return cls(
                **head, scene_ids=tuple(int(s) for s in ids), runs=runs, camera_noise_m=noise,
                points_per_view=None if ppv is None else int(ppv), **settings, object_rule=rule,
                symmetric_rule=symmetric_rule, extra=extra,
            )  # fmt: skip
        except ValueError as exc:
            raise _at("eval JSON", exc) from None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (module docstring): ``EvalDocument.from_dict(doc.to_dict()) == doc``."""
        return {
            "checkpoint": self.checkpoint,
            "data": self.data,
            "split": self.split,
            "cameras": self.cameras,
            "camera_noise_m": self.camera_noise_m,
            "scene_ids": list(self.scene_ids),
            "points_per_view": self.points_per_view,
            "inference": None if self.inference is None else _plain(dict(self.inference)),
            "fusion": None if self.fusion is None else _plain(dict(self.fusion)),
            "camera_estimation": None if self.camera_estimation is None else _plain(dict(self.camera_estimation)),
            "object_rule": self.object_rule,
            "symmetric_rule": self.symmetric_rule,
            "runs": [r.to_dict() for r in self.runs],
            **_plain(dict(self.extra)),
        }

    @classmethod
    def load(cls, path: Path | str) -> EvalDocument:
        """Read and check an eval JSON file (ValueError naming the file and the bad field)."""
        data = _read_json(path, "eval JSON")
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"eval JSON {str(path)!r}: {exc}; if it was written by an older version, {_REGENERATE}") from None

    def save(self, path: Path | str) -> Path:
        """Write the document to ``path`` atomically (``mv6d.io``)."""
        return write_json_atomic(path, self.to_dict())


def load(path: Path | str) -> EvalDocument:
    """``EvalDocument.load``."""
    return EvalDocument.load(path)


def _read_json(path: Path | str, what: str) -> Any:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {str(path)!r} does not exist")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {str(path)!r} is not valid JSON: {exc}") from None


# -- the checkpoint's summary --------------------------------------------------------------------


@dataclass(frozen=True)
class SummaryPart:
    """One dataset of a checkpoint summary: its scenes and the reports per view count."""

    data: str
    scenes: tuple[int, ...]
    camera_poses: str
    views: Mapping[int, tuple[AccuracyReport | None, tuple[Failure, ...]]]
    """View count -> (report, failures) of the run with that many views."""

    @classmethod
    def from_dict(cls, data: Any, where: str) -> SummaryPart:
        d = _require(data, ("data", "scenes", "camera_poses", "views"), where)
        views: dict[int, tuple[AccuracyReport | None, tuple[Failure, ...]]] = {}
        for count, entry in _mapping(d["views"], f"{where}: 'views'").items():
            at = f"{where}.views[{count!r}]"
            if not str(count).isdigit():
                raise ValueError(f"{at}: a view count must be a positive integer")
            e = _require(entry, ("report", "failures"), at)
            if _has_old_report_keys(e["report"]):
                raise ValueError(
                    f"{at}.report has the ADD(-S) keys of an older version ('adds_or_add_auc'); regenerate the "
                    "summary with `python scripts/make_results.py --skip-eval --summary PATH`"
                )
            report = None if e["report"] is None else report_from_dict(e["report"], f"{at}.report")
            failures = tuple(
                Failure.from_dict(f, f"{at}.failures[{j}]") for j, f in enumerate(_list(e["failures"], f"{at}: 'failures'"))
            )
            views[int(count)] = (report, failures)
        try:
            return cls(_str(d["data"], "'data'"), tuple(_int(s, "scene id") for s in _list(d["scenes"], "'scenes'")),
                       _str(d["camera_poses"], "'camera_poses'"), views)  # fmt: skip
        except ValueError as exc:
            raise _at(where, exc) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "data": self.data,
            "scenes": list(self.scenes),
            "camera_poses": self.camera_poses,
            "views": {
                str(count): {"report": None if rep is None else rep.to_dict(), "failures": [f.to_dict() for f in failures]}
                for count, (rep, failures) in self.views.items()
            },
        }


_SUMMARY_HEAD = ("checkpoint", "step", "train_steps_planned", "init_from", "data")


@dataclass(frozen=True)
class CheckpointSummary:
    """The ``*.eval.json`` beside a shipped checkpoint: how it was trained, and its reports."""

    checkpoint: str
    step: int
    train_steps_planned: int | None
    init_from: str | None
    data: str | None
    """The training data."""
    parts: Mapping[str, SummaryPart]
    """``"fixcam_test"``, ``"movingcam_test"`` -> its reports."""

    @classmethod
    def from_dict(cls, data: Any) -> CheckpointSummary:
        d = _require(data, _SUMMARY_HEAD, "checkpoint summary")
        parts = {k: SummaryPart.from_dict(v, k) for k, v in d.items() if k not in _SUMMARY_HEAD}
        planned = d["train_steps_planned"]
        try:
            return cls(
                checkpoint=_str(d["checkpoint"], "'checkpoint'"), step=_int(d["step"], "'step'"),
                train_steps_planned=None if planned is None else _int(planned, "'train_steps_planned'"),
                init_from=None if d["init_from"] is None else _str(d["init_from"], "'init_from'"),
                data=None if d["data"] is None else _str(d["data"], "'data'"), parts=parts,
            )  # fmt: skip
        except ValueError as exc:
            raise _at("checkpoint summary", exc) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "checkpoint": self.checkpoint,
            "step": self.step,
            "train_steps_planned": self.train_steps_planned,
            "init_from": self.init_from,
            "data": self.data,
            **{name: part.to_dict() for name, part in self.parts.items()},
        }

    @classmethod
    def load(cls, path: Path | str) -> CheckpointSummary:
        data = _read_json(path, "checkpoint summary")
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"checkpoint summary {str(path)!r}: {exc}") from None

    def save(self, path: Path | str) -> Path:
        return write_json_atomic(path, self.to_dict())
