"""Optional GUI panels of the workbench: analyses (sweeps, failure cases) and offscreen export.

Each panel is a callable ``panel(workbench)`` that adds its folder to the GUI. A button's
callback only hands a job to the workbench's worker (``Workbench.submit_job``), which runs it
in its own thread between pipeline runs, holding the pipeline lock: the model never runs in
viser's callback threads nor concurrently with a run. Opening a failure case is a navigation
like any other (``Workbench.go_to``), so it keeps the inference settings of the controls.
Results (plots, exported PNGs) appear as images in the panel, the sweeps' numbers as a
markdown table beside the plot, and every message as a notification.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mv6d.data.camera_noise import CameraPoseNoise

if TYPE_CHECKING:
    from mv6d.pipeline import SceneRun
    from workbench.app import Workbench
    from workbench.sources import SceneSource

__all__ = [
    "SWEEP_SEEDS",
    "SWEEP_SIGMAS_DEG",
    "SWEEP_SIGMAS_MM",
    "analyses_panel",
    "default_panels",
    "export_panel",
    "perturbation_table",
    "view_count_table",
]

log = logging.getLogger(__name__)

SWEEP_SIGMAS_MM: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 40.0)
"""Translation sigmas of the perturbation sweep, mm."""
SWEEP_SIGMAS_DEG: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 4.0)
"""Rotation sigmas of the perturbation sweep (paired with ``SWEEP_SIGMAS_MM``), degrees."""
SWEEP_SEEDS: tuple[int, ...] = (0, 1, 2)
"""Seeds run at every sweep level."""


def _blank(height: int = 60, width: int = 320) -> np.ndarray:
    return np.full((height, width, 3), 245, np.uint8)


def _read_png_rgb(path: Path) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"could not read back {path}")
    return image[:, :, ::-1].copy()


def _mm(value_m: float) -> str:
    return "-" if not math.isfinite(value_m) else f"{value_m * 1000:.1f}"


def view_count_table(sweep: Any) -> str:
    """Markdown table of a ``ViewCountSweep``: one row per view count (means in mm, AUC, < 2 cm)."""
    lines = [
        "| views | subsets | ADD-S mm | ADD(-S) mm | ADD-S AUC | ADD(-S) AUC | ADD(-S) < 2 cm % | found % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sweep.rows:
        lines.append(
            f"| {r.num_views} | {r.num_subsets} | {_mm(r.mean_adds_m)} | {_mm(r.mean_add_or_adds_m)} | "
            f"{r.adds_auc:.1f} | {r.add_or_adds_auc:.1f} | {r.add_or_adds_below_pct:.0f} | {r.found_pct:.0f} |"
        )
    return "\n".join(lines)


def perturbation_table(sweep: Any) -> str:
    """Markdown table of a ``PerturbationSweep``: one row per level (ADD(-S) mean +- std over seeds, mm)."""
    lines = [
        "| sigma mm | sigma deg | seeds | ADD(-S) mm | std mm | AUC | < 2 cm % |",
        "|---|---|---|---|---|---|---|",
    ]
    for lv in sweep.levels:
        lines.append(
            f"| {lv.sigma_t_mm:g} | {lv.sigma_rot_deg:g} | {len(lv.seeds)} | {_mm(lv.mean_m)} | {_mm(lv.std_m)} | "
            f"{lv.add_or_adds_auc:.1f} | {lv.add_or_adds_below_pct:.0f} |"
        )
    return "\n".join(lines)


def _shown_run(wb: Workbench) -> tuple[SceneRun, dict[int, np.ndarray]]:
    """The result on screen and its dragged poses, with the pipeline set to its scene (call in
    the worker's thread)."""
    with wb.lock:
        result, ran = wb.last, wb.last_state
    if result is None or ran is None:
        raise ValueError("no run yet: wait for the first result")
    if wb.pipeline.scene is not result.scene:  # a run that failed set another scene meanwhile
        wb.pipeline.set_scene(result.scene)
    return result, ran.pose_overrides()


def eval_json_path(text: str, roots: Sequence[Path]) -> Path:
    """The ``.json`` file a tab asked for, resolved; it must lie inside one of ``roots`` (the
    workbench's eval folder, the folder it was started in), so a tab cannot make the server read
    files elsewhere."""
    path = Path(str(text)).expanduser()
    resolved = (path if path.is_absolute() else Path.cwd() / path).resolve()
    if resolved.suffix != ".json":
        raise ValueError(f"eval JSON must be a .json file, got {text!r}")
    allowed = [Path(r).resolve() for r in roots]
    if not any(resolved.is_relative_to(root) for root in allowed):
        raise ValueError(f"eval JSON {text!r} lies outside {', '.join(str(r) for r in allowed)}")
    return resolved


def analyses_panel(eval_cache: Path, evaluate: Callable[[str, int], Any] | None) -> Callable[[Workbench], None]:
    """The "Analyses" folder: view-count sweep, perturbation sweep and the failure-case browser.

    The sweeps run on the scene, views, camera-pose noise and inference settings on screen.

    Args:
        eval_cache: default path shown in the "eval JSON" field (an ``mv6d eval --json`` file).
        evaluate: ``evaluate(dataset name, num_views) -> EvalDocument`` that evaluates the test
            split of the workbench's current dataset once (the caller caches it on disk); None
            disables the "evaluate" button (an existing eval JSON can still be loaded).

    Opening a failure case switches to the workbench dataset whose folder is the eval JSON's
    ``data`` (the current dataset when none is).
    """

    def add(wb: Workbench) -> None:
        from mv6d.eval.document import EvalDocument
        from workbench import analyses

        gui = wb.server.gui
        state: dict[str, Any] = {"cases": [], "dataset": None}
        with gui.add_folder("Analyses", expand_by_default=False):
            sweep_views = gui.add_button("View-count sweep (every subset)")
            sweep_pert = gui.add_button("Perturbation sweep (0..40 mm, 0..4 deg)")
            plot = gui.add_image(_blank(), label="plot")
            table = gui.add_markdown("")
            eval_path = gui.add_text("eval JSON", str(eval_cache))
            run_eval = gui.add_button("Evaluate test split (cached)", disabled=evaluate is None)
            load_eval = gui.add_button("Load failure cases from eval JSON")
            cases = gui.add_dropdown("worst objects", ("(none loaded)",))
            open_case = gui.add_button("Open this case")
        wb.panels["analyses"] = {
            "sweep_views": sweep_views, "sweep_perturbation": sweep_pert, "plot": plot, "table": table,
            "eval_path": eval_path, "evaluate": run_eval, "load_eval": load_eval, "cases": cases, "open_case": open_case,
        }  # fmt: skip

        def job(name: str, fn: Callable[[], None]) -> Callable[[Any], None]:
            """A button callback that hands ``fn`` to the worker."""
            return wb.safe(lambda _: wb.submit_job(fn, slot=f"analyses: {name}"))

        def sweep_views_job() -> None:
            shown, dragged = _shown_run(wb)
            scene, noise, cfg = shown.scene, shown.settings.noise, shown.settings.inference
            wb.notify("View-count sweep", f"running every subset of {scene.num_views} views ...", seconds=4)
            sweep = analyses.view_count_sweep(lambda v: wb.pipeline.run(v, noise, dragged, cfg).results, scene.num_views)
            plot.image = analyses.plot_view_count_sweep(sweep, title=f"scene {scene.scene_id}: ADD-S / ADD(-S) vs views")
            table.content = f"**View-count sweep, scene {scene.scene_id}**\n\n" + view_count_table(sweep)
            wb.notify("View-count sweep", "done: see the plot in Analyses", seconds=4)

        def sweep_pert_job() -> None:
            shown, dragged = _shown_run(wb)
            scene, views, noise, cfg = shown.scene, shown.view_list, shown.settings.noise, shown.settings.inference
            wb.notify("Perturbation sweep", f"{len(SWEEP_SIGMAS_MM) * len(SWEEP_SEEDS)} runs on views {list(views)} ...", seconds=4)

            def run(t_mm: float, r_deg: float, seed: int) -> Sequence[Any]:
                level = CameraPoseNoise(t_mm / 1000.0, math.radians(r_deg), seed, noise.views)
                return wb.pipeline.run(views, level, dragged, cfg).results

            sweep = analyses.perturbation_sweep(run, SWEEP_SIGMAS_MM, SWEEP_SIGMAS_DEG, SWEEP_SEEDS)
            plot.image = analyses.plot_perturbation_sweep(sweep, title=f"scene {scene.scene_id}, views {list(views)}")
            table.content = f"**Perturbation sweep, scene {scene.scene_id}, views {list(views)}**\n\n" + perturbation_table(sweep)
            wb.notify("Perturbation sweep", "done: see the plot in Analyses", seconds=4)

        def show_cases(doc: EvalDocument) -> None:
            counts = [r.views for r in doc.runs if r.method == "mv6d"]
            if not counts:
                raise ValueError("the eval JSON has no mv6d run")
            found = analyses.worst_objects(doc, k=15, method="mv6d", views=max(counts))  # the most views evaluated
            state["cases"] = found
            state["dataset"] = wb.dataset_of_root(doc.data)
            labels = [
                f"{i + 1}. scene {c.scene_id} {c.name}: " + ("not found" if not c.found else f"{c.distance_m * 1000:.0f} mm")
                for i, c in enumerate(found)
            ]
            cases.options = labels or ("(no objects)",)
            wb.notify("Failure cases", f"{len(found)} worst objects listed under Analyses", seconds=4)

        def run_eval_job() -> None:
            if evaluate is None:
                raise ValueError("no dataset to evaluate")
            with wb.lock:
                views = wb.last.scene.num_views if wb.last else 1
            dataset = wb.dataset
            wb.notify("Evaluation", f"evaluating the test split of {dataset} once (cached on disk) ...", seconds=6)
            show_cases(evaluate(dataset, views))

        def load_eval_job() -> None:
            show_cases(EvalDocument.load(eval_json_path(eval_path.value, (eval_cache.parent, Path.cwd()))))

        def on_open_case(_: Any) -> None:
            labels = list(cases.options)
            if cases.value not in labels or not state["cases"]:
                raise ValueError("load the failure cases first")
            case = state["cases"][labels.index(cases.value)]
            wb.go_to(case.scene_id, views=case.view_list, object_name=case.name, dataset=state["dataset"])

        sweep_views.on_click(job("view-count sweep", sweep_views_job))
        sweep_pert.on_click(job("perturbation sweep", sweep_pert_job))
        run_eval.on_click(job("evaluate", run_eval_job))
        load_eval.on_click(job("load eval JSON", load_eval_job))
        open_case.on_click(wb.safe(on_open_case))

    return add


def export_panel(out_dir: Path) -> Callable[[Workbench], None]:
    """The "Export" folder: write the overlay PNG of what is on screen (offscreen, pyrender)."""

    def add(wb: Workbench) -> None:
        from workbench.export import export_overlay_png

        gui = wb.server.gui
        with gui.add_folder("Export", expand_by_default=False):
            button = gui.add_button("Export overlay PNG")
            preview = gui.add_image(_blank(), label="last export")
        wb.panels["export"] = {"export": button, "preview": preview}

        def export_job() -> None:
            with wb.lock:
                result = wb.last
            if result is None:
                raise ValueError("no run yet: wait for the first result")
            views = "-".join(str(v) for v in result.view_list)
            name = f"scene{result.scene.scene_id:06d}_views{views}"
            noise = result.settings.noise
            if noise.active:
                name += f"_perturb{noise.sigma_t_m * 1000:g}mm{math.degrees(noise.sigma_rot_rad):g}deg_seed{noise.seed}"
            path = export_overlay_png(out_dir / f"{name}.png", result, list(wb.models.values()))
            preview.image = _read_png_rgb(path)
            wb.notify("Exported", str(path), seconds=8)

        button.on_click(wb.safe(lambda _: wb.submit_job(export_job, slot="export")))

    return add


def default_panels(
    sources: Mapping[str, SceneSource], model: Any, info: Any, checkpoint: Path, out_dir: Path, cameras: str = "true"
) -> list[Callable[[Workbench], None]]:
    """The analyses and export panels for the launcher's scene sources (``workbench.launcher``).

    Args:
        sources: dataset name -> scene source, as the workbench's dataset selector names them;
            "Evaluate" evaluates the complete test scenes of the current one (cached per
            dataset and view count under ``out_dir/eval``).
        model, info: the network and its object tables.
        checkpoint: the checkpoint file (recorded in, and keying, the cached evaluation).
        out_dir: the cache folder (``eval/`` and ``exports/`` go there).
        cameras: camera poses given to the evaluated methods, "true" or "nominal".
    """
    from mv6d.data.dataset import LoaderConfig
    from mv6d.data.format import split_of

    eval_dir = out_dir / "eval"

    def evaluate(dataset: str, num_views: int) -> Any:
        from mv6d.eval.methods import MethodSettings
        from mv6d.eval.runner import evaluate_scenes
        from mv6d.pipeline import RunSettings
        from workbench.analyses import cached_split_eval

        if dataset not in sources:
            raise ValueError(f"dataset {dataset!r} has no scene source to evaluate (have {list(sources)})")
        source = sources[dataset]
        if source.root is None:
            raise ValueError(f"dataset {dataset!r} is held in memory: there is no folder to evaluate")
        test_ids = [s for s in source.frame_ids() if split_of(s) == "test" and source.has_scene(s)]
        if not test_ids:
            raise ValueError(
                f"{source.root} holds no complete test scene (ids with id % 10 == 9): "
                f"generate some with `mv6d generate --rig {source.rig or 'movingcam'} --scenes 9,19 --out {source.root}`"
            )
        loader = LoaderConfig(points_per_view=int(model.cfg.inference_points), class_obj_ids=model.cfg.classes)
        settings = MethodSettings(RunSettings(loader, cameras))
        cache = eval_dir / f"{source.root.name}_test_{num_views}views.json"
        return cached_split_eval(
            cache,
            lambda: evaluate_scenes(model, source.root, test_ids, ["mv6d"], [num_views], info, settings,
                                    checkpoint=str(checkpoint), split="test", progress=False),  # fmt: skip
            checkpoint, source.root, split="test",
        )

    first = next(iter(sources.values()))
    root = first.root if first.root is not None else Path(first.name)
    return [analyses_panel(eval_dir / f"{root.name}_test.json", evaluate), export_panel(out_dir / "exports")]
