"""The workbench's Analyses and Export panels, driven from Python (no browser).

Two small FixCam test scenes (9 and 19, 3 views) are synthesized into a dataset folder; the app
runs on them with the shipped checkpoint. Buttons are clicked by assigning their value, as
viser does for a browser click.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from mv6d.assets import SHIPPED_CHECKPOINT
from mv6d.data import format as fmt
from mv6d.data.camera_noise import CameraPoseNoise
from workbench.pipeline import ScenePipeline
from workbench.sources import SceneSource

CHECKPOINT = SHIPPED_CHECKPOINT
SCENES = (9, 19)


@pytest.fixture(scope="module")
def dataset(models, renderer, tmp_path_factory) -> Path:
    from mv6d.data.synth.scene import synthesize_scene

    root = tmp_path_factory.mktemp("fixcam")
    for scene_id in SCENES:
        fmt.save_scene(fmt.scene_dir(root, scene_id), synthesize_scene("fixcam", scene_id, models, renderer=renderer).to_record())
    return root


@pytest.fixture(scope="module")
def model_and_info(shipped_model, info):
    return shipped_model, info


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    """The workbench's output folder (its eval JSON files live there)."""
    return tmp_path_factory.mktemp("out")


@pytest.fixture(scope="module")
def app(dataset, model_and_info, models, out):
    import viser

    from workbench.app import Workbench
    from workbench.panels import analyses_panel, export_panel

    model, info = model_and_info
    other = fmt.load_scene(fmt.scene_dir(dataset, 9))
    other = dataclasses.replace(other, scene_id=5, rgb=other.rgb[:, :, ::-1].copy())
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    sources = [SceneSource(dataset, name="tiny"), SceneSource.from_records({5: other}, name="other")]
    wb = Workbench(
        server, ScenePipeline(model, info), models, sources, 19, views=(0, 1, 2),
        extra_panels=[analyses_panel(out / "eval.json", None), export_panel(out / "exports")],
    )  # fmt: skip
    assert wb.wait_ready(60) and wb.wait_idle(30)
    wb.out_dir = out
    yield wb
    wb.close()
    server.stop()


def _click(button) -> None:
    button.value = True  # viser runs a button's callbacks on every assignment


def _click_and_wait(app, button) -> None:
    """Click, then wait for the job the button handed to the worker."""
    jobs = app.worker.completed
    _click(button)
    assert app.wait_idle(300) and app.worker.completed > jobs


def _mean_found_mm(results) -> float:
    d = np.array([r.errors.add_or_adds_m for r in results])
    return float(d[np.isfinite(d)].mean() * 1000)


def _table_rows(markdown: str) -> list[list[str]]:
    rows = [line.strip("|").split("|") for line in markdown.splitlines() if line.startswith("| ") and "---" not in line]
    return [[c.strip() for c in row] for row in rows[1:]]  # without the header


def test_view_count_sweep_shows_a_plot_and_a_table(app, caplog):
    handles = app.panels["analyses"]
    blank = handles["plot"].image.copy()
    runs = app.runs
    with caplog.at_level(logging.ERROR):
        _click_and_wait(app, handles["sweep_views"])
    assert "workbench:" not in caplog.text
    image = handles["plot"].image
    assert image.shape != blank.shape and image.dtype == np.uint8 and image.std() > 10
    rows = _table_rows(handles["table"].content)
    assert [(r[0], r[1]) for r in rows] == [("1", "3"), ("2", "3"), ("3", "1")]  # C(3, k) subsets per count
    # The 3-view row is the one subset (0, 1, 2): its mean ADD(-S), run again here.
    with app.pipeline_lock:
        expected = _mean_found_mm(app.pipeline.run((0, 1, 2)).results)
    assert float(rows[2][3]) == pytest.approx(expected, abs=0.051)
    assert app.runs == runs  # the sweep ran as a job of the worker, not as workbench runs


def test_perturbation_sweep_shows_a_plot_and_a_table(app, monkeypatch):
    from workbench import panels

    monkeypatch.setattr(panels, "SWEEP_SIGMAS_MM", (0.0, 30.0))
    monkeypatch.setattr(panels, "SWEEP_SIGMAS_DEG", (0.0, 3.0))
    monkeypatch.setattr(panels, "SWEEP_SEEDS", (0, 1))
    app.go_to(19, views=(1, 2))
    assert app.wait_idle(30)
    handles = app.panels["analyses"]
    handles["plot"].image = np.zeros((10, 10, 3), np.uint8)
    _click_and_wait(app, handles["sweep_perturbation"])
    assert handles["plot"].image.shape[0] > 10 and handles["plot"].image.std() > 10
    assert "views [1, 2]" in handles["table"].content
    rows = _table_rows(handles["table"].content)
    assert [r[:3] for r in rows] == [["0", "0", "2"], ["30", "3", "2"]]
    with app.pipeline_lock:
        clean = _mean_found_mm(app.pipeline.run((1, 2)).results)
        noisy = [_mean_found_mm(app.pipeline.run((1, 2), CameraPoseNoise(0.03, math.radians(3.0), s)).results) for s in (0, 1)]
    assert float(rows[0][3]) == pytest.approx(clean, abs=0.051)
    assert float(rows[0][4]) == pytest.approx(0.0, abs=0.051)  # no noise: both seeds agree
    assert float(rows[1][3]) == pytest.approx(np.mean(noisy), abs=0.051)
    assert float(rows[1][4]) == pytest.approx(np.std(noisy), abs=0.051)


@pytest.fixture(scope="module")
def eval_json(dataset, model_and_info, out) -> Path:
    """``mv6d eval --json`` of the two scenes (mv6d, 3 views)."""
    from mv6d.data.dataset import LoaderConfig
    from mv6d.eval.methods import MethodSettings
    from mv6d.eval.runner import evaluate_scenes
    from mv6d.pipeline import RunSettings

    model, info = model_and_info
    settings = MethodSettings(RunSettings(LoaderConfig(points_per_view=model.cfg.inference_points)))
    document = evaluate_scenes(model, dataset, list(SCENES), ["mv6d"], [3], info, settings,
                               checkpoint=str(CHECKPOINT), split="test", progress=False)  # fmt: skip
    return document.save(out / "failures.json")


def _load_cases(app, path: Path) -> list[str]:
    handles = app.panels["analyses"]
    handles["eval_path"].value = str(path)
    _click_and_wait(app, handles["load_eval"])
    return list(handles["cases"].options)


def test_failure_case_browser_end_to_end(app, eval_json):
    import json

    doc = json.loads(eval_json.read_text())
    app.set_dataset("other")  # opening a case must come back to the dataset the JSON evaluated
    assert app.wait_idle(30) and app.last.scene.scene_id == 5
    handles = app.panels["analyses"]
    labels = _load_cases(app, eval_json)
    objects = doc["runs"][0]["objects"]
    assert len(labels) == min(15, len(objects))
    # Worst first: not found, then by ADD(-S) descending; compare with the JSON sorted here.
    worst = sorted(objects, key=lambda o: (o["found"], -(o["add_or_adds_m"] or 0.0), o["scene_id"], o["obj_id"]))
    for i, (label, obj) in enumerate(zip(labels, worst)):
        m = re.fullmatch(r"(\d+)\. scene (\d+) (\S+): (not found|(\d+) mm)", label)
        assert m, label
        assert (int(m[1]), int(m[2]), m[3]) == (i + 1, obj["scene_id"], obj["name"])
        if obj["found"]:
            assert int(m[5]) == round(obj["add_or_adds_m"] * 1000)
    shown = [o["add_or_adds_m"] for o in worst[: len(labels)] if o["found"]]
    assert shown == sorted(shown, reverse=True)

    # Choose a case of scene 9 (not the scene the app started on) and open it.
    k = next(i for i, o in enumerate(worst[: len(labels)]) if o["scene_id"] == 9)
    handles["cases"].value = labels[k]
    _click(handles["open_case"])
    assert app.wait_idle(60)
    assert app.dataset == "tiny" and app.controls.dataset_select.value == "tiny"
    assert app.last.scene.scene_id == 9 and app.last.view_list == tuple(worst[k]["view_list"])
    assert app.controls.object_select.value == worst[k]["name"]
    assert app.controls.scene_number.value == 9


def test_opening_a_failure_case_keeps_the_refiner_setting(app, eval_json):
    """A failure case opens through the same action as any navigation: the refiner slider holds."""
    from mv6d.pose.voting import InferenceConfig

    assert InferenceConfig().object_refine_steps != 1  # so that 1 is the slider's doing
    app.go_to(19, views=(0, 1, 2))
    app.controls.refine_steps.value = 1
    assert app.wait_idle(60) and app.last.settings.inference.object_refine_steps == 1
    handles = app.panels["analyses"]
    labels = _load_cases(app, eval_json)
    k = next(i for i, label in enumerate(labels) if " scene 9 " in label)  # another scene than the one on screen
    handles["cases"].value = labels[k]
    runs = app.runs
    _click(handles["open_case"])
    assert app.wait_idle(60) and app.runs > runs
    assert app.last.scene.scene_id == 9  # a real run on the case's scene ...
    assert app.last.settings.inference.object_refine_steps == 1  # ... with the slider's refiner steps
    assert app.controls.refine_steps.value == 1
    app.controls.refine_steps.value = InferenceConfig().object_refine_steps
    assert app.wait_idle(60)


def test_export_button_writes_an_overlay_png(app):
    app.go_to(9, views=(0, 1, 2))
    assert app.wait_idle(30)
    handles = app.panels["export"]
    _click_and_wait(app, handles["export"])
    pngs = sorted((app.out_dir / "exports").glob("scene000009_views0-1-2*.png"))
    assert len(pngs) == 1
    image = cv2.imread(str(pngs[0]), cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(handles["preview"].image, image)
    rgb = app.scene.rgb[0]
    H, W = rgb.shape[:2]
    assert image.shape[0] > H and image.shape[1] >= W  # the view, a title band (and a legend)
    view = image[image.shape[0] - H :, :W].astype(int)
    changed = np.abs(view - rgb.astype(int)).sum(axis=2) > 0
    assert changed.mean() > 0.005  # meshes and labels drawn over the raw RGB


def test_default_panels_evaluate_the_current_dataset_once(dataset, model_and_info, models, tmp_path):
    import viser

    from workbench.app import Workbench
    from workbench.panels import default_panels

    model, info = model_and_info
    tiny = SceneSource(dataset, name="tiny")
    scene = fmt.load_scene(fmt.scene_dir(dataset, 19))
    empty_root = tmp_path / "empty"
    fmt.save_scene(fmt.scene_dir(empty_root, 3), dataclasses.replace(scene, scene_id=3))
    empty = SceneSource(empty_root, name="empty")  # a train scene only: nothing to evaluate
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    panels = default_panels({"tiny": tiny, "empty": empty}, model, info, CHECKPOINT, tmp_path / "cache")
    wb = Workbench(server, ScenePipeline(model, info), models, [tiny, empty], 19, views=(0, 1, 2), extra_panels=panels)
    try:
        assert wb.wait_ready(60) and wb.wait_idle(30)
        handles = wb.panels["analyses"]
        assert not handles["evaluate"].disabled
        _click_and_wait(wb, handles["evaluate"])
        cache = tmp_path / "cache" / "eval" / f"{dataset.name}_test_3views.json"
        assert cache.is_file()
        labels = list(handles["cases"].options)
        assert len(labels) > 3 and labels[0].startswith("1. scene ")
        stamp = cache.stat().st_mtime_ns
        _click_and_wait(wb, handles["evaluate"])  # the second time comes from the cache
        assert cache.stat().st_mtime_ns == stamp and list(handles["cases"].options) == labels

        wb.set_dataset("empty")
        assert wb.wait_idle(30)
        errors = []
        wb._on_error = errors.append  # what the notification would show
        _click_and_wait(wb, handles["evaluate"])
        assert len(errors) == 1 and "holds no complete test scene" in str(errors[0])
    finally:
        wb.close()
        server.stop()


def test_eval_json_path_stays_inside_the_allowed_folders(tmp_path, monkeypatch):
    from workbench.panels import eval_json_path

    monkeypatch.chdir(tmp_path)
    evals = tmp_path / "out" / "eval"
    evals.mkdir(parents=True)
    assert eval_json_path("out/eval/a.json", [evals]) == evals / "a.json"
    assert eval_json_path(str(evals / "b.json"), [evals]) == evals / "b.json"
    assert eval_json_path("here.json", [evals, tmp_path]) == tmp_path / "here.json"
    for bad, match in (
        ("/etc/passwd.json", "lies outside"),
        ("out/eval/../../../x.json", "lies outside"),
        ("out/eval/a.txt", "must be a .json file"),
    ):
        with pytest.raises(ValueError, match=match):
            eval_json_path(bad, [evals])
