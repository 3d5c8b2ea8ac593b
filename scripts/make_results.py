"""Regenerate docs/results.md: the paper's Tables I-III measured with `mv6d eval`, beside the paper.

One command runs every evaluation and writes the page, its plots, and the JSON / BOP files:

    OMP_NUM_THREADS=1 python scripts/make_results.py --jobs 2 --checkpoint assets/checkpoints/mv6d_cpu_both_textures.pt

Each evaluation is a plain `mv6d eval` command (printed as it runs, and listed on the page), its
JSON document and BOP CSV files going to ``--out`` (default ``out/results``, ignored by git).
``--skip-eval`` renders the page again from the JSON files already there; ``--only NAME`` runs
some of the evaluations (the others are read from ``--out``). An experiment whose dataset is
missing is listed as not run.

This script holds the experiment list and runs the evaluations; the page's tables and text are
made by ``mv6d.eval.results_page`` (the paper's numbers: ``mv6d.eval.paper``).
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # the mv6d package of this checkout, also when it is not installed

from mv6d.assets import SHIPPED_CHECKPOINT  # noqa: E402
from mv6d.eval.document import EvalDocument  # noqa: E402
from mv6d.eval.results_page import ResultsInputs, checkpoint_summary, render_page  # noqa: E402
from mv6d.io import write_json_atomic, write_text_atomic  # noqa: E402


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    data: str
    split: str
    views: str
    cameras: str
    methods: str = "mv6d,pvn3d,cosypose"
    wigglecam_model: bool = False
    """Run with ``--wigglecam-checkpoint`` where one is given (the paper trains a model per dataset)."""
    camera_noise_mm: float = 0.0
    """``mv6d eval --camera-noise-mm``: Gaussian offsets on the given camera centres (the sweep)."""


_WITH_UNKNOWN = "mv6d,pvn3d,cosypose,cosypose-unknown,mv6d-unknown"
NOISE_SWEEP_MM: tuple[int, ...] = (2, 5, 10, 20, 30)
"""Standard deviations (mm per world axis) of the camera-error sweep; 0 is ``fixcam_paired``."""
EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("fixcam", "FixCam, held-out test scenes", "data/mv-ycb-fixcam", "test", "3", "true", _WITH_UNKNOWN),
    Experiment("wigglecam_nominal", "WiggleCam, nominal camera poses given", "data/mustshow-wigglecam", "all", "3", "nominal", _WITH_UNKNOWN, True),
    Experiment("wigglecam_true", "WiggleCam, true camera poses given", "data/mustshow-wigglecam", "all", "3", "true", _WITH_UNKNOWN, True),
    Experiment("fixcam_paired", "FixCam cameras on the WiggleCam scenes' layouts", "data/mustshow-fixcam", "all", "3", "true", _WITH_UNKNOWN),
    Experiment("movingcam", "MovingCam, held-out test scenes, 1-4 views", "data/mv-ycb-movingcam", "test", "1,2,3,4", "true"),
    # The texture-robustness table: the FixCam test ids rendered with the other texture set.
    Experiment("fixcam_procedural", "FixCam test scenes with procedural textures", "data/procedural/mv-ycb-fixcam", "test", "3", "true", "mv6d"),
    # The camera-error sweep: FixCam layouts with Gaussian offsets on the given camera centres
    # (a WiggleCam of any size; only the methods that use the given poses depend on it).
    *(Experiment(f"camera_noise_{mm}mm", f"FixCam layouts, given camera centres off by {mm} mm (std per axis)",
                 "data/mustshow-fixcam", "all", "3", "true", "mv6d,cosypose", camera_noise_mm=float(mm))
      for mm in NOISE_SWEEP_MM),
)  # fmt: skip


@dataclass
class Args:
    checkpoint: Path = SHIPPED_CHECKPOINT.relative_to(REPO)
    """Checkpoint to evaluate."""
    wigglecam_checkpoint: Path | None = None
    """Checkpoint for the two WiggleCam experiments (the paper trains one model per dataset, the
    WiggleCam one with the nominal poses); None: --checkpoint."""
    out: Path = Path("out/results")
    """Folder for the JSON documents, BOP CSV files and the run log."""
    docs: Path = Path("docs")
    """Folder of results.md and its plots (results_*.png)."""
    skip_eval: bool = False
    """Only render the page from the JSON files in --out."""
    only: tuple[str, ...] = ()
    """Run only these experiments (names: fixcam, wigglecam_nominal, wigglecam_true, fixcam_paired, movingcam,
    fixcam_procedural, camera_noise_2mm, camera_noise_5mm, ..., camera_noise_30mm)."""
    jobs: int = 1
    """Evaluations run at once, each a single-threaded process (2 on a 2-core machine halves the time)."""
    summary: Path | None = None
    """Also write the checkpoint's small evaluation JSON here (e.g.
    assets/checkpoints/mv6d_cpu_both_textures.eval.json): the FixCam reports with 1 and 3 views and the
    MovingCam ones with 1..4, read from the evaluations in --out."""


def eval_command(exp: Experiment, checkpoint: Path, out: Path) -> list[str]:
    return [
        "mv6d", "eval", "--checkpoint", str(checkpoint), "--data", exp.data, "--split", exp.split,
        "--views", exp.views, "--method", exp.methods, "--cameras", exp.cameras,
        *(["--camera-noise-mm", f"{exp.camera_noise_mm:g}"] if exp.camera_noise_mm else []),
        "--json", str(out / f"{exp.name}.json"), "--bop-csv", str(out / f"{exp.name}.csv"),
    ]  # fmt: skip


def _run_one(exp: Experiment, args: Args, env: dict[str, str]) -> dict:
    checkpoint = args.wigglecam_checkpoint if exp.wigglecam_model and args.wigglecam_checkpoint else args.checkpoint
    cmd = eval_command(exp, checkpoint, args.out)
    print("$ " + shlex.join(cmd), flush=True)
    start = time.perf_counter()
    with (args.out / f"{exp.name}.log").open("w") as log:
        code = subprocess.run([sys.executable, "-m", "mv6d", *cmd[1:]], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    seconds = time.perf_counter() - start
    print(f"  {exp.name}: exit {code} after {seconds:.0f} s (log {args.out / (exp.name + '.log')})", flush=True)
    return {"command": shlex.join(cmd), "exit": code, "seconds": round(seconds, 1)}


def run_experiments(args: Args) -> None:
    if args.jobs < 1:
        raise SystemExit(f"--jobs must be at least 1, got {args.jobs}")
    unknown = sorted(set(args.only) - {exp.name for exp in EXPERIMENTS})
    if unknown:
        raise SystemExit(f"--only: unknown experiment(s) {', '.join(unknown)}; known: {', '.join(e.name for e in EXPERIMENTS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    meta_path = args.out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    # One torch thread per evaluation: --jobs evaluations then share the cores without contention.
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    todo = []
    for exp in EXPERIMENTS:
        if args.only and exp.name not in args.only:
            continue
        if not (REPO / exp.data / "split.json").is_file():
            print(f"skip {exp.name}: {exp.data} is missing", flush=True)
            meta[exp.name] = {"skipped": f"{exp.data} is missing"}
            continue
        todo.append(exp)
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(_run_one, exp, args, env): exp for exp in todo}
        for future in as_completed(futures):
            meta[futures[future].name] = future.result()
            write_json_atomic(meta_path, meta)


# -- the page -----------------------------------------------------------------------------------


def _load_checkpoint(checkpoint: str | Path) -> dict[str, Any]:
    """The stored checkpoint dict; a relative path is taken from the repository root."""
    from mv6d.train.checkpoint import load_checkpoint

    path = Path(checkpoint)
    return load_checkpoint(path if path.is_absolute() else REPO / path)


def _dataset_info(data: str) -> dict[str, Any]:
    """A dataset folder's dataset_info.json ({} where it has none or it does not read)."""
    path = Path(data) if Path(data).is_absolute() else REPO / data
    try:
        info = json.loads((path / "dataset_info.json").read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _rig_sigma_mm(data: str) -> float | None:
    """The WiggleCam rig's offset std (mm per axis) of a dataset folder, None if not recorded."""
    try:
        return 1000.0 * float(_dataset_info(data)["rig_config"]["sigma_offset_m"])
    except (KeyError, TypeError, ValueError):
        return None


def _texture_set(data: str) -> str | None:
    """The texture set a dataset folder was rendered with (``real``, ``procedural`` or the models
    folder it names), None if not recorded."""
    from mv6d.data.generate import texture_set_of

    models = _dataset_info(data).get("models")
    return None if models is None else texture_set_of(models)


def _documents(out: Path) -> dict[str, EvalDocument]:
    """The eval documents of the experiments that have one in ``out``, in the experiments' order."""
    return {exp.name: EvalDocument.load(out / f"{exp.name}.json") for exp in EXPERIMENTS if (out / f"{exp.name}.json").is_file()}


def render(args: Args) -> Path:
    """Write ``docs/results.md`` (and its plots) from the eval documents in ``args.out``."""
    meta_path = args.out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    docs = _documents(args.out)
    if not docs:
        raise SystemExit(f"no evaluation JSON in {args.out}: run without --skip-eval first")
    page = ResultsInputs(
        docs=docs, docs_dir=args.docs, load_checkpoint=_load_checkpoint, rig_sigma_mm=_rig_sigma_mm, texture_set=_texture_set, meta=meta,
        noise_sweep_mm=NOISE_SWEEP_MM, wigglecam_model=frozenset(e.name for e in EXPERIMENTS if e.wigglecam_model),
    )  # fmt: skip
    out = write_text_atomic(args.docs / "results.md", render_page(page))
    print(f"wrote {out}")
    return out


def write_summary(args: Args, path: Path) -> Path:
    """The shipped checkpoint's ``*.eval.json``: the mv6d reports per view count, and its run."""
    summary = checkpoint_summary(str(args.checkpoint), _load_checkpoint(args.checkpoint), _documents(args.out))
    summary.save(path)
    print(f"wrote {path}")
    return path


def main(args: Args) -> None:
    if not args.skip_eval:
        run_experiments(args)
    render(args)
    if args.summary is not None:
        write_summary(args, args.summary)


if __name__ == "__main__":
    main(tyro.cli(Args))
