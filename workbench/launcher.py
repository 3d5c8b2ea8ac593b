"""``python launch.py``: find or generate the scene, load the checkpoint, serve the workbench.

Without ``--data`` the scene comes from a cache folder (``$MV6D_CACHE``, else
``$XDG_CACHE_HOME/mv6d``, else ``~/.cache/mv6d``) holding one dataset per rig
(``mv-ycb-{rig}-{textures}``, the generator's default texture set); a scene missing there is generated once with the dataset generator (about
8 s on 2 CPU cores), also when the workbench navigates to it. With ``--data DIR`` only the
complete scenes of that dataset are used. In the app, "dataset / rig" switches between the three
cached rigs (or lists just the ``--data`` dataset).

Live frames: ``--watch DIR`` serves the scenes of a folder in the dataset's format and runs each
new complete scene written there (e.g. by ``mv6d generate --out DIR``) as it arrives;
``--live`` adds simulated moving cameras around the scene on screen (a new frame every
``--live-period`` seconds; the "live: moving cameras" checkbox pauses them).

User errors (bad scene id, missing data, an unreadable or corrupt scene, unreadable
checkpoint, bad views) print one line on stderr and exit with status 2; no traceback.
Exit statuses: 0 done (or the app stopped with Ctrl-C), 2 a user error, 130 Ctrl-C while
loading or generating.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from mv6d.assets import SHIPPED_CHECKPOINT
from workbench.sources import RIGS, SceneError, SceneSource

__all__ = [
    "CACHE_SCENE_COUNT",
    "DEFAULT_CHECKPOINT",
    "LaunchError",
    "LaunchOptions",
    "cache_dir",
    "dataset_sources",
    "main",
    "open_source",
    "parse_views",
    "serving_threads",
]

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
CACHE_SCENE_COUNT = 1000
"""Scene ids 0..999 can be generated into the cache (a bound that catches typos)."""
DESCRIPTION = "MV6D workbench: run MV6D on a scene in the browser (viser), or export a PNG offscreen."


class LaunchError(Exception):
    """A user error: printed as one line, exit status 2."""


@dataclass(frozen=True)
class LaunchOptions:
    """The command line of ``launch.py`` (``--help`` lists it)."""

    scene: Annotated[int | None, tyro.conf.arg(metavar="INT", help_behavior_hint="(default: 42; with --watch: the newest scene)")] = None
    """scene id"""
    data: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: the cache, generating the scene once)")] = None
    """dataset root: an MV-YCB root (mv6d generate) or a BOP root (train_pbr/, test/, ...)"""
    layout: Literal["mv-ycb", "bop-pbr", "bop-video", "bop-multisensor"] | None = None
    """layout of --data (default: recognised from its files)"""
    anchor_obj_id: Annotated[int | None, tyro.conf.arg(metavar="ID")] = None
    """bop-video scenes without world camera poses: obj_id of a static object whose frame is the world"""
    rig: Literal["fixcam", "wigglecam", "movingcam"] = "movingcam"
    """rig of the cached dataset"""
    checkpoint: Path = DEFAULT_CHECKPOINT
    """model checkpoint (.pt)"""
    views: Annotated[str | None, tyro.conf.arg(metavar="LIST", help_behavior_hint="(default: all)")] = None
    """chosen cameras, first = reference, e.g. 0,1,2"""
    camera_poses: Literal["true", "nominal"] = "true"
    """poses given to the model"""
    host: str = "127.0.0.1"
    """address to serve on"""
    port: int = 8080
    """port (0 = any free port)"""
    export: Annotated[Path | None, tyro.conf.arg(metavar="PNG", help_behavior_hint="")] = None
    """write the overlay PNG offscreen and exit"""
    export_grid: Annotated[Path | None, tyro.conf.arg(metavar="PNG", help_behavior_hint="")] = None
    """write a Fig. 4-style grid (GT, single-view, CosyPose-style, MV6D) and exit"""
    perturb_mm: float = 0.0
    """translation sigma of the given poses, mm"""
    perturb_deg: float = 0.0
    """rotation sigma of the given poses, degrees"""
    perturb_seed: int = 0
    """seed of the perturbation"""
    watch: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="")] = None
    """serve the scenes of DIR (dataset format) and run each new complete scene written there"""
    recording: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="")] = None
    """play the RealSense recordings of DIR (`mv6d record`, one file per camera, rig.json) as live frames"""
    calibration: Annotated[Path | None, tyro.conf.arg(metavar="FILE", help_behavior_hint="(default: DIR/rig.json)")] = None
    """camera poses of the recording's cameras (`mv6d calibrate`)"""
    real_time: bool = False
    """play a recording at its recorded pace (frames that the model cannot keep up with are skipped)"""
    realsense: bool = False
    """live frames from connected RealSense cameras (--serials, --calibration; `mv6d calibrate`)"""
    serials: tuple[str, ...] = ()
    """--realsense: the cameras by serial number (default: every connected one), the first the reference view"""
    live: bool = False
    """simulated live input: cameras slowly moving around the scene"""
    live_period: Annotated[float, tyro.conf.arg(metavar="S")] = 1.5
    """seconds between two simulated live frames"""


def parse_options(argv: Sequence[str] | None = None) -> LaunchOptions:
    """``argv`` (None: ``sys.argv[1:]``) -> options; a malformed flag exits with status 2 (tyro)."""
    return tyro.cli(
        LaunchOptions, prog="launch.py", description=DESCRIPTION, args=argv, config=(tyro.conf.FlagCreatePairsOff,)
    )


def cache_dir() -> Path:
    """The workbench's cache folder (not created)."""
    if os.environ.get("MV6D_CACHE"):
        return Path(os.environ["MV6D_CACHE"]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "mv6d"
    return Path.home() / ".cache" / "mv6d"


def cache_root(rig: str) -> Path:
    """The cache folder of ``rig``'s scenes, named by the texture set they are rendered with (the
    generator's default): a change of default never completes a folder of the other set."""
    from mv6d.data.models import DEFAULT_TEXTURES

    return cache_dir() / f"mv-ycb-{rig}-{DEFAULT_TEXTURES}"


def parse_views(text: str | None) -> tuple[int, ...] | None:
    """``"0,1,2"`` -> ``(0, 1, 2)``; None stays None (all views)."""
    if text is None:
        return None
    try:
        views = tuple(int(part) for part in text.split(",") if part.strip() != "")
    except ValueError:
        raise LaunchError(f"--views must be comma-separated camera indices like 0,1,2, got {text!r}") from None
    if not views or len(set(views)) != len(views) or min(views) < 0:
        raise LaunchError(f"--views must list distinct camera indices >= 0, got {text!r}")
    return views


def open_source(
    data: Path | None, rig: str, scene_id: int, layout: str | None = None, anchor_obj_id: int | None = None
) -> SceneSource:
    """The scene source of the command line; LaunchError for a bad folder or scene id.

    Without ``data``: the cache folder of ``rig`` (scene ids 0..``CACHE_SCENE_COUNT - 1``,
    generated on first use), named by the rig. With ``data``: the complete scenes there, named
    by the folder.
    """
    if scene_id < 0:
        raise LaunchError(f"--scene must be >= 0, got {scene_id}")
    if data is None:
        if scene_id >= CACHE_SCENE_COUNT:
            raise LaunchError(f"scene {scene_id} is out of range: scene ids are 0..{CACHE_SCENE_COUNT - 1}")
        return SceneSource.cache(cache_root(rig), rig, CACHE_SCENE_COUNT)
    if not data.is_dir():
        raise LaunchError(f"no dataset folder {data} (generate one with `mv6d generate --out {data}`, or omit --data)")
    try:
        source = SceneSource(data, name=data.name or str(data), layout=layout, anchor_obj_id=anchor_obj_id)
    except ValueError as exc:
        raise LaunchError(_one_line(exc)) from None
    if source.dataset is not None:
        print(f"{data}: {source.dataset.describe()}", flush=True)
    ids = source.frame_ids()
    if not ids:
        if source.dataset is None:
            _explain_broken_scene(data, scene_id)
        raise LaunchError(f"{data} holds no complete scene (expected {data}/train/000042/... as written by `mv6d generate`)")
    if scene_id not in ids:
        if source.dataset is None:
            _explain_broken_scene(data, scene_id)
        raise LaunchError(f"scene {scene_id} is not in {data}: it holds {len(ids)} scenes, ids {ids[0]}..{ids[-1]}")
    if source.rig is None:
        source.rig = rig  # a dataset that does not record its rig: lit like the command line's
    return source


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())


def _explain_broken_scene(data: Path, scene_id: int) -> None:
    """LaunchError naming the file and field when ``scene_id``'s folder exists but does not load."""
    from mv6d.data import format as fmt

    path = fmt.scene_dir(data, scene_id)
    if not path.is_dir():
        return
    try:
        fmt.load_scene(path, scene_id=scene_id)
    except (ValueError, OSError) as exc:
        raise LaunchError(f"scene {scene_id} is broken: {_one_line(exc)}") from None
    raise LaunchError(f"scene {scene_id} in {path} is incomplete (a file of scene_gt_info.json, mask/ or mask_visib/ is missing)")


def dataset_sources(
    data: Path | None, rig: str, scene_id: int, layout: str | None = None, anchor_obj_id: int | None = None
) -> dict[str, SceneSource]:
    """The sources of the app's dataset selector, by name, the one to start on first.

    Without ``data``: the cache folder of every rig (``rig`` first), each generating missing
    scenes on demand. With ``data``: just that dataset.
    """
    first = open_source(data, rig, scene_id, layout, anchor_obj_id)
    if data is not None:
        return {first.name: first}
    sources = {rig: first}
    for other in RIGS:
        if other != rig:
            sources[other] = open_source(None, other, scene_id)
    return sources


def load_checkpoint_or_fail(path: Path):
    """``(model, cfg)`` of a checkpoint; LaunchError with one line otherwise."""
    from mv6d.train.checkpoint import CheckpointError, load_model

    if not path.is_file():
        raise LaunchError(f"no checkpoint file {path}")
    try:
        return load_model(path)
    except (CheckpointError, ValueError, OSError, RuntimeError, EOFError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise LaunchError(f"bad checkpoint: {first.split('. ')[0]}") from None


def _models_for(checkpoint: Path, source: SceneSource | None):  # -> list[ObjectModel]
    """The object models of a dataset (its ``models/``, else the project's), checked against the
    object table the checkpoint was trained with; LaunchError with one line otherwise."""
    from mv6d.data.models import dataset_models_dir, load_object_models
    from mv6d.data.objects import check_object_table
    from mv6d.train.checkpoint import stored_object_table

    if source is None or source.root is None:
        models_dir = None
    elif source.dataset is not None:
        models_dir = source.dataset.models_dir
    else:
        models_dir = dataset_models_dir(source.root)
    try:
        models = load_object_models(models_dir)
        check_object_table(stored_object_table(checkpoint), models, f"checkpoint {checkpoint}")
    except ValueError as exc:
        raise LaunchError(_one_line(exc)) from None
    return models


def _load(source: SceneSource, scene_id: int):  # -> SceneRecord
    """The scene; LaunchError (one line naming the file and field) when it is missing or corrupt."""
    try:
        return source.load(scene_id)
    except SceneError as exc:
        raise LaunchError(_one_line(exc)) from None
    except (ValueError, OSError) as exc:  # mv6d.data.format names the file and the field
        raise LaunchError(f"scene {scene_id} is broken: {_one_line(exc)}") from None


def _check_objects(scene, source: SceneSource, known: Iterable[int]) -> None:
    """LaunchError naming ``scene_gt.json`` when the scene holds an object outside ``known``
    (the obj_ids of the model's object tables)."""
    from mv6d.data import format as fmt

    ids = sorted(int(o) for o in known)
    unknown = sorted({int(o) for o in scene.obj_ids} - set(ids))
    if unknown:
        root = getattr(source, "root", None)
        dataset = getattr(source, "dataset", None)
        if dataset is not None:
            where = dataset.where(scene.scene_id)
        else:
            where = fmt.scene_dir(root, scene.scene_id) / "scene_gt.json" if root is not None else f"scene {scene.scene_id}"
        raise LaunchError(f"{where}: obj_id {unknown[0]} is not one of the model's objects {ids}")


def serving_threads() -> int:
    """Torch threads while the app serves: one core fewer than the machine has (at least one),
    unless ``OMP_NUM_THREADS`` says otherwise. A browser on the same machine renders the scene in
    software WebGL while the model runs, and with every core given to torch the page's frames
    wait for the model's threads. Returns the count."""
    import torch

    if not os.environ.get("OMP_NUM_THREADS"):
        torch.set_num_threads(max(1, min(torch.get_num_threads(), (os.cpu_count() or 1) - 1)))
    return torch.get_num_threads()


def _serve(options: LaunchOptions, make_workbench, noise) -> int:
    """Serve the workbench until Ctrl-C; prints the URL once the first run is drawn.

    ``make_workbench(server) -> Workbench`` builds the app (and its feeds) on the server.
    """
    import viser

    from workbench.actions import MAX_SEED, MAX_SIGMA_ROT_RAD, MAX_SIGMA_T_M

    for flag, value, most in (
        ("--perturb-mm", options.perturb_mm, MAX_SIGMA_T_M * 1000),
        ("--perturb-deg", options.perturb_deg, math.degrees(MAX_SIGMA_ROT_RAD)),
        ("--perturb-seed", options.perturb_seed, MAX_SEED),
    ):
        if value > most * (1 + 1e-9):
            raise LaunchError(f"{flag} must be at most {most:g} in the app (its control's range), got {value}")
    serving_threads()
    try:
        server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
    except OSError as exc:
        raise LaunchError(f"cannot serve on {options.host}:{options.port}: {exc.strerror or exc}") from None
    try:
        wb = make_workbench(server)
    except BaseException:
        server.stop()
        raise
    if noise.active:
        wb.set_perturbation(noise)
    if not wb.wait_ready(300):
        wb.close()
        server.stop()
        raise LaunchError("the first run did not finish in 300 s")
    if wb.last is None:
        wb.close()
        server.stop()
        raise LaunchError("the first run failed (see the log above)")
    host = "127.0.0.1" if options.host in ("0.0.0.0", "") else options.host
    port = server.get_port()
    # viser moves on to the next free port when the one asked for is busy: say so where the URL is.
    moved = f" (port {options.port} was busy)" if options.port not in (0, port) else ""
    try:  # from the print on: a Ctrl-C right after the URL appears must still end cleanly
        print(f"MV6D workbench ready: http://{host}:{port}{moved}", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        wb.close()
        server.stop()
    return 0


def _live_source_maker(sources: dict[str, SceneSource], models, first_looks=None):
    """``(scene, dataset name) -> SimulatedLiveSource`` lit like the scene's dataset and its
    objects rendered with the models (textures) the dataset was rendered with;
    ``first_looks`` are those of the first dataset where already loaded."""
    from mv6d.data.generate import dataset_models_dir
    from mv6d.data.models import load_object_models
    from workbench.sources import SimulatedLiveSource, dataset_environment

    loaded: dict[Path, list] = {}
    first = next(iter(sources.values()), None)
    if first_looks is not None and first is not None and first.root is not None:
        folder = dataset_models_dir(first.root)
        if folder is not None:
            loaded[folder] = first_looks

    def make(scene, dataset: str):
        source = sources.get(dataset)
        rig = source.rig if source is not None else None
        environment = dataset_environment(rig, scene.scene_id) if rig in RIGS else None
        folder = dataset_models_dir(source.root) if source is not None and source.root is not None else None
        if folder is not None and folder not in loaded:
            loaded[folder] = load_object_models(folder)
        return SimulatedLiveSource(scene, loaded.get(folder, models), environment=environment)

    return make


def _serve_dataset(
    options: LaunchOptions, scene_id: int, sources: dict[str, SceneSource], pipeline, models, views, noise, looks=None
) -> int:
    """Serve the scenes of ``sources`` (first = the one started on), optionally with live cameras
    (``looks``: the models the first dataset was rendered with, where loaded)."""
    from workbench.app import Workbench
    from workbench.panels import default_panels

    def make(server):
        panels = default_panels(sources, pipeline.model, pipeline.info, options.checkpoint, cache_dir(), options.camera_poses)
        wb = Workbench(server, pipeline, models, list(sources.values()), scene_id, views=views, extra_panels=panels)
        if options.live:
            from workbench.live import LiveFeed

            LiveFeed(wb, _live_source_maker(sources, models, looks), period_s=options.live_period)
        return wb

    return _serve(options, make, noise)


def _serve_watch(options: LaunchOptions, pipeline, models, views, noise) -> int:
    """Serve a watched folder: its scenes, and each new one as it arrives."""
    from workbench.sources import FolderSource

    root: Path = options.watch
    if root.exists() and not root.is_dir():
        raise LaunchError(f"--watch {root} is not a folder")
    root.mkdir(parents=True, exist_ok=True)
    source = FolderSource(root, poll_s=0.25, name=f"watched {root.name}")
    hint = f"(e.g. `mv6d generate --out {root}`)"
    return _serve_feed(options, source, root, hint, pipeline, models, views, noise)


def _serve_recording(options: LaunchOptions, pipeline, models, views, noise) -> int:
    """Serve a folder of RealSense recordings (``mv6d record``) as live frames."""
    from mv6d.live.realsense import RealSenseUnavailable
    from mv6d.live.recording import RecordingSource

    root: Path = options.recording
    if not root.is_dir():
        raise LaunchError(f"--recording {root} is not a folder (write one with `mv6d record`)")
    try:
        source = RecordingSource(root, calibration=options.calibration, real_time=options.real_time)
    except (RealSenseUnavailable, ValueError, OSError, RuntimeError) as exc:
        raise LaunchError(f"--recording {root}: {_one_line(exc)}") from None
    return _serve_feed(options, source, root, "(the recording has no frames yet)", pipeline, models, views, noise)


def _serve_realsense(options: LaunchOptions, pipeline, models, views, noise) -> int:
    """Serve live frames of connected RealSense cameras with their calibrated poses."""
    from mv6d.live.realsense import RealSenseSource, RealSenseUnavailable, connected_serials

    if options.calibration is None:
        raise LaunchError("--realsense needs --calibration rig.json (the cameras' poses: `mv6d calibrate`)")
    try:
        serials = list(options.serials) or connected_serials()
        if not serials:
            raise LaunchError("--realsense: no RealSense camera is connected (check the USB 3 cables, or rs-enumerate-devices)")
        source = RealSenseSource(serials, options.calibration)
    except (RealSenseUnavailable, ValueError, OSError, RuntimeError) as exc:
        raise LaunchError(f"--realsense: {_one_line(exc)}") from None
    return _serve_feed(options, source, Path(f"realsense-{'-'.join(serials)}"), "(waiting for the cameras)",
                       pipeline, models, views, noise)  # fmt: skip


def _serve_feed(options: LaunchOptions, source, root: Path, hint: str, pipeline, models, views, noise) -> int:
    """Serve a growing frame source (a watched folder, a recording): its frames, and each new
    one as it arrives; the source is closed when the app stops."""
    try:
        ids = source.frame_ids()
        if options.scene is not None and options.scene not in ids:
            where = f"it holds scene ids {ids[0]}..{ids[-1]}" if ids else "it holds no complete scene yet"
            raise LaunchError(f"scene {options.scene} is not in {root}: {where}")
        first = options.scene if options.scene is not None else (ids[-1] if ids else None)
        if first is None:
            print(f"waiting for the first complete scene in {root} {hint} ...", file=sys.stderr, flush=True)
            while first is None:
                first = source.wait_new(1.0)
        scene = source.load(first)
    except (ValueError, OSError) as exc:
        source.close()
        raise LaunchError(f"scene {first} of {root} is broken: {_one_line(exc)}") from None
    except KeyboardInterrupt:
        source.close()
        return 0
    except BaseException:
        source.close()
        raise
    if views is not None and max(views) >= scene.num_views:
        source.close()
        raise LaunchError(f"--views {options.views}: scene {first} has cameras 0..{scene.num_views - 1}")

    from workbench.app import Workbench
    from workbench.live import FolderFeed
    from workbench.panels import analyses_panel, export_panel

    out_dir = cache_dir()

    def make(server):
        panels = [analyses_panel(out_dir / "eval" / f"{root.name}_test.json", None), export_panel(out_dir / "exports")]
        wb = Workbench(server, pipeline, models, source, first, views=views, extra_panels=panels)
        FolderFeed(wb, source)
        return wb

    try:
        return _serve(options, make, noise)
    finally:
        source.close()


def _run(options: LaunchOptions) -> int:
    # Every check that needs no heavy import comes first: a typo fails in a fraction of a second.
    views = parse_views(options.views)
    for flag, value in (("--perturb-mm", options.perturb_mm), ("--perturb-deg", options.perturb_deg)):
        if not (math.isfinite(value) and value >= 0):
            raise LaunchError(f"{flag} must be a finite number >= 0, got {value}")
    if options.perturb_seed < 0:
        raise LaunchError(f"--perturb-seed must be >= 0, got {options.perturb_seed}")
    if not (math.isfinite(options.live_period) and options.live_period > 0):
        raise LaunchError(f"--live-period must be a finite number of seconds > 0, got {options.live_period}")
    exporting = options.export is not None or options.export_grid is not None
    if options.watch is not None and (options.data is not None or options.live or exporting):
        raise LaunchError("--watch serves a folder in the browser: it cannot be combined with --data, --live or --export")
    if options.recording is not None and (options.watch is not None or options.data is not None or options.live or exporting):
        raise LaunchError("--recording plays frames in the browser: it cannot be combined with --watch, --data, --live or --export")
    if options.realsense and (options.recording is not None or options.watch is not None or options.data is not None
                              or options.live or exporting):  # fmt: skip
        raise LaunchError("--realsense serves live cameras in the browser: it cannot be combined with --recording, --watch, --data, --live or --export")
    if options.live and exporting:
        raise LaunchError("--live is for the browser app: it cannot be combined with --export or --export-grid")
    from mv6d.data.camera_noise import CameraPoseNoise

    noise = CameraPoseNoise(options.perturb_mm / 1000.0, math.radians(options.perturb_deg), options.perturb_seed)
    if options.watch is not None or options.recording is not None or options.realsense:
        if options.scene is not None and options.scene < 0:
            raise LaunchError(f"--scene must be >= 0, got {options.scene}")
        model, _cfg = load_checkpoint_or_fail(options.checkpoint)
        from mv6d.data.objects import model_info
        from workbench.pipeline import ScenePipeline

        from mv6d.data.models import DEFAULT_TEXTURES, TEXTURE_SETS, load_object_models

        models = _models_for(options.checkpoint, None)
        # Live frames show the objects themselves: the colours of the default texture set (the
        # scanned YCB textures), which the simulated live cameras render too.
        looks = load_object_models(TEXTURE_SETS[DEFAULT_TEXTURES])
        pipeline = ScenePipeline(model, model_info(models, looks=looks), camera_poses=options.camera_poses)
        serve = _serve_watch if options.watch is not None else _serve_recording if options.recording is not None else _serve_realsense
        return serve(options, pipeline, models, views, noise)
    scene_id = 42 if options.scene is None else options.scene
    sources = dataset_sources(options.data, options.rig, scene_id, options.layout, options.anchor_obj_id)
    model, _cfg = load_checkpoint_or_fail(options.checkpoint)
    scene = _load(next(iter(sources.values())), scene_id)
    if views is not None and max(views) >= scene.num_views:
        raise LaunchError(f"--views {options.views}: scene {scene_id} has cameras 0..{scene.num_views - 1}")

    import torch

    from mv6d.data.objects import model_info
    from workbench.pipeline import ScenePipeline

    from mv6d.data.generate import dataset_looks

    first = next(iter(sources.values()))
    models = _models_for(options.checkpoint, first if options.data is not None else None)
    # The colours the scenes show: those of the models they were rendered with.
    looks = dataset_looks(first.root) if first.root is not None else None
    info = model_info(models, looks=looks)
    _check_objects(scene, next(iter(sources.values())), set(info.keypoints) & set(_cfg.classes))
    pipeline = ScenePipeline(model, info, camera_poses=options.camera_poses)
    chosen = views or tuple(range(scene.num_views))
    if exporting:
        pipeline.set_scene(scene)
        if options.export is not None:
            from workbench.export import export_overlay_png

            result = pipeline.run(chosen, noise)
            print(f"wrote {export_overlay_png(options.export, result, models)}")
        if options.export_grid is not None:
            from workbench.export import export_grid_for_scene

            with torch.no_grad():
                out = export_grid_for_scene(options.export_grid, model, scene, chosen, info, models, pipeline.settings(noise))
            print(f"wrote {out}")
        return 0
    return _serve_dataset(options, scene_id, sources, pipeline, models, views, noise, looks)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns the exit status."""
    options = parse_options(argv)
    try:
        return _run(options)
    except LaunchError as exc:
        print(f"launch.py: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C while loading or generating: no traceback
        return 130
