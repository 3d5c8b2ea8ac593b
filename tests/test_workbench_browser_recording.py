"""``launch.py --recording DIR``: RealSense recordings of a rendered 3-camera scene (written with
pyrealsense2's software device, mv6d.live.recording) played back as live frames, in headless
Chromium."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from test_launch import _default_sigint, wait_until_ready
from test_workbench_browser import CHROMIUM_ARGS

REPO = Path(__file__).resolve().parents[1]
pytest.importorskip("pyrealsense2", reason="pyrealsense2 (the realsense extra) is not installed")


def test_a_recording_plays_in_the_browser(tmp_path, models, renderer):
    from playwright.sync_api import sync_playwright

    from mv6d.data.synth.scene import synthesize_scene
    from mv6d.live.recording import write_recording

    record = synthesize_scene("fixcam", 9, models, renderer=renderer).to_record()
    write_recording(tmp_path / "rec", [record] * 3, serials=["cam-a", "cam-b", "cam-c"])
    env = dict(os.environ, OMP_NUM_THREADS="1", MV6D_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "launch.py"), "--recording", str(tmp_path / "rec"), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=_default_sigint,
    )  # fmt: skip
    try:
        url = wait_until_ready(proc, 180)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
            page = browser.new_context(viewport={"width": 1000, "height": 700}).new_page()
            page.goto(url)
            page.wait_for_function("document.body.innerText.includes('Live frame')", timeout=90000, polling=250)
            text = page.evaluate("document.body.innerText")
            assert "views [0, 1, 2]" in text and "(no ground truth)" in text
            found = int(text.split("(no ground truth): ")[1].split()[0])
            assert re.search(r"objects found: \d{3}_[a-z_]+ \(\d+\)", text), text  # by name and obj_id
            page.wait_for_function("document.body.innerText.includes('cam-c')", timeout=30000, polling=250)
            text = page.evaluate("document.body.innerText")
            assert all(f"cam-{c}" in text for c in "abc"), text  # each camera's status line
            assert found >= 5, text  # the shipped network finds most of the 11 objects in the played frames
            page.wait_for_timeout(2500)  # the viser scene fades in
            shot = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
            assert shot[:, : int(shot.shape[1] * 0.6)].std() > 10, "the 3D view looks blank"
            browser.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=90)
        assert proc.returncode == 0 and "Traceback" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
