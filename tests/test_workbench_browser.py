"""End to end in headless Chromium (Debian's, driven by playwright; no browser download).

The app runs in this process on a free port with a small generated MovingCam scene and the
shipped checkpoint; the page must show the scene and react to a view toggle and to the
perturbation slider, and a screenshot must not be blank.
"""

from __future__ import annotations

import re
import shutil
import time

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
    from workbench.sources import SceneSource

    scene = synthesize_scene("movingcam", 1, models, renderer=renderer).to_record()
    pipeline = ScenePipeline(shipped_model, info)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wb = Workbench(server, pipeline, models, SceneSource.from_records({1: scene}), 1, views=(0, 1, 2))
    assert wb.wait_ready(60)
    # Software WebGL (SwiftShader) spends ~0.3 s a frame on the shaded meshes, which slows the
    # page's message handling ten-fold; the meshes are not what this test checks.
    for layer in ("/meshes/pred", "/meshes/gt"):
        wb.controls.layer_boxes[layer].value = False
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
    assert wb.last.settings.noise.sigma_t_m == pytest.approx(0.05)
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


def test_benchmark_probe_times_a_change_until_the_scene_is_drawn(page):
    """benchmarks/bench_workbench.py --browser's probe, on a tiny viser app whose slider answers
    after a known delay with a markdown line and a new point cloud: the time it reports covers
    the delay, the metrics text comes before the settled frame, and the bytes cover the cloud."""
    import importlib.util
    import sys
    import threading
    import time
    from pathlib import Path

    import viser

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_workbench.py"
    spec = importlib.util.spec_from_file_location("bench_workbench", path)
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench  # its dataclasses look their module up while being defined
    spec.loader.exec_module(bench)

    delay_s, n = 0.4, 20000
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    slider = server.gui.add_slider("sigma", 0.0, 10.0, 0.5, 0.0)
    text = server.gui.add_markdown("value none")
    rng = np.random.default_rng(0)
    cloud = server.scene.add_point_cloud(
        "/clouds/fused/points", rng.random((n, 3), dtype=np.float32), np.zeros((n, 3), np.uint8), point_size=0.01,
        precision="float32",
    )
    lock = threading.Lock()

    def answer(_event) -> None:
        with lock:
            time.sleep(delay_s)
            with server.atomic():
                cloud.points = rng.random((n, 3), dtype=np.float32)
            text.content = f"value {slider.value:g} end"

    slider.on_update(answer)
    tab = page.context.browser.new_page(viewport={"width": 640, "height": 480})  # the module's browser
    try:
        probe = bench.PageProbe(tab)
        tab.goto(f"http://127.0.0.1:{server.get_port()}")
        tab.wait_for_function("document.body.innerText.includes('value none')", timeout=30000, polling=100)
        tab.wait_for_function("() => !!(window.__viserMutable && window.__viserMutable.scene)", timeout=30000)

        def step() -> None:
            tab.locator("[role=slider]:visible").first.focus()
            tab.keyboard.press("ArrowRight")

        r = probe.measure("value 0.5 end", step, timeout_s=30)
        with pytest.raises(Exception, match="marker already shown"):  # a stale marker is refused
            tab.evaluate("m => window.__wbProbe.arm(m)", "value 0.5 end")
    finally:
        tab.close()
        server.stop()
    assert r["t0"] is not None and r["tMetrics"] is not None and r["tSettled"] is not None
    assert r["tMetrics"] - r["t0"] >= delay_s * 1000  # the server's delay is inside the time
    assert r["tSettled"] >= r["tMetrics"]  # the scene frame comes after the text
    assert r["fusedChanged"]  # the frame that settled drew the new cloud
    assert r["bytes"] >= n * 3 * 4  # the new positions (float32) came over the websocket


def _click_checkbox_labelled(page, label: str) -> None:
    """Click the app checkbox whose row reads ``label`` (viser gives its inputs uuid ids)."""
    found = page.evaluate(
        """(label) => {
            for (const box of document.querySelectorAll("input[type=checkbox]:not([id^='mantine'])")) {
                let row = box.parentElement;
                for (let i = 0; i < 6 && row; i++, row = row.parentElement) {
                    if (row.querySelectorAll("input[type=checkbox]").length > 1) break;
                    if (row.innerText.trim() === label) { box.click(); return true; }
                }
            }
            return false;
        }""",
        label,
    )
    assert found, f"no checkbox labelled {label!r} on the page"


def test_the_colour_check_checkbox_turns_the_check_and_its_cloud_off_and_on(page, app_url):
    _, wb = app_url
    page.wait_for_function("document.body.innerText.includes('Summary')", timeout=30000, polling=250)
    assert wb.last.settings.inference.colour_twins
    assert wb.last.sample.colour_points is not None  # the check reads the denser colour cloud
    _click_checkbox_labelled(page, "colour check")
    deadline = 60.0
    start = time.monotonic()
    while wb.last.settings.inference.colour_twins and time.monotonic() - start < deadline:
        page.wait_for_timeout(250)
    assert not wb.last.settings.inference.colour_twins
    assert wb.last.sample.colour_points is None  # no cloud drawn for a check that does not run
    _click_checkbox_labelled(page, "colour check")
    start = time.monotonic()
    while not wb.last.settings.inference.colour_twins and time.monotonic() - start < deadline:
        page.wait_for_timeout(250)
    assert wb.last.settings.inference.colour_twins and wb.last.sample.colour_points is not None
