"""Helpers shared by the experiments in this folder (not an experiment itself).

- composing configs and running (or reusing) one lanebench run,
- running a Hydra multirun sweep (`python -m lanebench +sweep=...`) and reading its aggregation,
- the pipeline stages of one recording for single-frame registrations (lanebench.pipeline),
- pose errors of registration candidates against ground truth,
- writing tables (CSV + Markdown with the regenerate command) and figures (Agg PNG).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lanebench.app import run
from lanebench.config import completed_summary, compose, config_fingerprint
from lanebench.metrics import frame_errors
from lanebench.pipeline import Pipeline
from lanebench.registration import RegistrationResult

matplotlib.use("Agg")  # figures are files; never open a window

REPO_ROOT = Path(__file__).resolve().parent.parent
TRACKS = ("oval", "kidney", "rectangle")
BACKENDS = ("custom", "open3d", "kiss_icp", "small_gicp")
QUIET = ("logging.rerun=false", "logging.progress=false")
# Smoke runs use the tiny recordings of `+sweep=smoke` (30 frames, coarse floor): cached, seconds to generate.
SMOKE_WORLD = ("dataset.world.n_frames=30", "dataset.world.ground_resolution=0.005")
ORIENTATION_ERROR_DEG = 5.0  # |heading error| above this is an orientation error (= the success bound)


# ----------------------------------------------------------------------------- command line


def parser(doc: str | None, runs_default: str) -> argparse.ArgumentParser:
    """argparse with the options every experiment takes: --smoke, --out, --runs."""
    p = argparse.ArgumentParser(description=(doc or "").splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--smoke", action="store_true", help="tiny grid and a few frames (well under a minute)")
    p.add_argument("--out", type=Path, default=Path("results"), help="where tables and figures go (default: results/)")
    p.add_argument("--runs", type=Path, default=None, help=f"per-run outputs (default: {runs_default}, or OUT/runs with --smoke)")
    return p


def runs_dir(args: argparse.Namespace, name: str, default: Path | None = None) -> Path:
    """Where an experiment keeps its intermediate runs (reused on the next invocation): --runs, else
    OUT/runs/<name> for smoke runs, else `default` or outputs/experiments/<name>."""
    if args.runs is not None:
        return Path(args.runs)
    if args.smoke:
        return Path(args.out) / "runs" / name
    return default or Path("outputs/experiments") / name


def slug(name: str) -> str:
    """A variant's, preset's or localizer's name as a folder name."""
    return re.sub(r"[^\w.+-]+", "_", name).strip("_")


def command(script: str, args: argparse.Namespace, extra: str = "") -> str:
    """The command that regenerates an experiment's outputs (as written at the top of its tables)."""
    parts = [f"python experiments/{script}"]
    if args.smoke:
        parts.append("--smoke")
    if Path(args.out) != Path("results"):
        parts.append(f"--out {args.out}")
    if extra:
        parts.append(extra)
    return " ".join(parts)


# ----------------------------------------------------------------------------- runs and sweeps


def run_cached(overrides: Sequence[str], out_dir: Path) -> tuple[dict[str, Any], pd.DataFrame]:
    """(metrics.json, per_frame.csv) of one run, reusing a finished one of the same config
    (fingerprint) so an interrupted experiment resumes."""
    cfg = compose(list(overrides))
    fingerprint = config_fingerprint(cfg)
    summary = completed_summary(out_dir, fingerprint)
    if summary is not None and (out_dir / "per_frame.csv").is_file():
        return summary, pd.read_csv(out_dir / "per_frame.csv")
    result = run(cfg, out_dir, fingerprint=fingerprint)
    return result.summary, result.table


def run_sweep(sweep: str, overrides: Sequence[str], sweep_dir: Path, jobs: int = 1) -> pd.DataFrame:
    """runs.csv of `python -m lanebench +sweep=<sweep> <overrides>` in sweep_dir (Hydra multirun and the
    aggregation callback); jobs > 1 uses the joblib launcher. Run again with the same command, lanebench
    skips every job already finished for the same config (resume); a different command starts sweep_dir
    afresh, so no stale job is aggregated."""
    args = [f"+sweep={sweep}", *overrides]
    stamp = sweep_dir / "experiment_command.json"
    if (sweep_dir / "multirun.yaml").is_file() and not (stamp.is_file() and json.loads(stamp.read_text()) == args):
        shutil.rmtree(sweep_dir)  # a different sweep of ours
    sweep_dir.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(args))
    launcher = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}"] if jobs > 1 else []
    cmd = [sys.executable, "-m", "lanebench", *args, f"hydra.sweep.dir={sweep_dir.resolve()}", *launcher]
    print("+", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True, cwd=REPO_ROOT, stdout=subprocess.DEVNULL)
    runs = pd.read_csv(sweep_dir / "runs.csv")
    bad = runs[runs["status"] != "ok"]
    if len(bad):
        print(f"warning: {len(bad)} job(s) of sweep {sweep} did not finish: {bad['error'].iloc[0]}", file=sys.stderr)
    return runs


# ----------------------------------------------------------------------------- single-frame pipeline


def candidate_errors(pipe: Pipeline, candidates: Sequence[RegistrationResult], truth: np.ndarray) -> pd.DataFrame:
    """One row per registration result: NN RMSE, iterations and its pose error against the true pose."""
    poses = np.array([c.pose for c in candidates]).reshape(-1, 3)
    errors = frame_errors(poses, np.tile(truth, (len(poses), 1)), pipe.lane_width, pipe.criteria)
    return pd.concat(
        [
            pd.DataFrame(
                {
                    "x": poses[:, 0],
                    "y": poses[:, 1],
                    "yaw": poses[:, 2],
                    "nn_rmse_m": [c.nn_rmse for c in candidates],
                    "nn_rmse_px": [c.nn_rmse / pipe.map_resolution for c in candidates],
                    "iterations": [c.iterations for c in candidates],
                    "converged": [c.converged for c in candidates],
                }
            ),
            errors,
        ],
        axis=1,
    )


def spread_frames(n_frames: int, n: int) -> list[int]:
    """n frame indices evenly spread over a recording (first and last excluded), deterministic."""
    return np.linspace(0, n_frames - 1, n + 2)[1:-1].round().astype(int).tolist()


# ----------------------------------------------------------------------------- outputs


def write_table(table: pd.DataFrame, out_dir: Path, stem: str, regenerate: str, notes: str = "", floatfmt: str = ".3g") -> None:
    """out_dir/stem.csv and out_dir/stem.md (regenerate command on top, then notes, then the table)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table.to_csv(out_dir / f"{stem}.csv", index=False)
    body = table.to_markdown(index=False, floatfmt=floatfmt)
    (out_dir / f"{stem}.md").write_text(f"Regenerate: `{regenerate}`\n\n" + (f"{notes}\n\n" if notes else "") + body + "\n")


def save_figure(fig: plt.Figure, path: Path, dpi: int = 110) -> Path:
    """Write a PNG (Agg) and close the figure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def failure_spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where mask is True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
