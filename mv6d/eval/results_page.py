"""The results page (``docs/results.md``): the paper's Tables I-III measured, beside the paper.

:func:`render_page` turns the eval documents of ``scripts/make_results.py``'s experiments into the
Markdown page and writes its plots; every number and claim on it is read off the documents (the
paper's own numbers come from ``mv6d.eval.paper``). The documents are keyed by experiment name:

- ``fixcam``: FixCam test scenes, 3 views, true camera poses (Table I);
- ``wigglecam_nominal`` / ``wigglecam_true``: WiggleCam scenes with the nominal / true camera
  poses given (Table II);
- ``fixcam_paired``: the FixCam rig on the WiggleCam scenes' layouts (the drop from FixCam);
- ``camera_noise_{mm}mm``: those layouts with Gaussian offsets on the given camera centres;
- ``movingcam``: MovingCam test scenes, 1-4 views (Table III).

A missing document leaves its section "Not run". :func:`checkpoint_summary` makes the small
``*.eval.json`` shipped beside a checkpoint from the same documents.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mv6d.eval.compare import compare_models, run_errors_by_scene
from mv6d.eval.document import CheckpointSummary, EvalDocument, EvalRun, SummaryPart
from mv6d.eval.paper import (
    COSYPOSE_KNOWN,
    COSYPOSE_UNKNOWN,
    MV6D,
    PAPER_METRICS,
    PAPER_TABLE_III,
    PAPER_TABLES,
    PVN3D,
    SCENES_PER_DATASET,
    paper_value,
    wigglecam_change,
)
from mv6d.eval.plots import CURVES, plot_accuracy_curves
from mv6d.eval.report import pose_error_stats, pose_error_table, random_rotation_quantile_deg, scene_id_summary, summary_table
from mv6d.inference import InferenceConfig

__all__ = ["METRIC_NAMES", "ResultsInputs", "checkpoint_summary", "render_page"]

METRIC_NAMES = ("ADD-S AUC", "ADD(-S) AUC", "ADD-S < 2 cm", "ADD(-S) < 2 cm")
"""Row names of the ``PAPER_METRICS`` in the side-by-side tables."""


@dataclass(frozen=True)
class ResultsInputs:
    """What the page is made of."""

    docs: Mapping[str, EvalDocument]
    """Eval documents by experiment name (module docstring)."""
    docs_dir: Path
    """Folder the plots are written to (beside the page)."""
    load_checkpoint: Callable[[str], Mapping[str, Any]]
    """A checkpoint's stored dict by the path recorded in the documents."""
    rig_sigma_mm: Callable[[str], float | None] = lambda data: None
    """The WiggleCam rig's camera offset std (mm per axis) of a dataset folder, None if not recorded."""
    texture_set: Callable[[str], str | None] = lambda data: None
    """The texture set a dataset folder was rendered with (``real``, ``procedural``), None if not recorded."""
    meta: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Per experiment: ``{"command", "seconds"}`` of its run, or ``{"skipped": why}``."""
    noise_sweep_mm: tuple[int, ...] = ()
    """The levels of the camera-error sweep (``camera_noise_{mm}mm``)."""
    wigglecam_model: frozenset[str] = frozenset()
    """Experiments run with the WiggleCam checkpoint where one was given."""


# -- tables ---------------------------------------------------------------------------------------


def _all(run: EvalRun | None, key: str) -> float | None:
    """The run's pooled (ALL) number ``key`` (an ``AccuracyRow`` field), None without one."""
    return None if run is None or run.report is None else getattr(run.report.all, key)


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def _paired_bootstrap_se(run_a: EvalRun, run_b: EvalRun, key: str = "add_or_adds_m", rounds: int = 500) -> float:
    """Standard error of AUC(run_b) - AUC(run_a) by resampling SCENES (both runs on the same scenes)."""
    models = {"a": run_errors_by_scene(run_a, key), "b": run_errors_by_scene(run_b, key)}
    return compare_models(models, rounds=rounds)[0][1].diff_se


def _side_by_side(doc: EvalDocument, paper: Mapping[str, tuple[float, ...]]) -> str:
    ours = [("pvn3d (ours, 1 view)", doc.find_run("pvn3d", 3)), ("cosypose (ours, known cams)", doc.find_run("cosypose", 3)),
            ("cosypose-unknown (ours, unknown cams)", doc.find_run("cosypose-unknown", 3)),
            ("mv6d (ours, 3 views)", doc.find_run("mv6d", 3)),
            ("mv6d-unknown (ours, cams from objects)", doc.find_run("mv6d-unknown", 3))]  # fmt: skip
    cols = [PVN3D, "pvn3d (ours, 1 view)", COSYPOSE_UNKNOWN, "cosypose-unknown (ours, unknown cams)",
            COSYPOSE_KNOWN, "cosypose (ours, known cams)", MV6D, "mv6d (ours, 3 views)",
            "mv6d-unknown (ours, cams from objects)"]  # fmt: skip
    by_name = {name: run for name, run in ours if run is not None}
    cols = [c for c in cols if c in by_name or c in paper]
    lines = ["| ALL (pooled) | " + " | ".join(cols) + " |", "|:--|" + "--:|" * len(cols)]
    for i, (name, key) in enumerate(zip(METRIC_NAMES, PAPER_METRICS)):
        cells = [f"**{_fmt(_all(by_name[c], key))}**" if c in by_name else f"{paper[c][i]:.1f}" for c in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| objects | " + " | ".join(str(by_name[c].report.all.count) if c in by_name else "" for c in cols) + " |")
    return "\n".join(lines) + "\n"


def _camera_summary(run: EvalRun | None) -> str:
    """One paragraph on cosypose-unknown's estimated relative camera poses (the run's ``scene_extra``)."""
    entries = [] if run is None else [p for e in run.scene_extra for p in e.get("camera_poses", [])]
    if not entries:
        return ""
    est = [p for p in entries if p["estimated"]]
    text = (f"cosypose-unknown estimated {len(est)} of the {len(entries)} non-reference camera poses; the other "
            f"{len(entries) - len(est)} views were dropped (too few agreeing objects), so their candidates were not used")  # fmt: skip
    if est:
        t_mm = np.array([p["t_err_m"] for p in est]) * 1000.0
        r_deg = np.array([p["rot_err_deg"] for p in est])
        h_mm = np.array([p["hypothesis_t_err_m"] for p in est]) * 1000.0
        h_deg = np.array([p["hypothesis_rot_err_deg"] for p in est])
        text += (f". Against the true poses, the kept estimates are off by a median {np.median(t_mm):.0f} mm / "
                 f"{np.median(r_deg):.1f}° (90th percentile {np.percentile(t_mm, 90):.0f} mm / {np.percentile(r_deg, 90):.1f}°) "
                 f"after the joint fit, against {np.median(h_mm):.0f} mm / {np.median(h_deg):.1f}° for the best single-pair "
                 "hypothesis alone (errors of the camera centre, which stands far from the objects)")  # fmt: skip
        if np.median(r_deg) > 20.0:
            text += ": most kept poses are wrong, not merely imprecise (a wrong hypothesis that two objects agreed with)"
    given = [p for p in entries if p["given_t_err_m"] > 0]
    if given:
        g_mm = np.array([p["given_t_err_m"] for p in given]) * 1000.0
        g_deg = np.array([p["given_rot_err_deg"] for p in given])
        text += (f"; the nominal poses given to the other methods are off by a median {np.median(g_mm):.0f} mm / "
                 f"{np.median(g_deg):.1f}°")  # fmt: skip
    return text + ".\n"


def _ordering(doc: EvalDocument, views: int, key: str = "add_or_adds_auc") -> str:
    values = {m: _all(doc.find_run(m, views), key) for m in ("mv6d", "cosypose", "pvn3d")}
    ranked = sorted((m for m in values if values[m] is not None), key=lambda m: -values[m])
    return " > ".join(f"{m} ({values[m]:.1f})" for m in ranked)


def _drop_table(fix: EvalDocument, wig: EvalDocument) -> str:
    lines = [
        "| ALL, ADD(-S) AUC / ADD-S AUC | FixCam cameras | WiggleCam, nominal poses given | change (± s.e.) |",
        "|:--|--:|--:|--:|",
    ]
    for m in ("mv6d", "mv6d-unknown", "cosypose", "cosypose-unknown", "pvn3d"):
        a, b = fix.find_run(m, 3), wig.find_run(m, 3)
        if a is None or b is None:
            continue
        cells = [(_all(a, key), _all(b, key), _paired_bootstrap_se(a, b, dist)) for key, dist in
                 (("add_or_adds_auc", "add_or_adds_m"), ("adds_auc", "adds_m"))]  # fmt: skip
        fx = " / ".join(_fmt(x) for x, _, _ in cells)
        wg = " / ".join(_fmt(y) for _, y, _ in cells)
        ch = " / ".join(f"{y - x:+.1f} ± {se:.1f}" for x, y, se in cells)
        lines.append(f"| {m} | {fx} | {wg} | {ch} |")
    note = (f"s.e.: standard error of the change from a paired bootstrap over the {len(wig.scene_ids)} scenes (scenes "
            "resampled with replacement, 500 rounds).\n")
    return "\n".join(lines) + "\n\n" + note


def _table_iii(doc: EvalDocument) -> str:
    """Per class: ours (bold) and the paper's ADD-S / ADD(-S) AUC for PVN3D 1 view and MV6D 1-4 views."""
    cols = [("PVN3D 1 view", "pvn3d", 1)] + [(f"MV6D {v} view{'s' if v > 1 else ''}", "mv6d", v) for v in (1, 2, 3, 4)]
    rows: dict[str, list[str]] = {}
    for i, (_, method, views) in enumerate(cols):
        run = doc.find_run(method, views)
        report = None if run is None else run.report
        for row in [] if report is None else [*report.classes, report.all]:
            paper = PAPER_TABLE_III.get(row.label)
            ref = "" if paper is None else f" ({paper[i][0]:.1f} / {paper[i][1]:.1f})"
            rows.setdefault(row.label, ["–"] * len(cols))[i] = f"**{row.adds_auc:.1f} / {row.add_or_adds_auc:.1f}**{ref}"
    lines = ["| Class: ADD-S / ADD(-S) AUC, ours **bold** (paper) | " + " | ".join(c for c, _, _ in cols) + " |",
             "|:--|" + "--:|" * len(cols)]  # fmt: skip
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in rows.items()]
    return "\n".join(lines) + "\n"


def _table_iii_all(doc: EvalDocument) -> str:
    cols = [("PVN3D 1 view", "pvn3d", 1)] + [(f"MV6D {v} view{'s' if v > 1 else ''}", "mv6d", v) for v in (1, 2, 3, 4)]
    lines = ["| ALL, ADD-S / ADD(-S) AUC | " + " | ".join(c for c, _, _ in cols) + " |", "|:--|" + "--:|" * len(cols)]
    ours = [f"**{_fmt(_all(doc.find_run(m, v), 'adds_auc'))} / {_fmt(_all(doc.find_run(m, v), 'add_or_adds_auc'))}**" for _, m, v in cols]
    paper = [f"{a:.1f} / {b:.1f}" for a, b in PAPER_TABLE_III["ALL"]]
    lines += ["| ours | " + " | ".join(ours) + " |", "| paper | " + " | ".join(paper) + " |"]
    cosy = [doc.find_run("cosypose", v) for v in (1, 2, 3, 4)]
    if any(c is not None for c in cosy):
        cells = ["–"] + [f"{_fmt(_all(c, 'adds_auc'))} / {_fmt(_all(c, 'add_or_adds_auc'))}" for c in cosy]
        lines.append("| ours, cosypose (known cams) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _points_text(model_config: Mapping[str, Any]) -> str:
    """", trained on P points per view and run on Q": the point budgets stored with the model."""
    trained = model_config.get("points_per_view")
    if not trained:
        return ""
    run = model_config.get("inference_points_per_view") or trained
    return f", trained on {trained:,} points per view and run on {run:,}"


def _stage_data_text(ckpt: Mapping[str, Any]) -> str:
    """", on `DATA` and `EXTRA`": the datasets of the checkpoint's last training stage."""
    train_cfg = ckpt.get("train_config") or {}
    roots = [r for r in (train_cfg.get("data"), *(train_cfg.get("extra_data") or ())) if r]
    return ", on " + " and ".join(f"`{r}`" for r in roots) if roots else ""


def _object_net_text(ckpt: Mapping[str, Any]) -> str:
    """The sentence on the checkpoint's object keypoint network, or "" when it has none."""
    info = (ckpt.get("extra") or {}).get("object_net")
    if not ckpt["model_config"].get("object_net") or not info:
        return ""
    return (
        f" Its keypoints come from an object keypoint network (`mv6d.model.object_keypoints`, 0.48 M parameters: "
        "a PointNet over each found object's segmented points, recentred on the voted centre, regresses the 8 "
        f"keypoints and the centre), trained apart by `mv6d train-objects` for {info.get('epoch')} epochs on "
        f"{int(info.get('train_crops', 0)):,} ground-truth object crops of {info.get('train_scenes')} MovingCam "
        "training scenes; the point-wise keypoint head is not used."
        + _object_refiner_text(ckpt)
    )


def _object_refiner_text(ckpt: Mapping[str, Any]) -> str:
    """The sentence on the checkpoint's object refiner, or "" when it has none."""
    info = (ckpt.get("extra") or {}).get("object_refiner")
    if not ckpt["model_config"].get("object_refiner") or not info:
        return ""
    return (
        " A second network of the same shape, the refiner, then reads each crop in the frame of the pose "
        "fitted to those keypoints and regresses them there (`InferenceConfig.object_refine_steps` times), "
        f"trained by `mv6d train-objects --refiner` for {info.get('epoch')} epochs on the same kind of crops, "
        f"{int(info.get('train_crops', 0)):,} of {info.get('train_scenes')} scenes, seen from true poses turned "
        "by a random rotation of about 20 degrees."
    )


def _inference_text(docs: Mapping[str, EvalDocument]) -> str:
    """The bullet on the inference settings the evaluations ran with (stored in every JSON document)."""
    settings = [d.inference for d in docs.values()]
    if None in settings or len({json.dumps(x, sort_keys=True) for x in settings}) != 1:
        return "- The evaluations below ran with different inference settings: see each JSON document's `inference`.\n"
    inf = settings[0]
    which = "the defaults" if dict(inf) == asdict(InferenceConfig()) else "NOT the current defaults"
    return (
        f"- Inference settings: {which} of `mv6d.inference.InferenceConfig` in every evaluation (each JSON "
        f"document lists them under `inference`): mean-shift bandwidth {inf['bandwidth_m'] * 100:g} cm, "
        f"{inf['object_net_passes']} object-network passes per object, {inf['object_refine_steps']} refiner steps"
        + (
            f", then each pose's near-symmetric twins refined and told apart by the objects' colours (margin "
            f"{inf['twin_margin']:g}"
            + (
                f", the {inf['twin_finalists']} best of each object scored again after {inf['twin_finalist_steps']} "
                f"more steps" if "twin_finalists" in inf else ""
            )
            + (
                f", colours read from {inf['colour_points_per_view']:,} more points per view"
                if inf.get("colour_points_per_view") else ""
            )
            + "; `mv6d.pose.appearance`, `docs/experiments.md`)"
            if inf.get("colour_twins")
            else ""
        )
        + ".\n"
    )


def _wigglecam_model_text(checkpoint: str, ckpt: Mapping[str, Any]) -> str:
    """The bullet on the WiggleCam tables' own checkpoint, read off its stored training config."""
    cfg = ckpt["train_config"] or {}
    views = ", ".join(str(v) for v in cfg.get("view_counts") or ())
    return (
        f"- The WiggleCam tables (Table II, the true-pose run and the drop from FixCam's WiggleCam side) use "
        f"`{checkpoint}`, as the paper trains a model per dataset: {int(ckpt['step']):,} steps on "
        f"`{cfg.get('data')}` ({views} views, {cfg.get('camera_poses')} camera poses given), starting from "
        f"`{cfg.get('init_from')}`. Every method of those tables runs that checkpoint (pvn3d on the "
        "reference view alone, cosypose on each view). WiggleCam and FixCam scenes of one id share their object "
        "layout, so its training ids must not be among the evaluated ones.\n"
    )


def render_page(page: ResultsInputs) -> str:
    """The Markdown of ``docs/results.md``; writes its plots (``results_*.png``) into ``page.docs_dir``.

    Raises:
        ValueError: no document at all.
    """
    docs, meta = page.docs, page.meta
    if not docs:
        raise ValueError("no eval document to render the results page from")
    main_ckpts = sorted({d.checkpoint for n, d in docs.items() if n not in page.wigglecam_model})
    wiggle_ckpts = sorted({d.checkpoint for n, d in docs.items() if n in page.wigglecam_model} - set(main_ckpts))
    checkpoints = main_ckpts or wiggle_ckpts
    ckpt = page.load_checkpoint(checkpoints[0])
    step, planned = int(ckpt["step"]), int(ckpt["train_config"]["steps"])
    regenerate = "OMP_NUM_THREADS=1 python scripts/make_results.py --jobs 2 --checkpoint " + " ".join(checkpoints)
    if wiggle_ckpts and main_ckpts:
        regenerate += " --wigglecam-checkpoint " + " ".join(wiggle_ckpts)

    md: list[str] = [
        "# Results: the paper's Tables I-III on this project's data\n",
        "Regenerate this page (every evaluation, plot and number on it) with one command:\n",
        f"```bash\n{regenerate}\n```\n",
        "It runs the `mv6d eval` commands listed under each table (their JSON documents, with every "
        "pose and distance, and BOP results files go to `out/results/`), then writes this page; "
        "`--skip-eval` only re-renders it from those JSON files.\n",
        "## What was measured, and how it differs from the paper's setup\n",
        f"- Checkpoint `{', '.join(checkpoints)}`. The shipped one is the `cpu` preset (1.24 M parameters, "
        f"half-resolution images{_points_text(ckpt['model_config'])}), trained on CPU on MovingCam training "
        f"scenes with 1-4 views in stages, each from the previous one's weights (`assets/checkpoints/README.md`); "
        f"this file is step {step:,} of {planned:,} of its last stage{_stage_data_text(ckpt)}."
        f"{_object_net_text(ckpt)} The paper's "
        f"network is the full-size one trained on {SCENES_PER_DATASET:,} scenes per dataset on GPUs.\n",
        *([_wigglecam_model_text(wiggle_ckpts[0], page.load_checkpoint(wiggle_ckpts[0]))] if wiggle_ckpts and main_ckpts else []),
        _inference_text(docs),
        "- **pvn3d** is not a separately trained PVN3D: it is the same checkpoint run on the reference view "
        "alone (the MovingCam model was trained with 1..4 views, so it is a single-view model too, as the "
        "paper's Table III shows for its own MovingCam model).\n",
        "- **cosypose** is the paper's \"CosyPose, known camera poses\" column, rebuilt: the pvn3d run on "
        "every view, each view's candidates moved into the reference frame with the GIVEN camera pose, "
        "matched across views by centre distance, then one object-level robust fit of the model keypoints "
        "to all views' voted keypoints (Huber-weighted Kabsch, leave-one-out outlier views dropped); an "
        "object seen by one view keeps its single-view pose.\n",
        "- **cosypose-unknown** is the paper's \"CosyPose, unknown camera poses\" column, rebuilt: the same "
        "single-view runs, but no camera pose is used: each view's pose relative to the reference camera is "
        "estimated from the object candidates (CosyPose's object-level scene consistency, with one instance "
        "per class: every class seen in both views makes a hypothesis from its candidate pair, scored by how "
        "many classes it brings within 5 cm; the best is refined by a robust joint fit over those objects' "
        "voted keypoints; a view with fewer than 2 agreeing objects is dropped), then the same matching and "
        "refinement as cosypose. Unlike CosyPose, each view is related to the reference view directly (no "
        "scene-level bundle adjustment over all view pairs). The JSON documents hold, per scene, the "
        "estimated camera poses and their errors against the true ones (`scene_extra`).\n",
        "- **mv6d-unknown** is not in the paper: mv6d fused with the camera poses cosypose-unknown estimates "
        "from the single-view objects instead of the given ones (views it drops are left out), i.e. MV6D for "
        "cameras whose poses are unknown or off.\n",
        "- The view list of V views is cameras 0..V-1 of every scene (camera 0 is the reference frame). "
        "Every method is scored on the same objects: those with at least one visible pixel in a listed "
        "view, so pvn3d fails the objects its single view does not see (as in the paper's comparison). A "
        "missed object counts as a failure at every threshold. ALL is pooled over all objects (as the papers "
        "report); per-class tables and the MEAN of classes are in the JSON documents and `mv6d eval`'s output.\n",
        "- The scenes come from this project's generator (`mv6d generate`), not the unpublished MV-YCB "
        "datasets: same objects, rigs and camera intrinsics, our physics, and the texture set each dataset "
        "records (`scripts/generate_datasets.sh` renders every dataset below with `real`, the scanned YCB "
        "textures, as MV-YCB; the texture-robustness table's second one with `procedural`, symmetry-breaking "
        "colours). The shipped checkpoint saw only MovingCam TRAIN scenes, so every scene below is unseen (the FixCam and "
        "WiggleCam layouts differ from MovingCam's; WiggleCam's test split is a tenth of its scenes, so all of "
        "them are used).\n",
        "- The datasets were written by `mv6d generate` (`scripts/generate_datasets.sh`): `--rig movingcam "
        "--scenes 0:1000 --out data/mv-ycb-movingcam` (Table III names the test scenes it was run on; the "
        "checkpoint's training scenes are in `assets/checkpoints/README.md`); "
        "`--rig fixcam --out data/mv-ycb-fixcam` with only the test ids 9, 19, ..., 599 "
        "and 1009, 1019, ..., 1999 (a comma list for `--scenes`); `--rig fixcam --scenes 0:60 --out "
        "data/mustshow-fixcam` and `--rig wigglecam --scenes 0:60 --out data/mustshow-wigglecam`; the same "
        "FixCam test ids with `--textures procedural --out data/procedural/mv-ycb-fixcam`.\n",
    ]

    def commands(name: str) -> str:
        m = meta.get(name, {})
        if "command" not in m:
            return ""
        return f"Command ({m['seconds']:.0f} s on one CPU core):\n\n```bash\n{m['command']}\n```\n"

    def plots(name: str, title: str) -> str:
        # pvn3d at V > 1 and cosypose at 1 view repeat the 1-view run on other object sets: left out.
        runs = [r for r in docs[name].runs if not (r.method == "pvn3d" and r.views > 1 and name == "movingcam")
                and not (r.method == "cosypose" and r.views == 1)]  # fmt: skip
        paths = plot_accuracy_curves(runs, page.docs_dir, title, prefix=f"results_{name}")
        return " ".join(f"![{title}: {curve[1]} accuracy curve]({p.name})" for p, curve in zip(paths, CURVES)) + "\n"

    def scenes(doc: EvalDocument) -> str:
        return f"{len(doc.scene_ids)} scenes of `{doc.data}` ({doc.split} split; ids {scene_id_summary(doc.scene_ids)})"

    # Table I
    md.append("## Table I: FixCam (3 views, true camera poses)\n")
    if "fixcam" in docs:
        d = docs["fixcam"]
        md += [f"{scenes(d)}. Bold: measured here; the rest: the paper.\n", _side_by_side(d, PAPER_TABLES["fixcam"]),
               f"Measured ordering by ADD(-S) AUC: {_ordering(d, 3)} (paper: MV6D > CosyPose > PVN3D).\n",
               "What the found objects' poses get wrong (ADD(-S) mixes rotation and translation; the last "
               "column is chance level, a uniformly random rotation):\n", pose_error_table(d.runs),
               _camera_summary(d.find_run("cosypose-unknown", 3)),
               commands("fixcam"), plots("fixcam", "FixCam test scenes")]  # fmt: skip
    else:
        md.append(f"Not run ({meta.get('fixcam', {}).get('skipped', 'no JSON')}).\n")

    # Table II
    md.append("## Table II: WiggleCam (3 views; nominal camera poses given, the paper's situation)\n")
    if "wigglecam_nominal" in docs:
        d = docs["wigglecam_nominal"]
        sigma = page.rig_sigma_mm(d.data)
        moved = "by an unrecorded offset" if sigma is None else f"by {sigma:g} mm (std per axis)"
        md += [f"{scenes(d)}: the WiggleCam rig's cameras are moved {moved} off their nominal "
               "poses, and every method is given the nominal ones.\n",
               _side_by_side(d, PAPER_TABLES["wigglecam"]),
               f"Measured ordering by ADD(-S) AUC: {_ordering(d, 3)} (paper: MV6D > CosyPose > PVN3D).\n",
               _camera_summary(d.find_run("cosypose-unknown", 3)),
               commands("wigglecam_nominal"), plots("wigglecam_nominal", "WiggleCam, nominal poses")]  # fmt: skip
        if "fixcam_paired" in docs:
            md += [f"**The drop from FixCam**, on the same {len(d.scene_ids)} object layouts (`data/mustshow-fixcam` has the "
                   "same scenes seen by the exact FixCam rig):\n", _drop_table(docs["fixcam_paired"], d),
                   commands("fixcam_paired")]  # fmt: skip
        if "wigglecam_true" in docs:
            t = docs["wigglecam_true"]
            true_runs = [r for r in (t.find_run(m, 3) for m in ("mv6d", "mv6d-unknown", "cosypose", "cosypose-unknown", "pvn3d"))
                         if r is not None]  # fmt: skip
            md += ["With the TRUE (wiggled) camera poses given instead (cosypose-unknown uses no given pose, so it "
                   "equals its run above):\n", summary_table(true_runs),
                   commands("wigglecam_true"), plots("wigglecam_true", "WiggleCam, true poses")]  # fmt: skip
    else:
        md.append("Not run.\n")

    sweep = _noise_sweep(page)
    if sweep:
        runs = [meta[f"camera_noise_{mm}mm"] for mm in page.noise_sweep_mm if "command" in meta.get(f"camera_noise_{mm}mm", {})]
        md.append(sweep)
        if runs:
            md.append(f"Commands ({sum(r['seconds'] for r in runs):.0f} s in all on one CPU core; the 0 mm level is "
                      "the FixCam run of the drop table):\n\n```bash\n" + "\n".join(r["command"] for r in runs) + "\n```\n")

    # Table III
    md.append("## Table III: MovingCam (one model, 1-4 views)\n")
    if "movingcam" in docs:
        d = docs["movingcam"]
        md += [f"{scenes(d)}. ALL row, ours (bold) and the paper's:\n", _table_iii_all(d),
               "Per class, ours beside the paper's Table III:\n", _table_iii(d),
               "Rotation and translation errors of the found objects, mv6d:\n",
               pose_error_table([r for r in d.runs if r.method == "mv6d"]), commands("movingcam"),
               plots("movingcam", "MovingCam test scenes")]  # fmt: skip
    else:
        md.append("Not run.\n")

    if "fixcam_procedural" in docs and "fixcam" in docs:
        md += ["## Texture robustness: the same model on both texture sets\n", _texture_table(page),
               commands("fixcam_procedural")]  # fmt: skip

    md.append("## Where and why the numbers differ from the paper's\n")
    md.append(_discussion(page))
    return "\n".join(md)


def _texture_table(page: ResultsInputs) -> str:
    """mv6d with 3 views on the FixCam test ids rendered with each texture set (Table I's
    ``fixcam`` and ``fixcam_procedural``): what the model does on colours it was not trained on."""
    lines = ["| FixCam test scenes, 3 views, mv6d | texture set | ADD-S AUC | ADD(-S) AUC | < 2 cm (ADD(-S)) | objects |",
             "|:--|:--|--:|--:|--:|--:|"]  # fmt: skip
    for name in ("fixcam", "fixcam_procedural"):
        doc = page.docs[name]
        run = doc.find_run("mv6d", 3)
        if run is None or run.report is None:
            continue
        row = run.report.all
        lines.append(f"| `{doc.data}` ({len(doc.scene_ids)} scenes) | {page.texture_set(doc.data) or '?'} | "
                     f"{_fmt(row.adds_auc)} | {_fmt(row.add_or_adds_auc)} | {_fmt(row.add_or_adds_below_pct)} | {row.count} |")  # fmt: skip
    note = ("\nThe two datasets hold the same scene ids with the same object sets, cameras and lights, "
            "but not the same poses: the physics of each set runs on its own meshes, whose vertices differ in "
            "the last float32 bits, and the drop is chaotic. The difference is therefore one of two draws of "
            "test scenes besides the textures (two draws of 160 FixCam scenes differ by about 0.8 ADD(-S) AUC by "
            "chance).\n")
    return "\n".join(lines) + "\n" + note


_SWEEP_METHODS = ("mv6d", "cosypose", "pvn3d", "cosypose-unknown", "mv6d-unknown")
_GIVEN_POSE_METHODS = ("mv6d", "cosypose")  # the others use no given camera pose


def _fmt_mm(mm: float | None) -> str:
    return "offsets not recorded" if mm is None else f"{mm:g} mm"


def _noise_sweep(page: ResultsInputs) -> str:
    """The camera-error sweep: a table and a plot of ADD(-S) / ADD-S AUC against the offsets'
    standard deviation, with the pose-free methods as flat lines (read from ``fixcam_paired``)."""
    docs = page.docs
    base = docs.get("fixcam_paired")
    levels = [(0, base)] + [(mm, docs.get(f"camera_noise_{mm}mm")) for mm in page.noise_sweep_mm]
    levels = [(mm, d) for mm, d in levels if d is not None]
    if base is None or len(levels) < 2:
        return ""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def value(d: EvalDocument, method: str, key: str) -> float | None:
        # pvn3d and the *-unknown methods use no given pose: their sigma-0 run holds at every sigma
        return _all((d if method in _GIVEN_POSE_METHODS else base).find_run(method, 3), key)

    present = [m for m in _SWEEP_METHODS if base.find_run(m, 3) is not None]
    # mv6d - cosypose and its paired-bootstrap s.e. per level (read by the table and the text)
    lead = {mm: (value(d, "mv6d", "add_or_adds_auc") - value(d, "cosypose", "add_or_adds_auc"),
                 _paired_bootstrap_se(d.find_run("cosypose", 3), d.find_run("mv6d", 3))) for mm, d in levels}  # fmt: skip
    lines = ["| std of the camera-centre offsets | " + " | ".join(present) + " | mv6d - cosypose, ADD(-S) (± s.e.) |",
             "|:--|" + "--:|" * (len(present) + 1)]  # fmt: skip
    for mm, d in levels:
        cells = [f"{_fmt(value(d, m, 'add_or_adds_auc'))} / {_fmt(value(d, m, 'adds_auc'))}" for m in present]
        cells.append(f"{lead[mm][0]:+.1f} ± {lead[mm][1]:.1f}")
        lines.append(f"| {mm} mm | " + " | ".join(cells) + " |")
    wig = docs.get("wigglecam_nominal")
    if wig is not None and wig.checkpoint != base.checkpoint:
        wig = None  # another model: not comparable with the sweep's levels
    wig_mm = None if wig is None else page.rig_sigma_mm(wig.data)
    if wig is not None:
        cells = [f"{_fmt(_all(wig.find_run(m, 3), 'add_or_adds_auc'))} / {_fmt(_all(wig.find_run(m, 3), 'adds_auc'))}" for m in present]
        lines.append(f"| WiggleCam rig, {_fmt_mm(wig_mm)}, rendered (Table II) | " + " | ".join(cells) + " | |")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    xs = [mm for mm, _ in levels]
    for ax, (key, label) in zip(axes, (("add_or_adds_auc", "ADD(-S) AUC"), ("adds_auc", "ADD-S AUC"))):
        for m in present:
            ys = [value(d, m, key) for _, d in levels]
            if m in _GIVEN_POSE_METHODS:
                ax.plot(xs, ys, "o-", label=m)
            else:
                ax.axhline(ys[0], ls="--", lw=1.2, label=f"{m} (uses no given pose)", color={"pvn3d": "tab:gray",
                           "cosypose-unknown": "tab:olive", "mv6d-unknown": "tab:purple"}.get(m))  # fmt: skip
        if wig is not None and wig_mm is not None:
            for m, colour in zip(_GIVEN_POSE_METHODS, ("tab:blue", "tab:orange")):
                y = _all(wig.find_run(m, 3), key)
                if y is not None:
                    ax.plot([wig_mm], [y], marker="*", ms=13, ls="none", color=colour, label=f"{m}, WiggleCam rig (rendered)")
        ax.set_xlabel("std of each given camera centre's offset per axis (mm)")
        ax.set_ylabel(f"{label} (ALL)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Camera pose error sweep: {len(base.scene_ids)} FixCam layouts, 3 views")
    fig.tight_layout()
    plot = page.docs_dir / "results_camera_noise.png"
    fig.savefig(plot, dpi=110)
    plt.close(fig)

    # where the paper's WiggleCam sits: the paper's known-camera CosyPose loses 1.2 points
    c0 = value(base, "cosypose", "add_or_adds_auc")
    drops = {mm: value(d, "cosypose", "add_or_adds_auc") - c0 for mm, d in levels if mm > 0}
    paper_like = [mm for mm, drop in drops.items() if drop >= -2.0]
    ahead, clear = {}, {}
    for mm, d in levels:
        m, c, p = (value(d, k, "add_or_adds_auc") for k in ("mv6d", "cosypose", "pvn3d"))
        ahead[mm] = m > max(c, p)
        clear[mm] = ahead[mm] and lead[mm][0] > 2 * lead[mm][1]
    text = (
        "### How accurate must the given camera poses be? (the camera-error sweep)\n\n"
        f"The same {len(base.scene_ids)} FixCam layouts (`data/mustshow-fixcam`, exact cameras rendered), every "
        "given camera centre, the reference one included, moved by a Gaussian offset of the listed standard "
        "deviation per world axis (`mv6d eval --camera-noise-mm`, seeded per scene, the same offsets for "
        "every method); the relative pose of two cameras is then off by a median of about 2.2 times it. This is "
        "WiggleCam without re-rendering (the rendered WiggleCam rig is the last row). pvn3d, cosypose-unknown and "
        "mv6d-unknown use no given pose, so their 0 mm numbers hold at every level. ALL, ADD(-S) AUC / ADD-S AUC:\n\n"
        + "\n".join(lines) + "\n\n"
        f"![Camera pose error sweep]({plot.name})\n\n"
        "cosypose's change from 0 mm: " + ", ".join(f"{mm} mm {drop:+.1f}" for mm, drop in drops.items())
        + f". In the paper, WiggleCam costs known-camera CosyPose {wigglecam_change(COSYPOSE_KNOWN):+.1f} and MV6D "
        f"{wigglecam_change(MV6D):+.1f} ADD(-S) AUC (PVN3D {wigglecam_change(PVN3D):+.1f}, from the moved views alone); the paper does not "
        "give its offsets' size. "
    )

    def mm_list(levels_mm: list[int]) -> str:
        return ", ".join(f"{mm} mm" for mm in levels_mm) or "no level"

    if paper_like:
        text += (
            f"Here cosypose loses at most 2 points up to {max(paper_like)} mm, so the paper's WiggleCam corresponds to "
            "offsets of about that size or less. "
        )
    text += (
        f"mv6d is ahead of both pvn3d and cosypose at {mm_list([mm for mm in ahead if ahead[mm]])} (by more than two "
        f"standard errors over cosypose at {mm_list([mm for mm in clear if clear[mm]])})"
        + (f" and not at {mm_list([mm for mm in ahead if not ahead[mm]])}" if not all(ahead.values()) else "")
        + ". Both fusing methods lose fast with the offsets, as each view's points or candidates move with its "
        "camera's error, and fall below the single view where the offsets reach a centimetre or two; this "
        "checkpoint never saw a wrong camera pose in training. The methods that estimate the cameras from the "
        "objects do not depend on the given poses at all. "
    )
    return text + "\n"


def _wiggle_rig_text(sigma_mm: float | None) -> str:
    if sigma_mm is None:
        return "The dataset does not record its rig's offsets"
    text = f"Our rig moves every camera by {sigma_mm:g} mm per axis (std) off its nominal pose"
    if sigma_mm >= 10:
        return (text + ", which misplaces the other views' points (mv6d) or candidates (cosypose) by centimetres "
                "in the reference frame, probably more than the paper's \"slight\" deviation, so larger drops than "
                "the paper's are expected")
    return (text + ", the size at which our cosypose loses about what the paper's known-camera CosyPose loses "
            "(the camera-error sweep under Table II)")


def _discussion(page: ResultsInputs) -> str:
    """The comparison with the paper, every claim read off the measured numbers."""
    docs = page.docs
    parts = []
    if "fixcam" in docs:
        d = docs["fixcam"]
        m, c, p = (_all(d.find_run(k, 3), "add_or_adds_auc") for k in ("mv6d", "cosypose", "pvn3d"))
        ms = _all(d.find_run("mv6d", 3), "adds_auc")
        below = _all(d.find_run("mv6d", 3), "add_or_adds_below_pct")
        paper = {key: paper_value("fixcam", MV6D, key) for key in ("add_or_adds_auc", "adds_auc", "add_or_adds_below_pct")}
        parts.append(
            f"All our numbers are below the paper's (FixCam mv6d: ADD(-S) AUC {m:.1f} vs {paper['add_or_adds_auc']:.1f}, ADD-S AUC "
            f"{ms:.1f} vs {paper['adds_auc']:.1f}, ADD(-S) < 2 cm {below:.1f}% vs {paper['add_or_adds_below_pct']:.1f}%). The gap lies in the checkpoint, not "
            "the protocol (the metric code is checked against brute-force references in "
            "`tests/test_eval_metrics.py`): a 1.24 M-parameter network trained on 1,024 points per view, a few hours "
            "of training on two CPU cores (`docs/experiments.md`), against the paper's full network trained "
            f"on {SCENES_PER_DATASET:,} scenes per dataset. "
            f"ADD-S, which forgives a wrong rotation about a symmetric-looking shape, reaches {ms:.1f}, "
            f"while ADD (= ADD(-S) here, no class is symmetric) stays at {m:.1f}"
            + (": the objects are found and placed roughly, most of their rotations are not, so few objects "
               "are within 2 cm in ADD." if below < 50 else
               f": {below:.0f}% of the objects are within 2 cm in ADD; the rest are mostly objects not found "
               "or turned by tens of degrees (the pose-error table above).")
        )
        rot = pose_error_stats(d.find_run("mv6d", 3))
        if rot["rot_median_deg"] is not None:
            parts.append(
                f" The found objects' rotations are off by a median {rot['rot_median_deg']:.0f}° "
                f"({rot['rot_below_pct']:.1f}% within 15°), against {random_rotation_quantile_deg(0.5):.0f}° for a uniformly random rotation, while "
                f"their translations are off by a median {rot['t_median_mm']:.0f} mm"
                + (": the network has learned little orientation yet, so these AUCs mostly measure translation "
                   "and object size." if rot["rot_median_deg"] > 60 else ".")
            )
        parts.append("\n\n")
        paper_order = m is not None and c is not None and p is not None and m > c > p
        parts.append(
            f"On FixCam we measure {_ordering(d, 3)} in ADD(-S) AUC: "
            + ("the paper's ordering. " if paper_order else "NOT the paper's ordering (MV6D > CosyPose > PVN3D); we report it as measured and did not tune anything to change it. ")
        )
        if m is not None and c is not None and p is not None and min(m, c) > p:
            parts.append(
                "Both multi-view methods beat the single view, because objects hidden or barely visible "
                "in the reference view are seen by another camera. "
            )
        if c is not None and m is not None:
            se = _paired_bootstrap_se(d.find_run("mv6d", 3), d.find_run("cosypose", 3))
            parts.append(
                f"The cosypose - mv6d difference is {c - m:+.1f} ± {se:.1f} (paired bootstrap standard error "
                "over the scenes)"
                + (": within two standard errors of zero, so these scenes do not tell the two apart. "
                   if abs(c - m) < 2 * se else ". ")
            )
        if not paper_order and c is not None and m is not None and c >= m:
            parts.append(
                "A possible reason, not verified: cosypose averages three independent single-view estimates of "
                "each object with a robust fit, which damps per-view errors, and each of its single-view crops is "
                "exactly aligned, whereas the paper's advantage of fusing points comes from a network trained on "
                "fused clouds for much longer. The pose-error table above shows where each is better (objects "
                "found, rotation and translation errors). "
            )
        parts.append("\n\n")
    parts.append(_unknown_cams_discussion(docs))
    if "wigglecam_nominal" in docs and "fixcam_paired" in docs:
        w, f = docs["wigglecam_nominal"], docs["fixcam_paired"]
        drops = {}
        for k in ("mv6d", "cosypose", "cosypose-unknown", "pvn3d"):
            if f.find_run(k, 3) is None or w.find_run(k, 3) is None:
                continue  # a method that was not run (e.g. an older JSON without cosypose-unknown)
            a, b = _all(f.find_run(k, 3), "add_or_adds_auc"), _all(w.find_run(k, 3), "add_or_adds_auc")
            drops[k] = None if a is None or b is None else b - a
        same_model = w.checkpoint == f.checkpoint
        parts.append(
            f"WiggleCam with nominal poses, against the same {len(w.scene_ids)} layouts seen by the exact FixCam rig: ADD(-S) "
            "AUC changes by " + ", ".join(f"{k} {_fmt(v) if v is None else f'{v:+.1f}'}" for k, v in drops.items())
            + f" (paper: MV6D {wigglecam_change(MV6D):+.1f}, CosyPose known cams {wigglecam_change(COSYPOSE_KNOWN):+.1f}, "
            f"CosyPose unknown cams {wigglecam_change(COSYPOSE_UNKNOWN):+.1f}, PVN3D {wigglecam_change(PVN3D):+.1f}; standard errors "
            "in the table). "
            + _wiggle_rig_text(page.rig_sigma_mm(w.data))
            + (", and the checkpoint was trained with true poses only. "
               if same_model else
               ". The WiggleCam side is the WiggleCam model, the FixCam side the main checkpoint (as the paper "
               "compares its per-dataset models), so the change mixes the moved cameras with the change of model. ")
            + ("cosypose, which moves each view's whole candidate with the wrong pose, loses more than mv6d. "
               if drops.get("cosypose") is not None and drops.get("mv6d") is not None and drops["cosypose"] < drops["mv6d"] else "")
            + ("pvn3d and cosypose-unknown use no camera pose" if "cosypose-unknown" in drops else "pvn3d is given no camera pose")
            + (", so their change comes only from the moved cameras seeing the scenes differently. "
               if same_model else ", so their change comes from the moved cameras and the other model. ")
        )
        wm = _all(w.find_run("mv6d", 3), "add_or_adds_auc")
        others = [_all(w.find_run(k, 3), "add_or_adds_auc") for k in ("cosypose", "pvn3d")]
        if wm is not None and all(o is not None for o in others):
            ahead = wm > max(others)  # type: ignore[type-var]
            diffs = [(k, wm - o, _paired_bootstrap_se(w.find_run(k, 3), w.find_run("mv6d", 3)))
                     for k, o in zip(("cosypose", "pvn3d"), others)]  # fmt: skip
            close = [k for k, diff, se in diffs if abs(diff) < 2 * se]
            parts.append(
                f"On WiggleCam with nominal poses mv6d is {'ahead of' if ahead else 'NOT ahead of'} both "
                f"baselines ({_ordering(w, 3)}; "
                + ", ".join(f"mv6d - {k} = {diff:+.1f} ± {se:.1f}" for k, diff, se in diffs) + ")"
                + (f"; against {' and '.join(close)} the difference is within two standard errors, so {len(w.scene_ids)} scenes "
                   "do not tell them apart" if close else "")
                + ".\n\n"
            )
        wu = _all(w.find_run("mv6d-unknown", 3), "add_or_adds_auc")
        cu = _all(w.find_run("cosypose-unknown", 3), "add_or_adds_auc")
        if wu is not None and cu is not None and all(o is not None for o in others):
            parts.append(
                "mv6d-unknown, this project's variant that fuses the views with the camera poses estimated from the "
                f"objects (cosypose-unknown's) instead of the given ones, reaches {wu:.1f} there (mv6d with the true "
                f"poses: {_fmt(_all(docs['wigglecam_true'].find_run('mv6d', 3), 'add_or_adds_auc')) if 'wigglecam_true' in docs else 'not run'}), "
                f"{'ahead of' if wu > max(*others, cu) else 'NOT ahead of'} pvn3d, cosypose and cosypose-unknown "
                f"({cu:.1f}; mv6d-unknown - cosypose-unknown = {wu - cu:+.1f} ± "
                f"{_paired_bootstrap_se(w.find_run('cosypose-unknown', 3), w.find_run('mv6d-unknown', 3)):.1f}). It is not the "
                "paper's MV6D, which is given the nominal poses and was trained with them.\n\n"
            )
    if "movingcam" in docs:
        d = docs["movingcam"]
        series = [_all(d.find_run("mv6d", v), "add_or_adds_auc") for v in (1, 2, 3, 4)]
        series_s = [_all(d.find_run("mv6d", v), "adds_auc") for v in (1, 2, 3, 4)]
        mono = all(a is not None and b is not None and b >= a for a, b in zip(series, series[1:]))
        mono_s = all(a is not None and b is not None and b >= a for a, b in zip(series_s, series_s[1:]))
        parts.append(
            "On MovingCam, one model over 1, 2, 3, 4 views gives ADD-S AUC "
            + ", ".join(_fmt(x) for x in series_s) + " and ADD(-S) AUC " + ", ".join(_fmt(x) for x in series)
            + (": both grow with every added view, as in the paper." if mono and mono_s else
               ": not monotone in the view count in every metric, unlike the paper (" + ("ADD-S grows, " if mono_s else "ADD-S does not grow at every step, ")
               + ("ADD(-S) grows)." if mono else "ADD(-S) does not grow at every step)."))
            + " Its 1-view column is identical to pvn3d's by construction (the same network on the same view).\n"
        )
    return "".join(parts)


def _unknown_cams_discussion(docs: Mapping[str, EvalDocument]) -> str:
    """cosypose-unknown against cosypose (known cams) and pvn3d, every claim read off the numbers."""
    rows = []
    for name, table in (("fixcam", "fixcam"), ("wigglecam_nominal", "wigglecam")):
        paper = (paper_value(table, COSYPOSE_UNKNOWN, "add_or_adds_auc"), paper_value(table, COSYPOSE_KNOWN, "add_or_adds_auc"))
        d = docs.get(name)
        unknown = None if d is None else d.find_run("cosypose-unknown", 3)
        if unknown is None:
            continue
        u, k, p = (_all(d.find_run(m, 3), "add_or_adds_auc") for m in ("cosypose-unknown", "cosypose", "pvn3d"))
        label = "FixCam" if name == "fixcam" else "WiggleCam"
        rows.append((label, u, k, p, paper, unknown))
    if not rows:
        return ""
    text = "With the camera poses estimated from the objects, cosypose-unknown reaches an ADD(-S) AUC of " + "; ".join(
        f"{_fmt(u)} on {label} (cosypose with known cameras {_fmt(k)}, pvn3d {_fmt(p)}; paper: CosyPose unknown "
        f"cams {paper[0]:.1f}, known cams {paper[1]:.1f})" for label, u, k, p, paper, _ in rows
    ) + ". "
    below = [label for label, u, _, p, _, _ in rows if u is not None and p is not None and u < p]
    if below:
        text += f"That is below even the single view on {' and '.join(below)}. "
    label, u, k, p, _, run = rows[0]
    entries = [c for e in run.scene_extra for c in e.get("camera_poses", [])]
    if entries:
        kept = [c for c in entries if c["estimated"]]
        hyp = [c["hypothesis_t_err_m"] for c in entries if c["hypothesis_t_err_m"] is not None]
        text += (f"On {label}, {len(kept)} of {len(entries)} non-reference views got a camera pose; the best single-pair "
                 f"hypothesis of a view was off by a median {np.median(hyp) * 100:.0f} cm. ")  # fmt: skip
        if len(kept) < len(entries) / 2:
            text += (
                "A single-pair hypothesis inherits the full rotation error of the two candidates it is made of, and "
                "this checkpoint's rotations are poor (the ADD(-S) numbers above), so a hypothesis rarely brings a "
                "second object within the gate and most views are dropped: the method then mostly falls back to the "
                "reference view's single-view poses, and a view accepted because two objects agreed by chance "
                "misplaces every candidate it contributes. "
            )
        if u is not None and p is not None and k is not None and u < k:
            gap = paper_value("fixcam", COSYPOSE_KNOWN, "add_or_adds_auc") - paper_value("fixcam", COSYPOSE_UNKNOWN, "add_or_adds_auc")
            text += (
                f"It stays below the known-camera variant, as in the paper, by {k - u:.1f} points on {label} against "
                f"the paper's {gap:.1f} (the paper's single-view PVN3D gives rotations good enough to relate the cameras). "
            )
    return text + "\n\n"


def checkpoint_summary(checkpoint: str, ckpt: Mapping[str, Any], docs: Mapping[str, EvalDocument]) -> CheckpointSummary:
    """The shipped checkpoint's ``*.eval.json``: how it was trained, and the reports of the model
    on the reference view alone (the pvn3d run) and on 3 views on FixCam (``docs["fixcam"]``),
    and on 1..4 views on MovingCam (``docs["movingcam"]``); a missing document or run is left out.

    Args:
        checkpoint: the checkpoint's path as it is to be recorded.
        ckpt: its stored dict (``load_checkpoint``).
        docs: eval documents by experiment name.
    """
    train_cfg = ckpt["train_config"] or {}
    parts = {}
    for name, key, runs in (("fixcam", "fixcam_test", (("pvn3d", 3, 1), ("mv6d", 3, 3))),
                            ("movingcam", "movingcam_test", tuple(("mv6d", v, v) for v in (1, 2, 3, 4)))):  # fmt: skip
        doc = docs.get(name)
        if doc is None:
            continue
        views = {}
        for method, run_views, count in runs:
            run = doc.find_run(method, run_views)
            if run is not None:
                views[count] = (run.report, run.failures)
        parts[key] = SummaryPart(data=doc.data, scenes=doc.scene_ids, camera_poses=doc.cameras, views=views)
    return CheckpointSummary(
        checkpoint=str(checkpoint), step=int(ckpt["step"]), train_steps_planned=train_cfg.get("steps"),
        init_from=train_cfg.get("init_from"), data=train_cfg.get("data"), parts=parts,
    )  # fmt: skip
