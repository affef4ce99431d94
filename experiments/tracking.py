"""Sequential tracking with the faithful paper localizer (the paper's Fig. 9), against ground truth.

The default configuration (ROI 4 m, K = 9, lowest NN RMSE, next prediction = this result, no motion
model) over one whole lap of each built-in track. It answers: where along the lap the method fails, and
how — per-frame lateral, longitudinal and heading errors and NN RMSE, with solid/dashed lane flips and
orientation errors (|heading error| > 5°) marked, and a map of the estimated vs true trajectory with the
failure frames highlighted.

Reuses the runs of experiments/paper_baseline.py (outputs/experiments/paper_baseline/<track>-paper/
per_frame.csv) when present, and writes them in that layout otherwise. Regenerates
results/tracking*.{csv,md,png}:

    python experiments/tracking.py                               # whole laps (~30 s per track once generated)
    python experiments/tracking.py --smoke --out /tmp/smoke      # oval, 30-frame recording
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from common import (
    ORIENTATION_ERROR_DEG,
    QUIET,
    SMOKE_WORLD,
    TRACKS,
    command,
    failure_spans,
    parser,
    run_cached,
    runs_dir,
    save_figure,
    write_table,
)
from matplotlib.collections import LineCollection

from lanebench.config import compose
from lanebench.datasets import synthetic_config
from lanebench.features.segment import voxel_downsample
from lanebench.pipeline import build_pipeline

KEEP = ["frame", "x", "y", "yaw", "status", "nn_rmse_px", "position_error_m", "lateral_error_m", "longitudinal_error_m"]
KEEP += ["heading_error_deg", "success", "lane_flip"]


def track_table(track: str, extra: Sequence[str], runs: Path, tag: str) -> tuple[pd.DataFrame, dict, np.ndarray]:
    """Per-frame table (with true poses and the orientation-error flag), run summary, and the map cloud."""
    overrides = [f"dataset.world.track={track}", *QUIET, *extra]
    summary, per_frame = run_cached(overrides, runs / f"{track}-paper{tag}")
    pipe = build_pipeline(compose(overrides))
    rec = pipe.recording
    assert rec.groundtruth is not None
    t = per_frame[KEEP].copy()
    gt = rec.groundtruth.poses[: len(t)]
    t["gt_x"], t["gt_y"], t["gt_yaw"] = gt[:, 0], gt[:, 1], gt[:, 2]
    t["orientation_error"] = t["heading_error_deg"].abs() > ORIENTATION_ERROR_DEG
    return t, summary, voxel_downsample(pipe.aerial.points, 0.02)


def summarize_track(track: str, t: pd.DataFrame, summary: dict) -> dict[str, float | int | str]:
    """One row: success, ATE, failure segments, flips and orientation errors."""
    spans = failure_spans(~t["success"].to_numpy())
    longest = max((b - a for a, b in spans), default=0)
    return {
        "track": track,
        "frames": len(t),
        "success": summary["success_rate"],
        "ATE m": summary["ate_m"],
        "first failure frame": summary["first_failure_frame"],
        "failure segments": len(spans),
        "longest failure (frames)": longest,
        "lane-flip frames": int(t["lane_flip"].sum()),
        "orientation-error frames": int(t["orientation_error"].sum()),
        "median |longitudinal| m in failures": float(t.loc[~t["success"], "longitudinal_error_m"].abs().median())
        if (~t["success"]).any()
        else 0.0,
        "NN RMSE med px": summary["nn_rmse_px_median"],
    }


def _shade_failures(ax: plt.Axes, t: pd.DataFrame) -> None:
    for a, b in failure_spans(~t["success"].to_numpy()):
        ax.axvspan(t["frame"].iloc[a] - 0.5, t["frame"].iloc[b - 1] + 0.5, color="tab:red", alpha=0.12, lw=0)


def plot_errors(track: str, t: pd.DataFrame, lane_width: float, dash_period: float, path: Path) -> None:
    """Lateral, longitudinal, heading error and NN RMSE per frame; failures shaded, flips and orientation errors marked."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 8.6), sharex=True)
    f = t["frame"]
    panels = [
        ("lateral_error_m", "lateral (m)", lane_width, "±1 lane width"),
        ("longitudinal_error_m", "longitudinal (m)", dash_period, "±1 dash period"),
        ("heading_error_deg", "heading (°)", ORIENTATION_ERROR_DEG, "±5°"),
        ("nn_rmse_px", "NN RMSE (map px)", None, ""),
    ]
    for ax, (col, label, ref, ref_label) in zip(axes, panels, strict=True):
        _shade_failures(ax, t)
        ax.plot(f, t[col], lw=0.9, color="k")
        if ref is not None:
            for sign in (-1, 1):
                ax.axhline(sign * ref, color="0.5", ls=":", lw=1, label=ref_label if sign > 0 else None)
        ax.set_ylabel(label)
        ax.grid(alpha=0.25)
    flips, orient = t[t["lane_flip"]], t[t["orientation_error"]]
    axes[0].scatter(flips["frame"], flips["lateral_error_m"], s=14, color="tab:purple", zorder=3, label="lane flip")
    axes[2].scatter(orient["frame"], orient["heading_error_deg"], s=10, color="tab:orange", zorder=3, label="|heading| > 5°")
    axes[0].axvspan(np.nan, np.nan, color="tab:red", alpha=0.12, label="failure (≥ 0.10 m or ≥ 5°)")
    for ax in axes[:3]:
        ax.legend(fontsize=7.5, loc="upper left", ncol=3)
    axes[-1].set_xlabel("frame (30 fps)")
    fig.suptitle(
        f"{track}: paper localizer (no motion model) — success {t['success'].mean():.1%}, "
        f"{int(t['lane_flip'].sum())} flip frames, {int(t['orientation_error'].sum())} orientation-error frames",
        fontsize=11,
    )
    fig.tight_layout()
    save_figure(fig, path)


def plot_map(track: str, t: pd.DataFrame, map_cloud: np.ndarray, path: Path) -> None:
    """Estimated vs true trajectory over the map's marking cloud, failure frames highlighted."""
    fig, ax = plt.subplots(figsize=(8.5, 6.2))
    ax.scatter(map_cloud[:, 0], map_cloud[:, 1], s=0.4, color="0.7", lw=0, rasterized=True)
    ax.plot(t["gt_x"], t["gt_y"], color="tab:blue", lw=1.6, label="true")
    ax.plot(t["x"], t["y"], color="k", lw=0.9, label="estimated")
    fail = t[~t["success"]]
    ax.scatter(fail["x"], fail["y"], s=7, color="tab:red", zorder=3, label=f"failure frames ({len(fail)})")
    marks = (("lane_flip", "x", "tab:purple", "lane flip"), ("orientation_error", "^", "tab:orange", "|heading| > 5°"))
    for col, marker, color, label in marks:
        s = t[t[col]]
        ax.scatter(s["x"], s["y"], s=22, marker=marker, color=color, zorder=4, label=f"{label} ({len(s)})")
    ax.plot(t["gt_x"].iloc[0], t["gt_y"].iloc[0], "o", color="tab:green", ms=8, label="start")
    every = fail.iloc[::15]  # estimate-to-truth connectors: how far behind / beside the car the estimate is
    segments = np.stack([every[["gt_x", "gt_y"]].to_numpy(), every[["x", "y"]].to_numpy()], axis=1)
    lines = LineCollection(segments, colors="tab:red", linewidths=0.8, alpha=0.7, zorder=5, label="error (every 15th failure)")
    ax.add_collection(lines)
    for _, r in t.iloc[::150].iterrows():
        ax.annotate(
            f"{r['frame']:.0f}", (r["gt_x"], r["gt_y"]), fontsize=7, color="tab:blue", xytext=(3, 3), textcoords="offset points"
        )
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{track}: estimated vs true trajectory (grey: map marking cloud)")
    ax.legend(fontsize=8, loc="center", framealpha=0.9)
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/paper_baseline")
    p.add_argument("--tracks", nargs="+", default=None, choices=TRACKS, help="default: all (oval with --smoke)")
    args: argparse.Namespace = p.parse_args(argv)
    tracks = args.tracks or (["oval"] if args.smoke else list(TRACKS))
    runs = runs_dir(args, "tracking", Path("outputs/experiments/paper_baseline"))
    extra, tag = (list(SMOKE_WORLD), "-smoke") if args.smoke else ([], "")
    world = synthetic_config(compose().dataset.world)
    lane_width, dash_period = float(world.lane_width), float(world.dash_length + world.gap_length)
    rows, out = [], Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for track in tracks:
        t, summary, cloud = track_table(track, extra, runs, tag)
        t.round(6).to_csv(out / f"tracking_{track}.csv", index=False)
        plot_errors(track, t, lane_width, dash_period, out / f"tracking_errors_{track}.png")
        plot_map(track, t, cloud, out / f"tracking_map_{track}.png")
        rows.append(summarize_track(track, t, summary))
        print(f"{track:10s} success {summary['success_rate']:.1%}  ATE {summary['ate_m']:.3f} m", flush=True)
    table = pd.DataFrame(rows)
    write_table(table, out, "tracking_summary", command("tracking.py", args), notes=NOTES)
    print(table.to_markdown(index=False, floatfmt=".3g"))


NOTES = (
    "Default configuration (the faithful paper localizer), one lap per track at 30 fps. Success: position error < 0.10 m "
    "and heading error < 5°; lane flip: |lateral error| within 0.5 lane widths of one lane width (0.30 m); orientation "
    "error: |heading error| > 5°."
)


if __name__ == "__main__":
    main()
