"""The typed eval document (mv6d.eval.document): JSON round trips, old files, bad files, run look-up.

References: the committed checkpoint summary (its bytes), the JSON form written out and parsed
back with the standard library, and reports recomputed here from the objects' distances.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eval_docs import document, obj
from mv6d.assets import SHIPPED_CHECKPOINT
from mv6d.eval.document import CheckpointSummary, EvalDocument, EvalRun, report_of_objects
from mv6d.metrics import auc

REPO = Path(__file__).resolve().parent.parent
_OLD = {"add_or_adds_auc": "adds_or_add_auc", "add_or_adds_below_pct": "adds_or_add_below_pct"}


def _doc() -> EvalDocument:
    rng = np.random.default_rng(3)
    objects = [obj(s, o, None if rng.random() < 0.2 else float(rng.uniform(0, 0.08)), score=0.5, time_s=0.1)
               for s in (9, 19) for o in (1, 2, 3)]  # fmt: skip
    runs = [
        EvalRun.of("mv6d", 3, objects, "fused", [{"scene_id": 19, "error": "mv6d: ValueError: x"}]),
        EvalRun.of("pvn3d", 3, objects[:3], "one view", scene_extra=[{"scene_id": 9, "camera_poses": []}]),
        EvalRun.of("cosypose", 1, []),
    ]
    return document(runs).with_extra(cache_key={"split": "test"})


def _old_style(data: dict) -> dict:
    """``data`` as the versions before the ADD(-S) rename wrote it, with wrong numbers in it."""
    out = json.loads(json.dumps(data))
    for run in out["runs"]:
        rep = run["report"]
        for row in [] if rep is None else [*rep["classes"], rep["all"], rep["mean_of_classes"]]:
            for new, old in _OLD.items():
                row[old] = -1.0
                del row[new]
    return out


def test_json_round_trip_and_atomic_save(tmp_path):
    doc = _doc()
    data = doc.to_dict()
    assert list(data)[:6] == ["checkpoint", "data", "split", "cameras", "camera_noise_m", "scene_ids"]
    assert data["cache_key"] == {"split": "test"} and data["runs"][2]["report"] is None
    path = doc.save(tmp_path / "eval.json")
    assert [p.name for p in tmp_path.iterdir()] == ["eval.json"]
    on_disk = json.loads(path.read_text())
    assert on_disk == data
    back = EvalDocument.load(path)
    assert back == doc and back.to_dict() == on_disk
    # The report stored is the one of the objects' distances.
    d = doc.run("mv6d", 3).distances("add_or_adds_m")
    assert doc.run("mv6d", 3).report.all.add_or_adds_auc == pytest.approx(auc(d, 0.1), abs=1e-12)
    found = [o for o in back.run("mv6d", 3).objects if o.found]
    assert found and all(o.T_est.shape == (4, 4) and o.T_gt.shape == (4, 4) for o in found)
    assert all(o.T_est is None for o in back.run("mv6d", 3).objects if not o.found)


def test_the_committed_checkpoint_summary_round_trips_byte_for_byte(tmp_path):
    for path in sorted((REPO / "assets" / "checkpoints").glob("*.eval.json")):
        data = json.loads(path.read_text())
        summary = CheckpointSummary.load(path)
        assert summary.to_dict() == data
        assert summary.parts["fixcam_test"].views[3][0].all.count > 0
        assert summary.save(tmp_path / path.name).read_text() == path.read_text()


def test_an_old_style_document_loads_with_its_reports_recomputed(tmp_path):
    doc = _doc()
    path = tmp_path / "old.json"
    path.write_text(json.dumps(_old_style(doc.to_dict())))
    back = EvalDocument.load(path)
    for run, old in zip(back.runs, doc.runs, strict=True):
        assert run.report == report_of_objects(run.objects) == old.report
    assert back.run("mv6d", 3).report.all.add_or_adds_auc >= 0.0  # not the -1 stored under the old key


def test_an_old_style_summary_fails_with_how_to_regenerate_it(tmp_path):
    path = SHIPPED_CHECKPOINT.with_name(SHIPPED_CHECKPOINT.stem + ".eval.json")
    data = json.loads(path.read_text())
    rep = data["fixcam_test"]["views"]["3"]["report"]
    rep["all"]["adds_or_add_auc"] = rep["all"].pop("add_or_adds_auc")
    old = tmp_path / "old.eval.json"
    old.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"fixcam_test\.views\['3'\]\.report.*older version.*make_results\.py --skip-eval --summary"):
        CheckpointSummary.load(old)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["runs"][0]["objects"][3].pop("obj_id"), r"runs\[0\]\.objects\[3\]: missing key 'obj_id'"),
        (lambda d: d.pop("split"), r"eval JSON: missing key 'split'"),
        (lambda d: d.update(views=3) or d.pop("runs"), r"eval JSON: missing key 'runs'"),
        (lambda d: d["runs"][1].update(views="3"), r"runs\[1\]: 'views' must be an int, got '3'"),
        (lambda d: d["runs"][0]["objects"][0].update(add_or_adds_m=-1.0), r"runs\[0\]\.objects\[0\]: 'add_or_adds_m' must be a number >= 0"),
        (lambda d: d["runs"][0]["objects"][0].update(T_ref_obj_est=None), r"runs\[0\]\.objects\[0\]: a found object needs"),
        (lambda d: d["runs"][0]["objects"][0].update(T_ref_obj_gt=[[1, 0], [0, 1]]), r"'T_ref_obj_gt' must be a finite 4x4"),
        (lambda d: d["runs"][0]["failures"][0].pop("error"), r"runs\[0\]\.failures\[0\]: missing key 'error'"),
        (lambda d: d["runs"][0]["report"]["all"].pop("count"), r"runs\[0\]\.report must be an AccuracyReport"),
        (lambda d: d["runs"].append(d["runs"][0]), r"\('mv6d', 3\)\] given more than once"),
        (lambda d: d.update(scene_ids="9"), r"eval JSON: 'scene_ids' must be a list"),
    ],
)
def test_a_malformed_document_names_the_field_the_file_and_how_to_regenerate(tmp_path, edit, message):
    data = _doc().to_dict()
    found = next(o for o in data["runs"][0]["objects"] if o["found"])
    data["runs"][0]["objects"].remove(found)
    data["runs"][0]["objects"].insert(0, found)  # objects[0] is a found one
    edit(data)
    with pytest.raises(ValueError, match=message):
        EvalDocument.from_dict(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"bad\.json.*" + message + r".*regenerate it with `mv6d eval \.\.\. --json PATH`"):
        EvalDocument.load(path)


def test_unreadable_files(tmp_path):
    (tmp_path / "cut.json").write_text('{"runs": [')
    with pytest.raises(ValueError, match="is not valid JSON"):
        EvalDocument.load(tmp_path / "cut.json")
    with pytest.raises(ValueError, match="does not exist"):
        EvalDocument.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="eval JSON must be a JSON object, got list"):
        EvalDocument.from_dict([])


def test_run_look_up_names_the_runs_available():
    doc = _doc()
    assert doc.run("pvn3d", 3) is doc.runs[1] and doc.run("pvn3d") is doc.runs[1]
    assert doc.find_run("pvn3d", 1) is None and doc.available() == [("mv6d", 3), ("pvn3d", 3), ("cosypose", 1)]
    with pytest.raises(ValueError, match=r"no run of 'mv6d' on 1 view \(it has: mv6d on 3 views, pvn3d on 3 views, cosypose on 1 view\)"):
        doc.run("mv6d", 1)
    two = document([EvalRun.of("mv6d", 1, []), EvalRun.of("mv6d", 3, [])])
    with pytest.raises(ValueError, match="2 runs of 'mv6d'.*pass views"):
        two.run("mv6d")
    assert doc.unreadable_scenes == set()


def test_records_refuse_inconsistent_objects():
    with pytest.raises(ValueError, match="an object not found must have null distances"):
        replace(obj(9, 1, None), adds_m=0.01)
    found = obj(9, 1, 0.02)
    assert found.found and found.distance("adds_m") == 0.02 and obj(9, 2, None).distance("add_m") == np.inf
    with pytest.raises(ValueError, match="key must be one of"):
        found.distance("add")
