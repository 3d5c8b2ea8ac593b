"""``mv6d eval``: the paper's evaluation (Tables I-III) of a checkpoint: MV6D and its baselines."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal


def _int_list(text: str, what: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"mv6d eval: --{what} must be a comma-separated list of integers, got {text!r}") from None
    if not values or len(set(values)) != len(values) or min(values) < 1:
        raise SystemExit(f"mv6d eval: --{what} must list distinct integers >= 1, got {text!r}")
    return values


def eval_checkpoint(
    checkpoint: Path,
    data: Path,
    split: Literal["train", "test", "all"] = "test",
    layout: Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"] | None = None,
    anchor_obj_id: int | None = None,
    views: str = "3",
    method: str = "mv6d",
    cameras: Literal["true", "nominal"] = "true",
    camera_noise_mm: float = 0.0,
    scenes: str | None = None,
    json: Path | None = None,
    bop_csv: Path | None = None,
    bop19: Path | None = None,
    plots: Path | None = None,
    models: Path | None = None,
    symmetric: str = "bop",
    points_per_view: int | None = None,
    device: str = "cpu",
    threads: int | None = None,
    object_net_passes: int | None = None,
    object_net_draws: int | None = None,
    object_refine_steps: int | None = None,
    colour_twins: bool = True,
    progress: bool = True,
) -> int:
    """Evaluate a checkpoint with MV6D and the PVN3D / CosyPose baselines on the same scenes, and
    print the paper's tables (per class, ALL pooled, MEAN of classes).

    The view list of --views V is cameras 0..V-1, camera 0 the reference frame; every method is
    scored on the objects visible in at least one listed view (a missed one is a failure).

    Args:
        checkpoint: Checkpoint file (``latest.pt`` of a run or a shipped one).
        data: Dataset root: an MV-YCB root (``mv6d generate``) or a BOP root (train_pbr/, test/, ...).
        split: Scenes of split.json (a BOP root: its test*/val* or train* folders): test, train or all.
        layout: The layout of --data (mv6d/data/layouts.py); default: recognised from its files.
        anchor_obj_id: For bop-video scenes without world camera poses (cam_R_w2c / cam_t_w2c in
            scene_camera.json, as YCB-V's test videos): the obj_id of a static object whose frame
            is the world.
        views: View counts, comma separated, e.g. 3 or 1,2,3,4 (Table III layout).
        method: Methods, comma separated: mv6d, pvn3d, cosypose, cosypose-unknown (camera poses estimated from the objects), mv6d-unknown (mv6d fused with those estimated poses).
        cameras: Camera poses given to every method: true, or the scenes' nominal ones (WiggleCam).
        camera_noise_mm: Move every given camera's centre by a Gaussian offset of this standard
            deviation per world axis, mm (the reference camera too, seeded per scene and view
            list, the same for every method): a WiggleCam of any size on any scenes.
        scenes: Keep the split's scenes among these ids: "A:B" (B exclusive), "N" or a comma list.
        json: Write every number, pose and distance here (the eval JSON document).
        bop_csv: Write the estimates in the BOP results format; with several runs, one file per
            run named ``STEM_METHOD-Vviews.csv`` beside it.
        bop19: Folder for the BOP challenge files of every run (results file named
            METHOD_DATASET-SPLIT.csv, SPLIT_targets_bop19.json, scores_bop19.json) and print the
            BOP average recall (VSD, MSSD, MSPD) per object.
        plots: Folder for the accuracy-threshold curves (ADD-S and ADD(-S), 0..10 cm).
        models: Object models folder; default: DATA/models, else the project's assets/models.
        symmetric: Which objects ADD(-S) scores with ADD-S: bop (those with a BOP symmetry field
            in models_info.json; none of the MV-YCB objects), posecnn (the five symmetric YCB-V
            classes of PoseCNN / PVN3D: 024_bowl, 036_wood_block, 051_large_clamp,
            052_extra_large_clamp, 061_foam_brick, by name or YCB-V id), or obj_ids such as 13,16.
            The JSON and the tables name the rule.
        points_per_view: Points drawn per view; default: the checkpoint's inference setting
            (``ModelConfig.inference_points``: its own, else the points it was trained with).
        device: cpu, cuda or cuda:N.
        threads: torch CPU threads (default: torch's choice).
        object_net_passes: Passes of the object keypoint network over each object, each
            recentred on the previous pass's centre (checkpoints that carry one); default:
            ``InferenceConfig``'s.
        object_net_draws: Crops drawn per object and pass, their keypoints averaged; default:
            ``InferenceConfig``'s.
        object_refine_steps: Steps of the object refiner (checkpoints that carry one; 0: off);
            default: ``InferenceConfig``'s.
        colour_twins: Tell near-symmetric poses apart by the objects' colours (after the
            refiner; ``InferenceConfig.colour_twins``); --no-colour-twins turns it off.
        progress: Show a progress bar over the scenes.

    Returns:
        0 when every scene was evaluated, 1 when some were unreadable (listed; counted as failures).
    """
    from mv6d.eval.methods import METHODS, MethodSettings

    methods = [m.strip() for m in method.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown or len(set(methods)) != len(methods):
        raise SystemExit(f"mv6d eval: --method must list distinct methods of {', '.join(METHODS)}, got {method!r}")
    counts = _int_list(views, "views")
    if not Path(checkpoint).is_file():
        raise SystemExit(f"mv6d eval: checkpoint {checkpoint} does not exist")
    from mv6d.data.layouts import open_dataset

    try:
        dataset = open_dataset(data, layout, anchor_obj_id=anchor_obj_id)
    except ValueError as exc:
        raise SystemExit(f"mv6d eval: {exc}") from None
    print(f"{data}: {dataset.describe()}")

    import torch

    from mv6d.data.camera_noise import CameraPoseNoise
    from mv6d.data.dataset import LoaderConfig
    from mv6d.data.generate import dataset_looks
    from mv6d.data.models import load_object_models
    from mv6d.eval.bop_csv import bop_estimates_of_run, write_bop_csv
    from mv6d.eval.plots import plot_accuracy_curves
    from mv6d.eval.report import format_document
    from mv6d.eval.runner import evaluate_scenes, select_scene_ids
    from mv6d.pose.voting import InferenceConfig
    from mv6d.pipeline import RunSettings
    from mv6d.train.checkpoint import load_checkpoint, load_model, stored_object_table
    from mv6d.data.objects import check_object_table, model_info, parse_symmetry_rule, symmetry_rule_name
    from mv6d.eval.runner import check_objects_known

    if threads is not None:
        torch.set_num_threads(threads)
    try:
        ids = select_scene_ids(dataset, split, scenes)
        if not (math.isfinite(camera_noise_mm) and camera_noise_mm >= 0):
            raise ValueError(f"--camera-noise-mm must be a finite number >= 0, got {camera_noise_mm}")
        overrides = {
            "object_net_passes": object_net_passes,
            "object_net_draws": object_net_draws,
            "object_refine_steps": object_refine_steps,
        }
        inference_cfg = InferenceConfig(
            **{k: v for k, v in overrides.items() if v is not None}, colour_twins=colour_twins
        )
        symmetry_rule = parse_symmetry_rule(symmetric)
    except ValueError as exc:
        raise SystemExit(f"mv6d eval: {exc}") from None
    model, cfg = load_model(checkpoint, map_location=device)
    stored = load_checkpoint(checkpoint)
    trained = (stored.get("train_config") or {}).get("view_counts")
    step = stored.get("step")
    del stored
    table = stored_object_table(checkpoint)
    models_dir = models if models is not None else dataset.models_dir
    try:
        object_models = load_object_models(models_dir)
        check_object_table(table, object_models, f"checkpoint {checkpoint}")
        info = model_info(object_models, symmetry_rule, looks=dataset_looks(data))
        check_objects_known(dataset, ids, cfg.classes, {m.obj_id for m in object_models})
    except ValueError as exc:
        raise SystemExit(f"mv6d eval: {exc}") from None
    run_settings = RunSettings(
        loader=LoaderConfig(points_per_view=points_per_view or cfg.inference_points, class_obj_ids=cfg.classes),
        cameras=cameras,
        noise=CameraPoseNoise(sigma_t_m=camera_noise_mm / 1000.0),
        inference=inference_cfg,
    )
    single = f"single-view model: {Path(checkpoint).name} (step {step}, trained on view counts {trained})"
    doc = evaluate_scenes(
        model, dataset, ids, methods, counts, info, MethodSettings(run_settings),
        checkpoint=str(checkpoint), split=split, notes={"pvn3d": single, "cosypose": single, "cosypose-unknown": single, "mv6d-unknown": single}, progress=progress,
        symmetric_rule=symmetry_rule_name(symmetry_rule),
    )  # fmt: skip
    print(format_document(doc))
    if json is not None:
        print(f"wrote {doc.save(json)}")
    if bop_csv is not None:
        for run in doc.runs:
            path = Path(bop_csv)
            if len(doc.runs) > 1:
                path = path.with_name(f"{path.stem}_{run.method}-{run.views}views{path.suffix or '.csv'}")
            print(f"wrote {write_bop_csv(path, bop_estimates_of_run(run))}")
    if bop19 is not None:
        from mv6d.eval.bop19 import symmetries_of_models_dir, write_bop19

        for path in write_bop19(Path(bop19), doc, object_models, symmetries_of_models_dir(models_dir)):
            print(f"wrote {path}")
    if plots is not None:
        noise = f" + {camera_noise_mm:g} mm noise" if camera_noise_mm else ""
        title = f"{Path(data).name}, {len(ids)} scenes, {cameras} camera poses{noise}"
        for path in plot_accuracy_curves(doc.runs, Path(plots), title):
            print(f"wrote {path}")
    return 1 if doc.unreadable_scenes else 0
