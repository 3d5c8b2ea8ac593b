"""launch.py: user errors exit 2 with one line; the cache folder; offscreen export end to end."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from workbench.launcher import LaunchError, cache_dir, parse_views

REPO = Path(__file__).resolve().parents[1]


def _launch(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    full_env = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    return subprocess.run(
        [sys.executable, str(REPO / "launch.py"), *args], capture_output=True, text=True, timeout=timeout, env=full_env
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scene", "-3"], "--scene must be >= 0, got -3"),
        (["--scene", "100000"], "scene 100000 is out of range"),
        (["--data", "/nonexistent/mv6d-data"], "no dataset folder /nonexistent/mv6d-data"),
        (["--views", "0,x"], "--views must be comma-separated camera indices"),
        (["--perturb-mm", "-5"], "--perturb-mm must be a finite number >= 0"),
        (["--recording", "/nonexistent/rec"], "--recording /nonexistent/rec is not a folder"),
        (["--realsense"], "--realsense needs --calibration rig.json"),
        (["--realsense", "--data", "/tmp"], "--realsense serves live cameras in the browser: it cannot be combined"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, args, message):
    out = _launch(*args, "--port", "0", env={"MV6D_CACHE": str(tmp_path)})
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert "Traceback" not in out.stderr


def test_bad_checkpoint_and_empty_dataset(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    (tmp_path / "empty").mkdir()
    out = _launch("--checkpoint", str(bad), env={"MV6D_CACHE": str(tmp_path)})
    assert out.returncode == 2 and "bad checkpoint" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    out = _launch("--data", str(tmp_path / "empty"))
    assert out.returncode == 2 and "is not a dataset root: no split.json" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_cache_dir_precedence(monkeypatch, tmp_path):
    monkeypatch.setenv("MV6D_CACHE", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert cache_dir() == tmp_path / "a"
    monkeypatch.delenv("MV6D_CACHE")
    assert cache_dir() == tmp_path / "x" / "mv6d"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "mv6d"


def test_parse_views():
    assert parse_views("2,0,1") == (2, 0, 1)
    assert parse_views(None) is None
    for bad in ("", "1,1", "-1", "a"):
        with pytest.raises(LaunchError, match="--views"):
            parse_views(bad)


def test_export_generates_the_scene_once_and_draws_the_objects(tmp_path):
    png = tmp_path / "out.png"
    env = {"MV6D_CACHE": str(tmp_path / "cache")}
    out = _launch("--scene", "2", "--views", "1,0", "--export", str(png), env=env, timeout=240)
    assert out.returncode == 0, out.stderr
    assert "generating scene 2" in out.stderr and png.is_file()
    from mv6d.data.models import DEFAULT_TEXTURES

    scene_root = tmp_path / "cache" / f"mv-ycb-movingcam-{DEFAULT_TEXTURES}"
    from mv6d.data.format import load_scene, scene_dir
    from mv6d.viz.overlay import LEGEND_WIDTH_PX, title_band_height

    scene = load_scene(scene_dir(scene_root, 2), scene_id=2, views=[1])
    image = cv2.imread(str(png), cv2.IMREAD_COLOR)[:, :, ::-1].astype(int)
    H, W = scene.rgb.shape[1:3]
    top = title_band_height(2)  # export_overlay_png writes a two-line title over [view | legend]
    assert image.shape[0] >= top + H and image.shape[1] == W + LEGEND_WIDTH_PX
    # The meshes are drawn where the objects are: the overlay differs from the raw RGB of the
    # reference view (view 1) far more on the objects' visible masks than off them.
    changed = np.abs(image[top : top + H, :W] - scene.rgb[0].astype(int)).sum(axis=2) > 30
    on_objects = scene.masks_visib[0].any(axis=0)
    inside, outside = changed[on_objects].mean(), changed[~on_objects].mean()
    assert inside > 0.2 and inside > 3 * outside, (inside, outside)
    # Labels: the title band and the legend carry text (light pixels on the dark background).
    for name, panel in (("title", image[:top]), ("legend", image[top:, W:])):
        assert ((panel.min(axis=2) > 200).mean()) > 0.002, name
    # A second start finds the scene in the cache (it fails later, on purpose, on a bad view).
    again = _launch("--scene", "2", "--views", "0,9", "--export", str(png), env=env, timeout=240)
    assert again.returncode == 2 and "generating" not in again.stderr
    assert "--views 0,9: scene 2 has cameras 0..3" in again.stderr


def test_dataset_sources_list_the_rigs_or_the_given_dataset(tmp_path, monkeypatch):
    import json

    from workbench.launcher import dataset_sources
    from workbench.sources import RIGS, SceneError

    monkeypatch.setenv("MV6D_CACHE", str(tmp_path / "cache"))
    stores = dataset_sources(None, "wigglecam", 42)
    assert list(stores) == ["wigglecam", "fixcam", "movingcam"] and set(stores) == set(RIGS)
    from mv6d.data.models import DEFAULT_TEXTURES

    for rig, store in stores.items():
        assert store.root == tmp_path / "cache" / f"mv-ycb-{rig}-{DEFAULT_TEXTURES}" and store.rig == rig and store.name == rig
        assert store.generate_missing and 42 in store.frame_ids()
    assert not (tmp_path / "cache").exists()  # nothing generated or created until a scene is asked for

    from mv6d.data.format import scene_dir

    data = tmp_path / "mine"
    folder = scene_dir(data, 9)
    folder.mkdir(parents=True)
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        (folder / name).write_text("{}")  # no image announced: a complete (empty) scene on paper
    (data / "dataset_info.json").write_text(json.dumps({"rig": "fixcam"}))
    stores = dataset_sources(data, "movingcam", 9)
    assert list(stores) == ["mine"] and stores["mine"].frame_ids() == [9]
    assert stores["mine"].rig == "fixcam" and not stores["mine"].generate_missing
    with pytest.raises(LaunchError, match="scene 3 is not in"):
        dataset_sources(data, "movingcam", 3)

    # a cache of another rig config (an older version's WiggleCam offsets): one clear line, nothing written
    stale = dataset_sources(None, "wigglecam", 42)["wigglecam"]
    stale.root.mkdir(parents=True)
    (stale.root / "dataset_info.json").write_text(json.dumps({"rig": "wigglecam", "rig_config": {"sigma_offset_m": 0.03}}))
    with pytest.raises(SceneError, match=r"could not generate scene 42: .*another rig config.*\(or delete that folder\)"):
        stale.load(42)
    assert not scene_dir(stale.root, 42).exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--watch", "/tmp/x", "--data", "/tmp/y"], "--watch serves a folder in the browser: it cannot be combined"),
        (["--watch", "/tmp/x", "--live"], "--watch serves a folder in the browser: it cannot be combined"),
        (["--live", "--export", "/tmp/o.png"], "--live is for the browser app"),
        (["--live-period", "0"], "--live-period must be a finite number of seconds > 0"),
    ],
)
def test_live_flag_errors_are_one_line_and_exit_2(tmp_path, args, message):
    out = _launch(*args, "--port", "0", env={"MV6D_CACHE": str(tmp_path)})
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr


def _default_sigint() -> None:
    """In a child before exec: SIGINT with its default disposition and not blocked."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def wait_until_ready(proc: subprocess.Popen, timeout_s: float) -> str:
    """The URL a ``launch.py`` subprocess prints once it serves (its stderr where it ended first)."""
    deadline = time.monotonic() + timeout_s
    line = ""
    while time.monotonic() < deadline and "ready" not in line:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
    assert "MV6D workbench ready: http://127.0.0.1:" in line, proc.stderr.read() if proc.poll() is not None else line
    return line.split("ready: ")[1].split()[0]


def test_watch_serves_each_new_scene_of_a_folder(tmp_path, models, renderer):
    import signal

    from mv6d.data.format import save_scene, scene_dir
    from mv6d.data.synth.scene import synthesize_scene

    watch = tmp_path / "watch"
    env = dict(os.environ, OMP_NUM_THREADS="1", MV6D_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "launch.py"), "--watch", str(watch), "--port", "0", "--views", "0,1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        # An ignored or blocked SIGINT is inherited across exec; in the full suite the xdist worker
        # had SIGINT masked by then and the child never saw the Ctrl-C: reset both in the child.
        preexec_fn=_default_sigint,
    )  # fmt: skip
    try:
        record = synthesize_scene("fixcam", 9, models, renderer=renderer).to_record()
        waiting = ""
        while "waiting for the first complete scene" not in waiting:  # the folder is watched now
            waiting = proc.stderr.readline()
            assert waiting or proc.poll() is None, "launch.py ended before watching"
        assert str(watch) in waiting
        staging = watch / ".tmp" / "000009-test"
        save_scene(staging, record)  # the generator's way: a hidden folder, then one rename
        scene_dir(watch, 9).parent.mkdir(parents=True, exist_ok=True)
        os.rename(staging, scene_dir(watch, 9))
        wait_until_ready(proc, 120)
        proc.send_signal(signal.SIGINT)
        # communicate() drains both pipes while waiting: a full pipe must not block the exit.
        _, err = proc.communicate(timeout=90)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
