"""The workbench on a BOP ``train_pbr`` fixture (mv6d generate --layout bop-pbr), in headless
Chromium: the dataset is read through the BOP reader, and the page shows its 25 views."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from layout_fixtures import model_subset
from test_workbench_browser import CHROMIUM_ARGS


@pytest.fixture(scope="module")
def pbr_app(tmp_path_factory, models, shipped_model, info):
    import viser

    from mv6d.data.bop_fixtures import generate_layout
    from workbench.app import Workbench
    from workbench.pipeline import ScenePipeline
    from workbench.sources import SceneSource

    root = tmp_path_factory.mktemp("pbr")
    # ids 1, 5, 6: the same in MV-YCB and YCB-V, so the shipped network knows them
    generate_layout("bop-pbr", [0], root / "data", models_dir=model_subset(root / "models", [1, 5, 6]), workers=1)
    source = SceneSource(root / "data")
    assert source.dataset is not None and source.dataset.layout == "bop-pbr" and source.frame_ids() == [0]
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, ScenePipeline(shipped_model, info), models, source, 0, views=(0, 1, 2))
    assert wb.wait_ready(90)
    for layer in ("/meshes/pred", "/meshes/gt"):  # software WebGL: see test_workbench_browser
        wb.controls.layer_boxes[layer].value = False
    yield f"http://127.0.0.1:{server.get_port()}", wb
    wb.close()
    server.stop()


def test_the_workbench_shows_a_bop_pbr_scene(pbr_app):
    from playwright.sync_api import sync_playwright

    url, wb = pbr_app
    executable = shutil.which("chromium")
    assert executable, "Debian chromium is needed (apt-get install chromium)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        page = browser.new_context(viewport={"width": 1000, "height": 700}).new_page()
        page.goto(url)
        page.wait_for_function("document.body.innerText.includes('Summary')", timeout=60000, polling=250)
        text = page.evaluate("document.body.innerText")
        assert "views [0, 1, 2]" in text
        assert wb.last.view_list == (0, 1, 2) and sorted(int(o) for o in wb.scene.obj_ids) == [1, 5, 6]
        # one toggle per view of the arrangement: its 25 cameras
        assert page.locator("input[type=checkbox]:not([id^='mantine'])").count() >= 25
        page.wait_for_timeout(2500)  # the viser scene fades in
        shot = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
        scene_area = shot[:, : int(shot.shape[1] * 0.6)]
        assert scene_area.std() > 10, "the 3D view looks blank"
        browser.close()
