"""Basin of convergence of the paper's registration step, per ICP backend, and the paper's sweep axes.

Part 1 (basin): single-frame registrations of a sample of frames of the default recording (one lap of the
oval, straights and curves), each started from the true pose perturbed by a position error (0-0.30 m, in
four directions) and a heading error (0-20°, alternating sign). Each start runs the localizer's step as in
tracking (ROI around the perturbed pose, glare-skipping) with K = 9 lattice starts; its first start is the
perturbed pose itself, so K = 1 is that start's own result on the same ROI. It answers: how far off can the
prediction be and still register correctly (success: < 0.10 m and < 5°), per backend (custom, open3d,
kiss_icp, small_gicp), with K = 1 and with the multi-pose strategy (K = 9)?

Part 2 (paper axes): ROI size × number of initial poses × backend over the first 150 frames of the default
recording (straight and curve entry), as a Hydra multirun (conf/sweep/paper_axes.yaml) aggregated with
pandas: one table of success rate, ATE and fps.

Regenerates results/basin*.{csv,md,png} and results/paper_axes.{csv,md} (10-20 minutes on 2 shared cores;
every part resumes from its cached runs):

    python experiments/basin.py                       # --jobs 2: backends / sweep jobs in parallel
    python -m lanebench +sweep=paper_axes hydra/launcher=joblib   # part 2 alone, table in the sweep folder
    python experiments/basin.py --smoke --out /tmp/smoke
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from common import (
    BACKENDS,
    QUIET,
    SMOKE_WORLD,
    candidate_errors,
    command,
    parser,
    run_sweep,
    runs_dir,
    save_figure,
    spread_frames,
    write_table,
)

from lanebench.config import compose, config_fingerprint
from lanebench.geometry import compose as compose_pose
from lanebench.pipeline import build_pipeline

AXES_COLUMNS = {
    "localizer.roi_length": "ROI m",
    "localizer.n_initial": "K",
    "backend": "backend",
    "success_rate": "success",
    "ate_m": "ATE m",
    "lateral_error_m_median": "lateral med m",
    "heading_error_deg_median": "heading med deg",
    "nn_rmse_px_median": "NN RMSE med px",
    "fps": "fps",
    "error": "error",
}


@dataclass(frozen=True)
class BasinGrid:
    """Perturbations of the true pose: |position error| × heading error × directions, on these frames."""

    radii_m: tuple[float, ...]
    yaws_deg: tuple[float, ...]
    directions: int
    frames: tuple[int, ...]

    def starts(self) -> pd.DataFrame:
        """One row per perturbation: position error r at angle `direction_deg` in the true vehicle frame,
        heading error ±yaw (sign alternating with the direction)."""
        rows = []
        for d in range(self.directions):
            angle = 45.0 + 360.0 * d / self.directions  # diagonals: forward and lateral error together
            sign = 1.0 if d % 2 == 0 else -1.0
            for r in self.radii_m:
                for yaw in self.yaws_deg:
                    rows.append({"direction_deg": angle, "position_offset_m": r, "heading_offset_deg": sign * yaw})
        return pd.DataFrame(rows)


FULL_GRID = BasinGrid((0.0, 0.05, 0.10, 0.15, 0.20, 0.30), (0.0, 5.0, 10.0, 15.0, 20.0), 4, ())
SMOKE_GRID = BasinGrid((0.0, 0.15), (0.0, 10.0), 1, ())


def basin_backend(backend: str, grid: BasinGrid, overrides: tuple[str, ...]) -> pd.DataFrame:
    """Every perturbed start on every frame with one backend: K = 1 and K = 9 outcomes (one row per start)."""
    pipe = build_pipeline(compose([*QUIET, *overrides]))
    localizer = pipe.localizer(backend, n_initial=9)
    starts = grid.starts()
    rows = []
    for frame in grid.frames:
        truth, source = pipe.truth(frame), pipe.source(frame)
        for _, s in starts.iterrows():
            a = np.radians(s["direction_deg"])
            r, yaw = s["position_offset_m"], np.radians(s["heading_offset_deg"])
            predicted = compose_pose(truth, np.array([r * np.cos(a), r * np.sin(a), yaw]))  # offsets in the true frame
            t0 = time.perf_counter()
            est = localizer.step(frame, source, predicted)
            dt = time.perf_counter() - t0
            row = {"backend": backend, "frame": frame, **s.to_dict(), "status": est.status, "step_ms": 1e3 * dt}
            if est.candidates:
                c = candidate_errors(pipe, est.candidates, truth)
                k9 = c.loc[c["nn_rmse_m"].idxmin()]
                for tag, r in (("k1", c.iloc[0]), ("k9", k9)):
                    row.update({f"{tag}_{k}": r[k] for k in ("position_error_m", "heading_error_deg", "nn_rmse_px", "success")})
                row["k9_any_success"] = bool(c["success"].any())
            else:  # the localizer keeps the prediction
                row.update({"k1_success": False, "k9_success": False, "k9_any_success": False})
            rows.append(row)
    return pd.DataFrame(rows)


def basin_cached(backend: str, grid: BasinGrid, overrides: tuple[str, ...], runs: Path) -> pd.DataFrame:
    """basin_backend, reusing runs/basin_<backend>.csv when it was made with the same grid and overrides."""
    csv, stamp = runs / f"basin_{backend}.csv", runs / f"basin_{backend}.json"
    fingerprint = config_fingerprint(compose([*QUIET, *overrides, f"backend={backend}"]))
    key = {"grid": asdict(grid), "overrides": list(overrides), "config": fingerprint}
    if csv.is_file() and stamp.is_file() and json.loads(stamp.read_text()) == json.loads(json.dumps(key)):
        return pd.read_csv(csv)
    table = basin_backend(backend, grid, overrides)
    runs.mkdir(parents=True, exist_ok=True)
    table.to_csv(csv, index=False)
    stamp.write_text(json.dumps(key))
    return table


def run_basin(backends: Sequence[str], grid: BasinGrid, overrides: tuple[str, ...], runs: Path, jobs: int) -> pd.DataFrame:
    """All backends, one process each when jobs > 1 (KISS-ICP fixes its threads per process)."""
    if jobs <= 1:
        return pd.concat([basin_cached(b, grid, overrides, runs) for b in backends], ignore_index=True)
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(basin_cached, b, grid, overrides, runs) for b in backends]
        return pd.concat([f.result() for f in futures], ignore_index=True)


def basin_rates(starts: pd.DataFrame) -> pd.DataFrame:
    """Success rate per backend, K, |position error| and |heading error| (the heat-map cells)."""
    s = starts.assign(heading_abs_deg=starts["heading_offset_deg"].abs())
    keys = ["backend", "position_offset_m", "heading_abs_deg"]
    parts = []
    for k in ("k1", "k9"):
        g = s.groupby(keys, sort=False)
        part = g.agg(n=(f"{k}_success", "size"), success_rate=(f"{k}_success", "mean")).reset_index()
        part["final_position_error_m_median"] = g[f"{k}_position_error_m"].median().to_numpy()
        part.insert(1, "K", 1 if k == "k1" else 9)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def basin_summary(starts: pd.DataFrame) -> pd.DataFrame:
    """Per backend: success over the whole grid and inside 0.10 m / 5°, K = 1 vs K = 9, and step time."""
    rows = []
    for backend, s in starts.groupby("backend", sort=False):
        near = (s["position_offset_m"] <= 0.10) & (s["heading_offset_deg"].abs() <= 5.0)
        rows.append(
            {
                "backend": backend,
                "starts": len(s),
                "K=1 success (all)": s["k1_success"].mean(),
                "K=9 success (all)": s["k9_success"].mean(),
                "K=9 some start ok (all)": s["k9_any_success"].mean(),
                "K=1 success (≤0.10 m, ≤5°)": s.loc[near, "k1_success"].mean(),
                "K=9 success (≤0.10 m, ≤5°)": s.loc[near, "k9_success"].mean(),
                "K=9 step ms median": s["step_ms"].median(),
            }
        )
    return pd.DataFrame(rows)


def plot_basin(rates: pd.DataFrame, path: Path) -> None:
    """Heat maps of success rate over (position error, heading error): rows K = 1 / K = 9, one column per backend."""
    backends = list(dict.fromkeys(rates["backend"]))
    radii = sorted(rates["position_offset_m"].unique())
    yaws = sorted(rates["heading_abs_deg"].unique())
    fig, axes = plt.subplots(2, len(backends), figsize=(3.3 * len(backends) + 1.2, 6.6), squeeze=False, layout="constrained")
    image = None
    for i, k in enumerate((1, 9)):
        for j, backend in enumerate(backends):
            r = rates[(rates["K"] == k) & (rates["backend"] == backend)]
            cells = r.pivot(index="heading_abs_deg", columns="position_offset_m", values="success_rate")
            cells = cells.reindex(index=yaws, columns=radii)
            ax = axes[i, j]
            image = ax.imshow(cells.to_numpy(), origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
            for (yi, xi), v in np.ndenumerate(cells.to_numpy()):
                ax.text(xi, yi, f"{100 * v:.0f}", ha="center", va="center", fontsize=7.5, color="k")
            ax.set_xticks(range(len(radii)), [f"{100 * x:.0f}" for x in radii])
            ax.set_yticks(range(len(yaws)), [f"{y:.0f}" for y in yaws])
            if i == 0:
                ax.set_title(backend)
            if i == 1:
                ax.set_xlabel("initial position error (cm)")
            if j == 0:
                ax.set_ylabel(f"K = {k}\ninitial |heading error| (°)")
    n = int(rates["n"].iloc[0])
    fig.suptitle(f"Basin of convergence: success rate (%) of one registration step ({n} starts per cell; success < 10 cm, < 5°)")
    fig.colorbar(image, ax=axes, shrink=0.6, pad=0.015, label="success rate")
    save_figure(fig, path)


def axes_table(runs: pd.DataFrame) -> pd.DataFrame:
    """The paper-axes sweep as one table (one row per job)."""
    t = runs.rename(columns=AXES_COLUMNS)
    t = t[[c for c in AXES_COLUMNS.values() if c in t.columns]].copy()
    if "error" in t.columns:
        t["error"] = t["error"].astype(object).where(t["error"].notna(), "")
    return t.sort_values(["ROI m", "K", "backend"], kind="stable").reset_index(drop=True)


def backend_settings(backends: Sequence[str]) -> str:
    """The ICP settings the backends' configs share (or each one's, where they differ)."""
    keys = ("max_iterations", "max_correspondence_distance", "translation_tolerance", "rotation_tolerance")
    values = {b: tuple(compose([f"backend={b}"]).backend[k] for k in keys) for b in backends}
    if len(set(values.values())) == 1:
        return "all " + ", ".join(f"{k} {v}" for k, v in zip(keys, next(iter(values.values())), strict=True))
    return "; ".join(f"{b}: " + ", ".join(f"{k} {v}" for k, v in zip(keys, vals, strict=True)) for b, vals in values.items())


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/basin")
    p.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    p.add_argument("--frames", type=int, default=6, help="frames sampled from the recording for the basin")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (backends; sweep jobs via joblib)")
    p.add_argument("--parts", nargs="+", default=["basin", "axes"], choices=["basin", "axes"])
    args: argparse.Namespace = p.parse_args(argv)
    runs, out = runs_dir(args, "basin"), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    regen = command("basin.py", args)
    world = SMOKE_WORLD if args.smoke else ()
    if "basin" in args.parts:
        n_frames = 30 if args.smoke else len(build_pipeline(compose(list(QUIET))).recording)
        base = SMOKE_GRID if args.smoke else FULL_GRID
        frames = tuple(spread_frames(n_frames, 1 if args.smoke else args.frames))
        grid = BasinGrid(base.radii_m, base.yaws_deg, base.directions, frames)
        starts = run_basin(args.backends, grid, tuple(world), runs, 1 if args.smoke else args.jobs)
        starts.round(6).to_csv(out / "basin_starts.csv", index=False)
        rates = basin_rates(starts)
        write_table(rates, out, "basin", regen, notes=f"Frames {list(grid.frames)} of the default recording.")
        summary = basin_summary(starts)
        write_table(summary, out, "basin_summary", regen, notes=f"Perturbations of the true pose: {asdict(grid)}.")
        plot_basin(rates, out / "basin.png")
        print(summary.to_markdown(index=False, floatfmt=".3g"), flush=True)
    if "axes" in args.parts:
        smoke = ["localizer.roi_length=2.0,4.0", "localizer.n_initial=1", "backend=custom", "dataset.max_frames=4", *world]
        sweep = run_sweep("paper_axes", smoke if args.smoke else [], runs / "paper_axes", 1 if args.smoke else args.jobs)
        table = axes_table(sweep)
        notes = "Hydra multirun `+sweep=paper_axes` (aggregated by lanebench.aggregate); " + (
            "smoke grid." if args.smoke else "first 150 frames of the default recording (oval), seed 0."
        )
        notes += f" Backend settings: {backend_settings(args.backends)}. fps: parallel jobs on a shared 2-CPU machine."
        write_table(table, out, "paper_axes", regen, notes=notes)
        print(table.to_markdown(index=False, floatfmt=".3g"))


if __name__ == "__main__":
    main()
