"""End to end in headless Chromium (Debian's, driven by playwright; no browser download).

The app runs in this process on a free port with a small generated MovingCam scene and the
shipped checkpoint; the page must show the scene and react to a view toggle and to the
perturbation slider, and a screenshot must not be blank.
"""

from __future__ import annotations

import re
import shutil

import cv2
import numpy as np
import pytest

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
]  # fmt: skip


@pytest.fixture(scope="module")
def app_url(models, renderer, shipped_model, info):
    import viser

    from mv6d.data.synth.scene import synthesize_scene
    from workbench.app import Workbench
    from workbench.pipeline import ScenePipeline

    scene = synthesize_scene("movingcam", 1, models, renderer=renderer).to_record()
    pipeline = ScenePipeline(shipped_model, info)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, pipeline, models, lambda _: scene, [1], 1, views=(0, 1, 2))
    assert wb.wait_ready(60)
    # Software WebGL (SwiftShader) spends ~0.3 s a frame on the shaded meshes, which slows the
    # page's message handling ten-fold; the meshes are not what this test checks.
    for layer in ("/meshes/pred", "/meshes/gt"):
        wb.layer_boxes[layer].value = False
    yield f"http://127.0.0.1:{server.get_port()}", wb
    wb.close()
    server.stop()


@pytest.fixture(scope="module")
def page(app_url, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    executable = shutil.which("chromium")
    assert executable, "Debian chromium is needed (apt-get install chromium)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        context = browser.new_context(viewport={"width": 1000, "height": 700})
        pg = context.new_page()
        pg.goto(app_url[0])
        yield pg
        context.close()
        browser.close()


def _text(page) -> str:
    return page.evaluate("document.body.innerText")


def _metrics(page) -> str:
    """The metrics panel's text, from its first line to the timings."""
    text = _text(page)
    start = text.index("Scene 1")
    return text[start : text.index("Timings", start)]


def test_page_shows_scene_reacts_to_views_and_slider(page, app_url):
    _, wb = app_url
    page.wait_for_function("document.body.innerText.includes('Summary')", timeout=30000, polling=250)
    assert "views [0, 1, 2]" in _metrics(page)

    # Uncheck view 2. The app's checkboxes have uuid ids (viser's own settings use "mantine-*"
    # ids); the views' come first (views 0..3).
    before = _metrics(page)
    page.locator("input[type=checkbox]:not([id^='mantine'])").nth(2).dispatch_event("click")
    page.wait_for_function("document.body.innerText.includes('views [0, 1]')", timeout=30000, polling=250)
    assert wb.last.view_list == (0, 1)
    assert _metrics(page) != before

    # Drag the translation slider to its end (keyboard on the focused thumb: End = 50 mm).
    add_before = re.findall(r"\t(\d+\.\d|miss)\t", _metrics(page))
    slider = page.locator("[role=slider]:visible").first
    slider.focus()
    page.keyboard.press("End")
    page.wait_for_function("document.body.innerText.includes('Perturbation: 50 mm')", timeout=30000, polling=250)
    assert wb.last.perturbation.sigma_t_mm == 50.0
    add_after = re.findall(r"\t(\d+\.\d|miss)\t", _metrics(page))
    assert add_after and add_after != add_before  # the ADD column moved

    page.wait_for_timeout(2500)  # the viser scene fades in
    shot = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
    scene_area = shot[:, : int(shot.shape[1] * 0.6)]  # left of the control panel: the 3D view
    assert scene_area.std() > 10, "the 3D view looks blank"
    assert len(np.unique(scene_area.reshape(-1, 3), axis=0)) > 200


def test_a_second_tab_sees_and_drives_the_same_state(page, app_url):
    """Every tab shows the one shared state: a change made in a new tab shows in the first."""
    url, wb = app_url
    page.wait_for_function("document.body.innerText.includes('Summary')", timeout=30000, polling=250)
    other = page.context.new_page()
    try:
        other.goto(url)
        other.wait_for_function("document.body.innerText.includes('Summary')", timeout=30000, polling=250)
        views = list(wb.last.view_list)
        assert f"views {views}" in _metrics(other)  # the new tab opens on the current state
        toggled = sorted(set(views) ^ {2})
        other.locator("input[type=checkbox]:not([id^='mantine'])").nth(2).dispatch_event("click")
        page.wait_for_function(
            f"document.body.innerText.includes('views {toggled}')", timeout=30000, polling=250
        )
        assert list(wb.last.view_list) == toggled
    finally:
        other.close()
