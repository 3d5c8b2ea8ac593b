"""scripts/make_results.py renders docs/results.md from eval JSON documents.

The documents are the oracle evaluation of ``test_eval_runner`` (3 scenes, every method, 1 and 3
views), written under every experiment's name; the page must state the orderings those numbers
give, carry the pose-error tables, and name a separate WiggleCam checkpoint when one served.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import torch

from mv6d.model.network import MV6DNet
from mv6d.train.checkpoint import save_checkpoint
from test_eval_runner import data, doc  # noqa: F401  (fixtures)
from test_train import tiny_model_config

REPO = Path(__file__).resolve().parent.parent


def _make_results():
    spec = importlib.util.spec_from_file_location("make_results", REPO / "scripts" / "make_results.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["make_results"] = module  # its dataclasses look their module up while being built
    spec.loader.exec_module(module)
    return module


def _checkpoint(path: Path, step: int, **train_cfg) -> Path:
    torch.manual_seed(0)
    cfg = tiny_model_config()
    return save_checkpoint(path, MV6DNet(cfg), None, None, step, 0, cfg, {"steps": step, "view_counts": [1, 3], **train_cfg})


def _ordering(doc: dict) -> str:
    """The ADD(-S) AUC ranking of mv6d, cosypose and pvn3d at 3 views, computed here."""
    values = {r["method"]: r["report"]["all"]["adds_or_add_auc"] for r in doc["runs"] if r["views"] == 3}
    ranked = sorted(("mv6d", "cosypose", "pvn3d"), key=lambda m: -values[m])
    return " > ".join(f"{m} ({values[m]:.1f})" for m in ranked)


def _write(out: Path, doc: dict, main: Path, wiggle: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in ("fixcam", "fixcam_paired", "movingcam", "wigglecam_nominal", "wigglecam_true"):
        ckpt = wiggle if name.startswith("wigglecam") else main
        (out / f"{name}.json").write_text(json.dumps({**doc, "checkpoint": str(ckpt)}))


def test_results_page_from_eval_documents(doc, tmp_path):  # noqa: F811
    mr = _make_results()
    main = _checkpoint(tmp_path / "main.pt", 7)
    wiggle = _checkpoint(tmp_path / "wiggle.pt", 5, data="data/w", camera_poses="nominal", init_from="main.pt")

    _write(tmp_path / "one", doc, main, main)
    page = mr.render(mr.Args(out=tmp_path / "one", docs=tmp_path / "docs1", skip_eval=True)).read_text()
    assert f"Measured ordering by ADD(-S) AUC: {_ordering(doc)}" in page
    assert "ids 9, 19, ..., 29 (step 10)" in page
    assert page.count("| Found objects |") == 2  # under Table I and Table III
    assert "| uniformly random rotation |" in page and "--wigglecam-checkpoint" not in page
    assert "the checkpoint was trained with true poses only" in page
    assert (tmp_path / "docs1" / "results_fixcam_adds.png").is_file()

    _write(tmp_path / "two", doc, main, wiggle)
    page = mr.render(mr.Args(out=tmp_path / "two", docs=tmp_path / "docs2", skip_eval=True)).read_text()
    assert f"--checkpoint {main} --wigglecam-checkpoint {wiggle}" in page
    assert f"use `{wiggle}`" in page and "5 steps on `data/w` (1, 3 views, nominal camera poses given)" in page
    assert "mixes the moved cameras with the change of model" in page
    assert "the checkpoint was trained with true poses only" not in page
