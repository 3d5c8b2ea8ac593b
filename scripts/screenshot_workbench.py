"""Screenshots of the workbench in headless Chromium, for the README (docs/workbench*.png).

Starts ``python launch.py --scene SCENE`` on a free local port with the shipped checkpoint, waits
until the page shows the scene's metrics, gives the 3D view time to draw (software WebGL is
slow), and writes a PNG of the whole page. With ``--live``, the page plays a RealSense recording
instead (``launch.py --recording``): three cameras of a rendered FixCam scene written with
pyrealsense2's software device (``mv6d.live.recording.write_recording``), as a rig of real
cameras would give, with no ground truth:

    python scripts/screenshot_workbench.py [--scene 42] [--out docs/workbench.png]
    python scripts/screenshot_workbench.py --live --scene 9 --out docs/workbench_live.png

Needs Debian's chromium and playwright (both installed by ``make setup``).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

REPO = Path(__file__).resolve().parent.parent
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]


@dataclass
class Args:
    scene: int = 42
    """Scene id (launch.py's --scene)."""
    out: Path = Path("docs/workbench.png")
    """PNG to write."""
    width: int = 1500
    height: int = 1000
    """Browser viewport, pixels."""
    settle_s: float = 15.0
    """Seconds to let the 3D view draw after the metrics appear."""
    timeout_s: float = 300.0
    """Most seconds to wait for the server and for the scene (generating it the first time)."""
    live: bool = False
    """Show a 3-camera recording of FixCam scene SCENE played as live frames."""


def _write_demo_recording(scene_id: int, folder: Path) -> None:
    """Three cameras of a rendered FixCam scene, three frames, as a RealSense recording."""
    from mv6d.data.models import load_object_models
    from mv6d.data.synth.render import SceneRenderer
    from mv6d.data.synth.scene import synthesize_scene
    from mv6d.live.recording import write_recording

    renderer = SceneRenderer()
    try:
        record = synthesize_scene("fixcam", scene_id, load_object_models(), renderer=renderer).to_record()
    finally:
        renderer.close()
    write_recording(folder, [record] * 3, serials=["cam-a", "cam-b", "cam-c"])


def _wait_for_url(proc: subprocess.Popen, timeout_s: float) -> str:
    """The http://127.0.0.1:PORT address launch.py prints once the first run is drawn."""
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    for line in proc.stdout:
        print(line, end="", flush=True)
        match = re.search(r"workbench ready: (http://127\.0\.0\.1:\d+)", line)
        if match:
            return match.group(1)
        if time.monotonic() > deadline:
            break
    raise SystemExit(f"launch.py printed no http://127.0.0.1:PORT address within {timeout_s:.0f} s (exit {proc.poll()})")


def main(args: Args) -> None:
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("Debian chromium is needed (apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="mv6d-screenshot-") as tmp:
        if args.live:
            _write_demo_recording(args.scene, Path(tmp) / "rec")
            cmd = [sys.executable, "launch.py", "--recording", str(Path(tmp) / "rec"), "--port", "0"]
        else:
            cmd = [sys.executable, "launch.py", "--scene", str(args.scene), "--port", "0"]
        _screenshot(args, cmd, "Live frame" if args.live else "Summary", chromium)


def _screenshot(args: Args, cmd: list[str], ready_text: str, chromium: str) -> None:
    from playwright.sync_api import sync_playwright

    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    try:
        url = _wait_for_url(proc, args.timeout_s)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            page.goto(url)
            page.wait_for_function(
                f"document.body.innerText.includes('{ready_text}')", timeout=args.timeout_s * 1000, polling=500
            )
            page.wait_for_timeout(args.settle_s * 1000)
            # Chromium here has no GPU: close viser's "Software WebGL rendering detected" notice.
            for button in page.locator(".mantine-Notification-root button").all():
                button.click()
            page.wait_for_timeout(1000)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            browser.close()
        print(f"wrote {args.out}")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    main(tyro.cli(Args))
