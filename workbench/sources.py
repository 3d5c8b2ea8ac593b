"""Frame sources of the workbench: dataset scenes, a watched folder, and simulated live cameras.

A *frame* is one multi-view frame set, a :class:`mv6d.data.format.SceneRecord`. Every source
has the same small interface (:class:`FrameSource`), so the app runs the same pipeline and draws
the same layers whatever the frames come from:

- :class:`SceneSource`: a set of scenes by id: a dataset written by ``mv6d generate``, the
  cache that generates a missing scene on first use, or scenes in memory.
- :class:`FolderSource`: a folder in the dataset's format that another process writes into;
  each scene that becomes complete is announced once by ``wait_new``, in arrival order.
- :class:`SimulatedLiveSource`: one scene (its objects stay where they are) rendered from
  cameras that slowly swing around the scene; each ``wait_new`` renders the next time step.

Frame ids are scene ids for :class:`SceneSource` and :class:`FolderSource`, and time steps for the
simulated source.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from mv6d.data import format as fmt
from mv6d.data.format import SceneRecord

__all__ = [
    "RIGS",
    "FolderSource",
    "FrameSource",
    "SimulatedLiveSource",
    "SceneError",
    "SceneSource",
    "SourceError",
    "dataset_environment",
]

log = logging.getLogger(__name__)


@runtime_checkable
class FrameSource(Protocol):
    """Where the workbench's frames come from (see the module docstring)."""

    name: str

    def frame_ids(self) -> list[int]:
        """Ids of the frames known now, ascending."""
        ...

    def load(self, frame_id: int) -> SceneRecord:
        """The frame with this id (ValueError for an unknown id)."""
        ...

    def wait_new(self, timeout_s: float) -> int | None:
        """Block until a frame arrives and return its id; None after ``timeout_s`` seconds."""
        ...

    def close(self) -> None:
        """Stop background work; idempotent. ``wait_new`` returns None afterwards."""
        ...


def _check_timeout(timeout_s: float) -> float:
    value = float(timeout_s)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"timeout_s must be a finite number >= 0 seconds, got {timeout_s!r}")
    return value


def _check_root(root: Path | str, name: str = "root") -> Path:
    path = Path(root)
    if not path.is_dir():
        raise ValueError(f"{name} must be an existing directory, got {str(path)!r}")
    return path


def _scene_folders(root: Path) -> dict[int, Path]:
    """Scene folders (all-digit names) directly in ``root`` or in its non-hidden subfolders.

    The generator writes each scene under ``root/.tmp/`` first, so hidden folders are skipped;
    when one id appears twice, the first path in sorted order wins.
    """
    found: dict[int, Path] = {}
    try:
        children = sorted(root.iterdir())
    except OSError:
        return found
    for child in children:
        if child.name.startswith(".") or not child.is_dir():
            continue
        if child.name.isdigit():
            found.setdefault(int(child.name), child)
            continue
        try:
            grandchildren = sorted(child.iterdir())
        except OSError:
            continue
        for scene in grandchildren:
            if scene.name.isdigit() and scene.is_dir():
                found.setdefault(int(scene.name), scene)
    return found


class _RecordCache:
    """A small thread-safe LRU of loaded scene records (each is tens of MB)."""

    def __init__(self, size: int) -> None:
        if not (isinstance(size, int) and size >= 0):
            raise ValueError(f"cache_size must be an int >= 0, got {size!r}")
        self._size = size
        self._items: OrderedDict[int, SceneRecord] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: int) -> SceneRecord | None:
        with self._lock:
            record = self._items.get(key)
            if record is not None:
                self._items.move_to_end(key)
            return record

    def put(self, key: int, record: SceneRecord) -> None:
        if self._size == 0:
            return
        with self._lock:
            self._items[key] = record
            self._items.move_to_end(key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


# -- a set of scenes ----------------------------------------------------------------------------

RIGS: tuple[str, ...] = ("fixcam", "wigglecam", "movingcam")
"""Rigs of the dataset generator (``mv6d.data.synth.rigs``)."""


class SceneError(ValueError):
    """A scene a :class:`SceneSource` cannot give: not one of its ids, incomplete, or not generated."""


def _dataset_rig(root: Path) -> str | None:
    """The rig recorded in a dataset's ``dataset_info.json`` (None when unknown)."""
    import json

    try:
        rig = json.loads((root / "dataset_info.json").read_text()).get("rig")
    except (OSError, ValueError, AttributeError):
        return None
    return rig if rig in RIGS else None


class SceneSource:
    """A set of scenes by id: a dataset folder, the cache that generates missing scenes, or records.

    - ``SceneSource(root)``: the complete scenes of a dataset written by ``mv6d generate``
      (scanned once; a static set of frames).
    - ``SceneSource.cache(root, rig, count)``: scene ids ``0..count-1`` of a cache folder; a scene
      missing there is generated into it (``mv6d.data.generate``) the first time it is loaded.
    - ``SceneSource.from_records(records)``: scenes already in memory (``load`` returns them as
      they are).

    It is a :class:`FrameSource` whose frame ids are scene ids and that never grows.
    Thread-safe: a scene is generated once even when two threads ask for it.
    """

    def __init__(
        self,
        root: Path | str,
        split: str | None = None,
        name: str | None = None,
        layout: str | None = None,
        anchor_obj_id: int | None = None,
    ) -> None:
        """Index the dataset at ``root``.

        Args:
            root: dataset root of any layout (``mv6d.data.layouts``): an MV-YCB root
                (``camera.json``, ``train/``, ``test/``; see ``mv6d.data.format``) or a BOP root.
            split: "train" or "test" to list only that split's scenes; None: both.
            name: shown by the app's dataset selector; default "dataset ROOT_NAME (split)".
            layout: the layout of ``root``; None recognises it.
            anchor_obj_id: for ``bop-video`` scenes without world camera poses, a static object
                whose frame is the world.

        Raises:
            ValueError: ``root`` is not a directory, ``split`` is not one of the splits, or the
                folder holds no dataset of the layout.
        """
        from mv6d.data.layouts import MvYcbLayout, open_dataset

        root = _check_root(root)
        if split not in (None, "train", "test"):
            raise ValueError(f"split must be None, 'train' or 'test', got {split!r}")
        default = f"dataset {root.name}" + (f" ({split})" if split else "")
        dataset = open_dataset(root, layout, anchor_obj_id=anchor_obj_id)
        self._setup(default if name is None else str(name), root, _dataset_rig(root), split, False)
        # an MV-YCB root lists its complete scenes (it may be half generated); others their index
        self.dataset = None if isinstance(dataset, MvYcbLayout) else dataset
        """The opened BOP dataset (None for an MV-YCB root, read with ``mv6d.data.format``)."""
        if self.dataset is None:
            self._ids = self._scan()
        else:
            self._ids = self.dataset.scene_ids(split or "all")  # type: ignore[arg-type]

    def _setup(self, name: str, root: Path | None, rig: str | None, split: str | None, generate: bool) -> None:
        self.name = name
        self.root = root
        """Its folder (None for records in memory)."""
        self.rig = rig
        """The generator rig of its scenes (None when unknown)."""
        self.split = split
        self.generate_missing = generate
        """True for the cache: a scene missing on disk is generated when loaded."""
        self.generated: list[int] = []
        """Scenes this source generated, in order."""
        self.dataset = None
        self._records: dict[int, SceneRecord] | None = None
        self._generate_lock = threading.Lock()
        self._closed = threading.Event()

    @classmethod
    def cache(cls, root: Path | str, rig: str, count: int, name: str | None = None) -> SceneSource:
        """Scene ids ``0..count-1`` of the ``rig`` dataset in the cache folder ``root``.

        Nothing is created until a missing scene is loaded (then it is generated into ``root``,
        about 8 s a scene on 2 CPU cores).

        Args:
            root: the cache folder of this rig (need not exist).
            rig: one of :data:`RIGS`.
            count: how many scene ids it offers (>= 1).
            name: shown by the app's dataset selector; default the rig.
        """
        if rig not in RIGS:
            raise ValueError(f"rig must be one of {RIGS}, got {rig!r}")
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ValueError(f"count must be an int >= 1, got {count!r}")
        source = cls.__new__(cls)
        source._setup(rig if name is None else str(name), Path(root), rig, None, True)
        source._ids = list(range(count))
        return source

    @classmethod
    def from_records(cls, records: Mapping[int, SceneRecord], name: str = "scenes") -> SceneSource:
        """Scenes in memory, by scene id (at least one)."""
        if not records:
            raise ValueError("records must hold at least one scene")
        for scene_id, record in records.items():
            if not isinstance(record, SceneRecord):
                raise ValueError(f"records[{scene_id}] must be a SceneRecord, got {type(record).__name__}")
        source = cls.__new__(cls)
        source._setup(str(name), None, None, None, False)
        source._records = {int(k): v for k, v in records.items()}
        source._ids = sorted(source._records)
        return source

    def _scan(self) -> list[int]:
        assert self.root is not None
        splits = (self.split,) if self.split else ("train", "test")
        ids = []
        for split in splits:
            folder = self.root / split
            if not folder.is_dir():
                continue
            for path in folder.iterdir():
                # scene_dir puts each id under its own split; a misplaced folder would not load.
                if path.name.isdigit() and fmt.split_of(int(path.name)) == split and fmt.is_complete_scene(path):
                    ids.append(int(path.name))
        return sorted(ids)

    def frame_ids(self) -> list[int]:
        """Its scene ids, ascending."""
        return list(self._ids)

    def has_scene(self, scene_id: int) -> bool:
        """True when the scene loads without being generated (complete on disk, or in memory)."""
        if self._records is not None:
            return int(scene_id) in self._records
        if self.dataset is not None:
            return int(scene_id) in self._ids
        assert self.root is not None
        return fmt.is_complete_scene(fmt.scene_dir(self.root, int(scene_id)))

    def load(self, frame_id: int) -> SceneRecord:
        """Scene ``frame_id``, generated first when the cache lacks it.

        Raises:
            SceneError: not one of ``frame_ids()``, incomplete on disk, or its generation failed.
        """
        scene_id = int(frame_id)
        if scene_id not in self._ids:
            lo, hi = self._ids[0], self._ids[-1]
            raise SceneError(f"scene {scene_id} is not a complete scene of {self.name} (have {len(self._ids)} scenes, ids {lo}..{hi})")
        if self._records is not None:
            return self._records[scene_id]
        if self.dataset is not None:
            return self.dataset.load(scene_id)
        assert self.root is not None
        path = fmt.scene_dir(self.root, scene_id)
        if not fmt.is_complete_scene(path):
            if not self.generate_missing:
                raise SceneError(f"scene {scene_id} is missing or incomplete in {self.root}")
            with self._generate_lock:
                self._generate(scene_id)
        return fmt.load_scene(path, scene_id=scene_id)

    def _generate(self, scene_id: int) -> None:
        from mv6d.data.generate import generate_dataset

        assert self.root is not None and self.rig is not None
        if fmt.is_complete_scene(fmt.scene_dir(self.root, scene_id)):
            return  # another thread generated it meanwhile
        # A user-facing wait of seconds: say so on the console whatever the logging setup.
        print(f"generating scene {scene_id} of the {self.rig} rig into {self.root} (once) ...", file=sys.stderr, flush=True)
        try:
            report = generate_dataset(self.rig, [scene_id], self.root, workers=1, progress=False)
        except ValueError as exc:  # e.g. a cache written with another rig config by an older version
            raise SceneError(f"could not generate scene {scene_id}: {exc} (or delete that folder)") from None
        if report.failed:
            raise SceneError(f"could not generate scene {scene_id}: {report.failed[scene_id]}")
        self.generated.append(scene_id)

    def wait_new(self, timeout_s: float) -> int | None:
        """A scene source does not grow: wait ``timeout_s`` (less if closed) and return None."""
        self._closed.wait(_check_timeout(timeout_s))
        return None

    def close(self) -> None:
        self._closed.set()


# -- watched folder ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceError:
    """A scene folder a source had to skip (half-written or corrupt)."""

    path: Path
    message: str


def _folder_signature(path: Path) -> tuple[int, int, int]:
    """(file count, total size, newest mtime in ns) of a folder tree: changes when it is written to."""
    count = size = newest = 0
    for dirpath, _, filenames in os.walk(path):
        for filename in filenames:
            try:
                st = os.stat(os.path.join(dirpath, filename))
            except OSError:
                continue
            count += 1
            size += st.st_size
            newest = max(newest, st.st_mtime_ns)
    return count, size, newest


class FolderSource:
    """Watches a folder in the dataset's format and announces each scene that becomes complete.

    Scene folders are all-digit folders in ``root`` or in its non-hidden subfolders (so both a
    dataset root with ``train/`` and ``test/`` and a flat folder of scenes work). A background
    thread polls every ``poll_s`` seconds (no inotify): a folder that is complete
    (``is_complete_scene``) and loads without error is queued once, in the order of arrival;
    ``wait_new`` hands out the queue. A folder that is complete on paper but does not load
    (e.g. a PNG still being copied, or a corrupt file) is logged, appended to ``errors`` and
    skipped, and tried again only after its files change. Scenes present when the source starts
    are listed by ``frame_ids`` but not announced unless ``include_existing``.

    Thread-safe: ``wait_new`` may be called from any thread; ``close`` stops the poller.
    """

    def __init__(
        self,
        root: Path | str,
        poll_s: float = 0.2,
        include_existing: bool = False,
        cache_size: int = 2,
        name: str | None = None,
    ) -> None:
        """Start watching ``root``.

        Args:
            root: the folder to watch (must exist).
            poll_s: polling interval, seconds (> 0).
            include_existing: also announce the scenes present at start (ascending ids).
            cache_size: how many validated scenes to keep loaded for ``load`` (each ~25 MB).
            name: shown by the app's dataset selector; default "folder ROOT".
        """
        self.root = _check_root(root)
        poll = float(poll_s)
        if not (math.isfinite(poll) and poll > 0):
            raise ValueError(f"poll_s must be a finite number > 0 seconds, got {poll_s!r}")
        self.poll_s = poll
        self.name = f"folder {self.root}" if name is None else str(name)
        self.errors: list[SourceError] = []
        self._cache = _RecordCache(cache_size)
        self._cond = threading.Condition()
        self._poll_lock = threading.Lock()  # one poll at a time: a scene is validated and queued once
        self._stop = threading.Event()
        self._paths: dict[int, Path] = {}  # frames known (complete and valid, or present at start)
        self._queue: list[int] = []  # announced by the poller, not yet returned by wait_new
        self._rejected: dict[Path, tuple[int, int, int]] = {}  # folder -> signature when it failed
        for scene_id, path in _scene_folders(self.root).items():
            if fmt.is_complete_scene(path):
                self._paths[scene_id] = path
                if include_existing:
                    self._queue.append(scene_id)
        self._thread = threading.Thread(target=self._poll_loop, name=f"FolderSource({self.root.name})", daemon=True)
        self._thread.start()

    def _poll_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll_once()
            except Exception:  # never let the watcher die: log and keep polling
                log.exception("FolderSource %s: polling failed", self.root)
            self._stop.wait(self.poll_s)

    def poll_once(self) -> list[int]:
        """Look at the folder once (the poller does this every ``poll_s``); return the new ids."""
        with self._poll_lock:
            return self._poll()

    def _poll(self) -> list[int]:
        with self._cond:
            known = dict(self._paths)
        arrived: list[tuple[int, int]] = []  # (folder ctime, id): arrival order within one poll
        for scene_id, path in _scene_folders(self.root).items():
            if scene_id in known or not fmt.is_complete_scene(path):
                continue
            signature = _folder_signature(path)
            if self._rejected.get(path) == signature:
                continue  # failed before and unchanged since
            try:
                record = fmt.load_scene(path, scene_id=scene_id)
            except Exception as exc:  # any defect of a folder written by someone else: report, skip
                self._rejected[path] = signature
                error = SourceError(path, f"{type(exc).__name__}: {exc}")
                log.warning("FolderSource: skipping scene folder %s: %s", path, error.message)
                with self._cond:
                    self.errors.append(error)
                continue
            self._rejected.pop(path, None)
            self._cache.put(scene_id, record)
            try:
                changed_ns = path.stat().st_ctime_ns  # set by the rename that published the folder
            except OSError:
                continue
            arrived.append((changed_ns, scene_id))
            known[scene_id] = path
        new_ids = [scene_id for _, scene_id in sorted(arrived)]
        if new_ids:
            with self._cond:
                for scene_id in new_ids:
                    self._paths[scene_id] = known[scene_id]
                    self._queue.append(scene_id)
                self._cond.notify_all()
        return new_ids

    def frame_ids(self) -> list[int]:
        with self._cond:
            return sorted(self._paths)

    def load(self, frame_id: int) -> SceneRecord:
        """The scene ``frame_id`` (from the cache when the poller just validated it)."""
        with self._cond:
            path = self._paths.get(frame_id)
        if path is None:
            raise ValueError(f"scene {frame_id} has not arrived in {self.root}")
        record = self._cache.get(frame_id)
        if record is None:
            record = fmt.load_scene(path, scene_id=int(frame_id))
            self._cache.put(frame_id, record)
        return record

    def wait_new(self, timeout_s: float) -> int | None:
        """The next scene that arrived (each one once, oldest first); None on timeout or after close."""
        deadline = time.monotonic() + _check_timeout(timeout_s)
        with self._cond:
            while not self._queue and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            if self._stop.is_set():
                return None
            return self._queue.pop(0)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def __enter__(self) -> FolderSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# -- simulated live cameras --------------------------------------------------------------------


def dataset_environment(rig: str, scene_id: int) -> Any:
    """The environment (background, bowl texture, lights) the generator used for a scene.

    Args:
        rig: rig name of the dataset ("fixcam", "wigglecam", "movingcam").
        scene_id: the scene's id.

    Returns:
        ``mv6d.data.synth.environment.Environment`` drawn from the scene's own random stream.
    """
    from mv6d.data.synth.environment import sample_environment
    from mv6d.data.synth.rigs import scene_rng

    return sample_environment(scene_rng(rig, scene_id, "environment"))


def _same_intrinsics(a: Any, b: Any) -> bool:
    """Equal image sizes and focal lengths / principal points within 1e-6 px (files round them)."""
    return (a.width, a.height) == (b.width, b.height) and np.allclose(
        [a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], rtol=0.0, atol=1e-6
    )


def _triangle_wave(x: float, amplitude: float) -> float:
    """A triangle wave of slope +-1: 0 at x = 0, rising to +amplitude, then back to -amplitude."""
    return amplitude - abs((x + amplitude) % (4.0 * amplitude) - 2.0 * amplitude)


def _rotation_about_vertical(angle_rad: float, pivot: np.ndarray) -> np.ndarray:
    """(4, 4) rotation by ``angle_rad`` about the world z axis through ``pivot`` (3,), metres."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    G = np.eye(4)
    G[:2, :2] = [[c, -s], [s, c]]
    G[:3, 3] = pivot - G[:3, :3] @ pivot  # the pivot stays in place
    return G


class SimulatedLiveSource:
    """One scene seen by slowly moving cameras: a stand-in for a live multi-camera feed.

    The objects keep their poses; camera ``i`` swings about the vertical (world z) axis through
    ``pivot_world`` (default: above the centroid of the objects), so it keeps looking at the
    scene. At time step ``n`` its azimuth offset is a triangle wave of slope ``deg_per_step``
    and amplitude ``max_swing_deg`` (None: a full, unbounded orbit); even cameras turn
    counter-clockwise, odd ones clockwise, so that the rig's relative poses change as well.
    A nominal pose (WiggleCam) is moved with its true pose.

    Frame ``n`` is the scene rendered at time step ``n``; frame 0 (the start poses) is known from
    the start and each ``wait_new`` renders and returns the next step. A frame is a pure
    function of its id: evicted frames are rendered again on ``load``. Rendering is serialised
    by a lock and releases the OpenGL context afterwards, so any thread may call the source.
    """

    def __init__(
        self,
        scene: SceneRecord,
        models: Sequence[Any],
        deg_per_step: float = 1.0,
        max_swing_deg: float | None = 15.0,
        pivot_world: ArrayLike | None = None,
        environment: Any | None = None,
        renderer: Any | None = None,
        msaa: bool = False,
        cache_size: int = 4,
    ) -> None:
        """Set up the simulated cameras of ``scene``.

        Args:
            scene: the scene to render; its ``T_world_cam`` are the start poses (world z up,
                as in the synthetic datasets).
            models: object models (``obj_id``, ``mesh``) covering every id of ``scene.obj_ids``.
            deg_per_step: azimuth change of every camera per time step, degrees (> 0).
            max_swing_deg: largest azimuth offset from the start pose, degrees (> 0), or None
                for an orbit that goes on around the scene.
            pivot_world: (3,) a point on the vertical axis the cameras turn about, metres.
            environment: background and lights (``dataset_environment(rig, scene_id)`` gives
                the generator's); None: grey bowl, black background, head lights.
            renderer: a ``SceneRenderer`` with the scene's intrinsics to reuse; None: a new one.
            msaa: antialias the colour images (about 2.6x slower on a software rasteriser).
            cache_size: how many rendered frames to keep (each ~25 MB for 3 views, 11 objects).
        """
        if not isinstance(scene, SceneRecord):
            raise ValueError(f"scene must be a SceneRecord, got {type(scene).__name__}")
        step = float(deg_per_step)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"deg_per_step must be a finite number > 0 degrees, got {deg_per_step!r}")
        if max_swing_deg is not None and not (math.isfinite(float(max_swing_deg)) and float(max_swing_deg) > 0):
            raise ValueError(f"max_swing_deg must be None or a finite number > 0 degrees, got {max_swing_deg!r}")
        by_id = {int(m.obj_id): m for m in models}
        missing = [int(i) for i in scene.obj_ids if int(i) not in by_id]
        if missing:
            raise ValueError(f"models lack obj_id(s) {missing} of scene {scene.scene_id} (have {sorted(by_id)})")
        if pivot_world is None:
            centre = scene.T_world_obj[:, :3, 3].mean(axis=0) if len(scene.obj_ids) else np.zeros(3)
        else:
            centre = np.asarray(pivot_world, dtype=np.float64)
            if centre.shape != (3,) or not np.all(np.isfinite(centre)):
                raise ValueError(f"pivot_world must be 3 finite numbers (metres), got {pivot_world!r}")
        self._own_renderer = renderer is None
        if renderer is None:
            from mv6d.render_backend import configure_offscreen

            configure_offscreen()
            from mv6d.data.synth.render import SceneRenderer

            renderer = SceneRenderer(scene.intrinsics, msaa=msaa)
        elif not _same_intrinsics(renderer.intrinsics, scene.intrinsics):
            raise ValueError(f"renderer intrinsics {renderer.intrinsics} differ from the scene's {scene.intrinsics}")
        from mv6d.data.synth.physics import PhysicsConfig

        self.scene = scene
        self.deg_per_step = step
        self.max_swing_deg = None if max_swing_deg is None else float(max_swing_deg)
        self.pivot_world = centre
        self.name = f"simulated live (scene {scene.scene_id})"
        self._models = [by_id[int(i)] for i in scene.obj_ids]
        self._environment = environment
        self._bowl = PhysicsConfig().bowl  # the bowl the generator simulates and renders
        self._renderer = renderer
        self._cache = _RecordCache(cache_size)
        self._render_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._latest = 0
        self._closed = False

    def azimuth_offsets_deg(self, step: int) -> np.ndarray:
        """(V,) azimuth offset of each camera from its start pose at time step ``step``, degrees."""
        travelled = self.deg_per_step * step
        offset = travelled if self.max_swing_deg is None else _triangle_wave(travelled, self.max_swing_deg)
        signs = np.where(np.arange(self.scene.num_views) % 2 == 0, 1.0, -1.0)
        return signs * offset

    def camera_poses(self, step: int) -> tuple[np.ndarray, np.ndarray | None]:
        """True and nominal (or None) camera poses at time step ``step``, each (V, 4, 4)."""
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        offsets = np.radians(self.azimuth_offsets_deg(step))
        G = np.stack([_rotation_about_vertical(float(a), self.pivot_world) for a in offsets])
        true = G @ self.scene.T_world_cam
        nominal = None if self.scene.T_world_cam_nominal is None else G @ self.scene.T_world_cam_nominal
        return true, nominal

    def _render(self, step: int) -> SceneRecord:
        T_world_cam, T_nominal = self.camera_poses(step)
        with self._render_lock:  # SceneRenderer.render releases the GL context for other threads
            views = self._renderer.render(
                self._models, self.scene.T_world_obj, T_world_cam, self._environment, self._bowl
            )
        return SceneRecord(
            scene_id=self.scene.scene_id,
            intrinsics=self.scene.intrinsics,
            rgb=views.rgb,
            depth_m=views.depth_m,
            T_world_cam=T_world_cam,
            T_world_cam_nominal=T_nominal,
            obj_ids=self.scene.obj_ids.copy(),
            T_world_obj=self.scene.T_world_obj.copy(),
            masks_visib=views.masks_visib,
            masks_full=views.masks_full,
        )

    def frame_ids(self) -> list[int]:
        with self._state_lock:
            return list(range(self._latest + 1))

    def load(self, frame_id: int) -> SceneRecord:
        """The scene at time step ``frame_id`` (rendered now unless cached)."""
        with self._state_lock:
            latest = self._latest
        if isinstance(frame_id, bool) or not isinstance(frame_id, (int, np.integer)) or not 0 <= frame_id <= latest:
            raise ValueError(f"frame_id must be an int in 0..{latest} (the frames made so far), got {frame_id!r}")
        record = self._cache.get(int(frame_id))
        if record is None:
            record = self._render(int(frame_id))
            self._cache.put(int(frame_id), record)
        return record

    def wait_new(self, timeout_s: float) -> int | None:
        """Advance time by one step, render that frame and return its id (None once closed).

        The render takes what it takes (about a second for 3 views on a software rasteriser):
        ``timeout_s`` is validated but a frame is always made.
        """
        _check_timeout(timeout_s)
        with self._state_lock:
            if self._closed:
                return None
            self._latest += 1  # reserved under the lock: concurrent callers get distinct steps
            step = self._latest
        record = self._render(step)
        self._cache.put(step, record)
        return step

    def close(self) -> None:
        """Stop making frames; a renderer this source created is closed (idempotent)."""
        with self._state_lock:
            self._closed = True
        if self._own_renderer:
            with self._render_lock:
                self._renderer.close()
