"""The object and class tables: which objects a network knows, their labels and evaluation data.

A network's classes are an object set's obj_ids in ascending order (:func:`class_obj_ids`):
segmentation label ``i`` (1-based) is object ``classes[i - 1]``, 0 is background. The MV-YCB
default is ``CLASS_OBJ_IDS`` (1..11). :class:`ModelInfo` holds, per object id, what the voting,
the fit and the metrics need (keypoints, radius, metric points, name, symmetry), built once from
the object models.

Which objects ADD(-S) treats as symmetric (scores with ADD-S) is a rule (:data:`SYMMETRY_RULES`):

- ``"bop"``: every object whose models_info entry has a BOP symmetry field
  (``symmetries_discrete`` / ``symmetries_continuous``); none of the 11 MV-YCB objects has one.
- ``"posecnn"``: the five YCB-V classes PoseCNN and PVN3D score with ADD-S (``POSECNN_SYMMETRIC``):
  found by name where the object is named, by YCB-V id (13, 16, 19, 20, 21) where it is not.
- an explicit tuple of obj_ids.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mv6d.data.models import NUM_KEYPOINTS, YCB_OBJECTS, ObjectModel

__all__ = [
    "CLASS_OBJ_IDS",
    "NUM_CLASSES",
    "POSECNN_SYMMETRIC",
    "SYMMETRY_RULES",
    "ModelInfo",
    "class_obj_ids",
    "keypoints_by_obj_id",
    "label_of_obj_id",
    "check_object_table",
    "model_info",
    "object_table",
    "parse_symmetry_rule",
    "symmetric_obj_ids",
    "symmetry_rule_name",
]

CLASS_OBJ_IDS: tuple[int, ...] = tuple(range(1, len(YCB_OBJECTS) + 1))
"""The MV-YCB class list: label ``i`` (1-based) is object ``CLASS_OBJ_IDS[i - 1]``; 0 is background."""

NUM_CLASSES: int = len(CLASS_OBJ_IDS) + 1
"""Number of segmentation classes of the MV-YCB list, background included (12)."""

POSECNN_SYMMETRIC: dict[str, int] = {
    "024_bowl": 13,
    "036_wood_block": 16,
    "051_large_clamp": 19,
    "052_extra_large_clamp": 20,
    "061_foam_brick": 21,
}
"""The YCB-V classes PoseCNN and PVN3D score with ADD-S: name -> YCB-V obj_id."""

SymmetryRule = str | tuple[int, ...]
SYMMETRY_RULES: tuple[str, ...] = ("bop", "posecnn")
"""Named rules for which objects ADD(-S) scores with ADD-S (the module docstring); a tuple of
obj_ids is the explicit rule."""


def class_obj_ids(obj_ids: Sequence[int]) -> tuple[int, ...]:
    """The class list of an object set: its obj_ids (ints >= 1, no repeats), ascending."""
    ids = []
    for o in obj_ids:
        if isinstance(o, bool) or not isinstance(o, (int, np.integer)) or o < 1:
            raise ValueError(f"obj_ids must be ints >= 1, got {o!r}")
        ids.append(int(o))
    if not ids or len(set(ids)) != len(ids):
        raise ValueError(f"obj_ids must be a non-empty list without repeats, got {ids}")
    return tuple(sorted(ids))


def label_of_obj_id(obj_id: int, classes: Sequence[int] = CLASS_OBJ_IDS) -> int:
    """Segmentation label of a BOP object id: its position in ``classes`` plus one."""
    try:
        return tuple(classes).index(int(obj_id)) + 1
    except ValueError:
        raise ValueError(f"obj_id {obj_id} is not one of the classes {tuple(classes)}") from None


def keypoints_by_obj_id(models: Sequence[ObjectModel] | Mapping[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Model keypoints per object id, validated.

    Args:
        models: object models (their ``obj_id`` and ``keypoints``), or a mapping
            ``obj_id -> (9, 3)`` keypoints in the object frame, metres, 8 keypoints then the centre.

    Returns:
        ``{obj_id: (9, 3) float64 read-only array}``.
    """
    if isinstance(models, Mapping):
        pairs = list(models.items())
    else:
        pairs = []
        for i, m in enumerate(models):
            if not (hasattr(m, "obj_id") and hasattr(m, "keypoints")):
                raise ValueError(
                    f"models[{i}] must be an ObjectModel (obj_id, keypoints), got {type(m).__name__}"
                )
            pairs.append((m.obj_id, m.keypoints))
    out: dict[int, np.ndarray] = {}
    for obj_id, kp in pairs:
        class_obj_ids([obj_id])  # an int >= 1
        kp = np.array(kp, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS + 1, 3) or not np.isfinite(kp).all():
            raise ValueError(f"keypoints of obj_id {obj_id} must be finite with shape (9, 3), got {kp.shape}")
        if int(obj_id) in out:
            raise ValueError(f"models lists obj_id {obj_id} twice")
        kp.setflags(write=False)
        out[int(obj_id)] = kp
    if not out:
        raise ValueError("models must hold at least one object")
    return out


@dataclass(frozen=True)
class ModelInfo:
    """Per-object tables the evaluation needs, by obj_id (object frame, metres)."""

    keypoints: dict[int, np.ndarray]
    """``(9, 3)`` keypoints, centre last."""
    radius_m: dict[int, float]
    """Half the model diameter."""
    points: dict[int, np.ndarray]
    """``(M, 3)`` metric points for ADD / ADD-S."""
    names: dict[int, str]
    symmetric: dict[int, bool]
    looks: dict[int, ObjectModel] = field(default_factory=dict, repr=False, compare=False)
    """The models whose colours the scenes show (those they were rendered with, or the real
    objects' scans); :attr:`appearance` is built from them."""

    @functools.cached_property
    def appearance(self) -> dict:
        """``obj_id -> mv6d.pose.appearance.AppearanceModel`` of every object of :attr:`looks`
        with colours (built on first use, about 0.1 s an object)."""
        from mv6d.pose.appearance import appearance_model

        built = {o: appearance_model(m.mesh, m.points, m.diameter_m) for o, m in sorted(self.looks.items())}
        return {o: a for o, a in built.items() if a is not None}


def object_table(models: Sequence[ObjectModel]) -> dict[str, list]:
    """The object table a checkpoint stores: per object (ascending obj_id) its name, diameter,
    keypoints and BOP symmetry flag (plain lists, metres)."""
    ordered = sorted(models, key=lambda m: m.obj_id)
    return {
        "obj_ids": [m.obj_id for m in ordered],
        "names": [m.name for m in ordered],
        "diameters_m": [float(m.diameter_m) for m in ordered],
        "keypoints_m": [np.asarray(m.keypoints, dtype=np.float64).tolist() for m in ordered],
        "symmetric": [bool(m.symmetric) for m in ordered],
    }


def check_object_table(table: Mapping | None, models: Sequence[ObjectModel], where: str, tol_m: float = 1e-6) -> None:
    """Refuse object models whose keypoints differ from those a checkpoint was trained with.

    Args:
        table: the checkpoint's :func:`object_table`; None (a checkpoint from before tables were
            stored: the 11 MV-YCB objects are implied) checks nothing.
        models: the models the checkpoint is about to be used with.
        where: the checkpoint, for the message.

    Raises:
        ValueError: naming the objects the models lack or whose keypoints moved (the network
            votes for the trained keypoints, so other ones give wrong poses).
    """
    if table is None:
        return
    by_id = {m.obj_id: m for m in models}
    ids = [int(i) for i in table["obj_ids"]]
    missing = [f"{i} ({n})" for i, n in zip(ids, table["names"]) if i not in by_id]
    if missing:
        raise ValueError(f"{where} was trained on objects the models lack: obj_id {', '.join(missing)}")
    moved = [
        f"{i} ({n}, by {np.abs(np.asarray(kp) - by_id[i].keypoints).max() * 1000:.2f} mm)"
        for i, n, kp in zip(ids, table["names"], table["keypoints_m"])
        if np.abs(np.asarray(kp) - by_id[i].keypoints).max() > tol_m
    ]
    if moved:
        raise ValueError(
            f"{where} was trained with other keypoints for obj_id {', '.join(moved)}: use the models "
            f"folder it was trained with (its keypoints.json)"
        )


def parse_symmetry_rule(text: str) -> SymmetryRule:
    """A rule from its command-line spelling: ``bop``, ``posecnn`` or obj_ids such as ``13,16``."""
    text = text.strip()
    if text in SYMMETRY_RULES:
        return text
    try:
        ids = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        ids = ()
    if not ids or any(i < 1 for i in ids):
        raise ValueError(f"symmetric must be one of {list(SYMMETRY_RULES)} or obj_ids such as 13,16, got {text!r}")
    return ids


def symmetry_rule_name(rule: SymmetryRule) -> str:
    """How documents and tables name a rule: ``bop``, ``posecnn`` or ``ids 13,16``."""
    return rule if isinstance(rule, str) else "ids " + ",".join(str(i) for i in rule)


def symmetric_obj_ids(models: Sequence[ObjectModel], rule: SymmetryRule = "bop") -> frozenset[int]:
    """The obj_ids of ``models`` that ADD(-S) scores with ADD-S under ``rule``."""
    if rule == "bop":
        return frozenset(m.obj_id for m in models if m.symmetric)
    if rule == "posecnn":
        by_id = set(POSECNN_SYMMETRIC.values())
        unnamed = lambda m: m.name == f"obj_{m.obj_id:06d}"  # noqa: E731
        return frozenset(
            m.obj_id for m in models if m.name in POSECNN_SYMMETRIC or (unnamed(m) and m.obj_id in by_id)
        )
    if isinstance(rule, tuple) and all(isinstance(i, int) and not isinstance(i, bool) for i in rule):
        known = {m.obj_id for m in models}
        unknown = sorted(set(rule) - known)
        if unknown:
            raise ValueError(f"symmetric obj_ids {unknown} are not in the object set {sorted(known)}")
        return frozenset(rule)
    raise ValueError(f"symmetric rule must be one of {list(SYMMETRY_RULES)} or a tuple of obj_ids, got {rule!r}")


def model_info(
    models: Sequence[ObjectModel], symmetric: SymmetryRule = "bop", looks: Sequence[ObjectModel] | None = None
) -> ModelInfo:
    """The evaluation tables of a list of object models; ``symmetric`` picks the objects that
    ADD(-S) scores with ADD-S (:func:`symmetric_obj_ids`); ``looks`` are the models whose
    colours the scenes show (None: ``models`` themselves), for the objects of ``models``."""
    chosen = symmetric_obj_ids(models, symmetric)
    ids = {m.obj_id for m in models}
    return ModelInfo(
        keypoints={m.obj_id: m.keypoints for m in models},
        radius_m={m.obj_id: m.diameter_m / 2 for m in models},
        points={m.obj_id: m.points for m in models},
        names={m.obj_id: m.name for m in models},
        symmetric={m.obj_id: m.obj_id in chosen for m in models},
        looks={m.obj_id: m for m in (models if looks is None else looks) if m.obj_id in ids},
    )
