"""Optional GUI panels of the workbench: analyses (sweeps, failure cases) and offscreen export.

Each panel is a callable ``panel(workbench)`` that adds its folder to the GUI; their buttons run
in viser's callback threads and hold ``workbench.pipeline_lock`` while they use the pipeline, so
they never run the model concurrently with the workbench's worker. Results (plots, exported
PNGs) appear as images in the panel, the sweeps' numbers as a markdown table beside the plot,
and every message as a notification.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench.pipeline import Perturbation

if TYPE_CHECKING:
    from workbench.app import Workbench

__all__ = [
    "analyses_panel",
    "export_panel",
    "default_panels",
    "perturbation_table",
    "view_count_table",
    "SWEEP_SIGMAS_MM",
    "SWEEP_SIGMAS_DEG",
    "SWEEP_SEEDS",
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


def analyses_panel(eval_cache: Path, evaluate: Callable[[str, int], dict] | None) -> Callable[["Workbench"], None]:
    """The "Analyses" folder: view-count sweep, perturbation sweep and the failure-case browser.

    Args:
        eval_cache: default path shown in the "eval JSON" field (an ``mv6d eval --json`` file).
        evaluate: ``evaluate(dataset name, num_views) -> eval JSON`` that evaluates the test split
            of the workbench's current dataset once (the caller caches it on disk); None disables
            the "evaluate" button (an existing eval JSON can still be loaded).

    Opening a failure case switches to the workbench dataset whose folder is the eval JSON's
    ``data`` (the current dataset when none is).
    """

    def add(wb: "Workbench") -> None:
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

        def current() -> tuple[Any, tuple[int, ...], Perturbation]:
            """Scene, views and perturbation on screen (call with the pipeline lock held)."""
            last, scene = wb.last, wb.pipeline.scene
            if last is None or scene is None:
                raise ValueError("no run yet: wait for the first result")
            if last.scene is not scene:  # a scene change is being drawn: use all its views
                return scene, tuple(range(scene.num_views)), last.perturbation
            return scene, last.view_list, last.perturbation

        def on_sweep_views(_: Any) -> None:
            with wb.pipeline_lock:
                scene, _views, pert = current()
                wb.notify("View-count sweep", f"running every subset of {scene.num_views} views ...", seconds=4)
                sweep = analyses.view_count_sweep(lambda v: wb.pipeline.run(v, pert).results, scene.num_views)
            plot.image = analyses.plot_view_count_sweep(sweep, title=f"scene {scene.scene_id}: ADD-S / ADD(-S) vs views")
            table.content = f"**View-count sweep, scene {scene.scene_id}**\n\n" + view_count_table(sweep)
            wb.notify("View-count sweep", "done: see the plot in Analyses", seconds=4)

        def on_sweep_pert(_: Any) -> None:
            with wb.pipeline_lock:
                scene, views, pert = current()
                wb.notify("Perturbation sweep", f"{len(SWEEP_SIGMAS_MM) * len(SWEEP_SEEDS)} runs on views {list(views)} ...", seconds=4)

                def run(t_mm: float, r_deg: float, seed: int) -> Sequence[Any]:
                    return wb.pipeline.run(views, Perturbation(t_mm, r_deg, seed, pert.views)).results

                sweep = analyses.perturbation_sweep(run, SWEEP_SIGMAS_MM, SWEEP_SIGMAS_DEG, SWEEP_SEEDS)
            plot.image = analyses.plot_perturbation_sweep(sweep, title=f"scene {scene.scene_id}, views {list(views)}")
            table.content = f"**Perturbation sweep, scene {scene.scene_id}, views {list(views)}**\n\n" + perturbation_table(sweep)
            wb.notify("Perturbation sweep", "done: see the plot in Analyses", seconds=4)

        def show_cases(doc: dict) -> None:
            counts = [r["views"] for r in doc["runs"] if r["method"] == "mv6d"]
            if not counts:
                raise ValueError("the eval JSON has no mv6d run")
            found = analyses.worst_objects(doc, k=15, method="mv6d", views=max(counts))  # the most views evaluated
            state["cases"] = found
            state["dataset"] = wb.dataset_of_root(doc["data"])
            labels = [
                f"{i + 1}. scene {c.scene_id} {c.name}: " + ("not found" if not c.found else f"{c.distance_m * 1000:.0f} mm")
                for i, c in enumerate(found)
            ]
            cases.options = labels or ("(no objects)",)
            wb.notify("Failure cases", f"{len(found)} worst objects listed under Analyses", seconds=4)

        def on_run_eval(_: Any) -> None:
            if evaluate is None:
                raise ValueError("no dataset to evaluate")
            views = wb.last.scene.num_views if wb.last else 1
            wb.notify("Evaluation", f"evaluating the test split of {wb.dataset} once (cached on disk) ...", seconds=6)
            with wb.pipeline_lock:
                doc = evaluate(wb.dataset, views)
            show_cases(doc)

        def on_load_eval(_: Any) -> None:
            show_cases(analyses.load_eval_json(Path(eval_path.value).expanduser()))

        def on_open_case(_: Any) -> None:
            labels = list(cases.options)
            if cases.value not in labels or not state["cases"]:
                raise ValueError("load the failure cases first")
            case = state["cases"][labels.index(cases.value)]
            wb.go_to(case.scene_id, views=case.view_list, object_name=case.name, dataset=state["dataset"])

        sweep_views.on_click(wb.safe(on_sweep_views))
        sweep_pert.on_click(wb.safe(on_sweep_pert))
        run_eval.on_click(wb.safe(on_run_eval))
        load_eval.on_click(wb.safe(on_load_eval))
        open_case.on_click(wb.safe(on_open_case))

    return add


def export_panel(out_dir: Path) -> Callable[["Workbench"], None]:
    """The "Export" folder: write the overlay PNG of what is on screen (offscreen, pyrender)."""

    def add(wb: "Workbench") -> None:
        from workbench.export import export_overlay_png

        gui = wb.server.gui
        with gui.add_folder("Export", expand_by_default=False):
            button = gui.add_button("Export overlay PNG")
            preview = gui.add_image(_blank(), label="last export")
        wb.panels["export"] = {"export": button, "preview": preview}

        def on_export(_: Any) -> None:
            with wb.lock:
                result = wb.last
            if result is None:
                raise ValueError("no run yet: wait for the first result")
            views = "-".join(str(v) for v in result.view_list)
            name = f"scene{result.scene.scene_id:06d}_views{views}"
            if result.perturbation.active:
                p = result.perturbation
                name += f"_perturb{p.sigma_t_mm:g}mm{p.sigma_rot_deg:g}deg_seed{p.seed}"
            path = export_overlay_png(out_dir / f"{name}.png", result, list(wb.models.values()))
            preview.image = _read_png_rgb(path)
            wb.notify("Exported", str(path), seconds=8)

        button.on_click(wb.safe(on_export))

    return add


def default_panels(
    stores: Mapping[str, Any], model: Any, info: Any, checkpoint: Path, out_dir: Path
) -> list[Callable[["Workbench"], None]]:
    """The analyses and export panels for the launcher's scene stores (``workbench.launcher``).

    Args:
        stores: dataset name -> ``SceneStore``, as the workbench's dataset selector names them;
            "Evaluate" evaluates the complete test scenes of the current one (cached per
            dataset and view count under ``out_dir/eval``).
        model, info: the network and its object tables.
        checkpoint: the checkpoint file (recorded in, and keying, the cached evaluation).
        out_dir: the cache folder (``eval/`` and ``exports/`` go there).
    """
    from mv6d.data.dataset import LoaderConfig
    from mv6d.data.format import split_of

    eval_dir = out_dir / "eval"

    def evaluate(dataset: str, num_views: int) -> dict:
        from mv6d.eval.runner import evaluate_scenes
        from workbench.analyses import cached_split_eval

        if dataset not in stores:
            raise ValueError(f"dataset {dataset!r} has no scene store to evaluate (have {list(stores)})")
        store = stores[dataset]
        test_ids = [s for s in store.scene_ids if split_of(s) == "test" and store.has_scene(s)]
        if not test_ids:
            raise ValueError(
                f"{store.root} holds no complete test scene (ids with id % 10 == 9): "
                f"generate some with `mv6d generate --rig {store.rig} --scenes 9,19 --out {store.root}`"
            )
        cfg = LoaderConfig(points_per_view=int(getattr(model.cfg, "points_per_view", 1024)))
        cache = eval_dir / f"{store.root.name}_test_{num_views}views.json"
        return cached_split_eval(
            cache,
            lambda: evaluate_scenes(model, store.root, test_ids, ["mv6d"], [num_views], info, cfg,
                                    checkpoint=str(checkpoint), split="test", progress=False),  # fmt: skip
            checkpoint, store.root, split="test",
        )

    first = next(iter(stores.values()))
    return [analyses_panel(eval_dir / f"{first.root.name}_test.json", evaluate), export_panel(out_dir / "exports")]
