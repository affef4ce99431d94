"""First-frame initial-pose study (the paper's Figs. 7-8), and whether lowest NN RMSE picks the truly best pose.

For the first frame of each built-in track, ICP (the configured backend, the paper's 4 m ROI around the
true pose) runs from every pose of a grid around the true pose (forward, left in ±0.3 m, yaw in ±15°).
It answers: how NN RMSE (map px) and true pose error are distributed over the starts; what the best and
worst alignments look like (drawn as the paper draws them: initial position red, aligned features white,
reference map black); and the question the paper could not ask — does the lowest RMSE pick the truly best
pose? (rank correlation of RMSE with true error; true error of the lowest-RMSE start vs the oracle's; and,
for K starts drawn from the grid, how often the lowest-RMSE pick succeeds vs how often any start does).

Regenerates results/first_frame*.{csv,md,png} (about a minute; recordings are cached):

    python experiments/first_frame.py
    python experiments/first_frame.py --smoke --out /tmp/smoke      # 27 starts, oval only, tiny recording
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from common import (
    QUIET,
    SMOKE_WORLD,
    TRACKS,
    candidate_errors,
    command,
    parser,
    save_figure,
    write_table,
)
from matplotlib.lines import Line2D
from scipy.stats import spearmanr

from lanebench.config import compose
from lanebench.features.segment import voxel_downsample
from lanebench.geometry import transform_points
from lanebench.pipeline import build_pipeline

OUTCOMES = ("success", "lane flip", "longitudinal slip", "heading only", "other")
OUTCOME_COLORS = dict(zip(OUTCOMES, ("tab:green", "tab:purple", "tab:orange", "tab:blue", "tab:red"), strict=True))
SUBSET_SIZES = (1, 3, 9, 27, 81)


def start_grid(half_xy: float, half_yaw_deg: float, n_xy: int, n_yaw: int) -> np.ndarray:
    """Mx3 (forward m, left m, yaw rad) offsets on a regular grid around the true pose (centre included)."""
    xy = np.linspace(-half_xy, half_xy, n_xy)
    yaw = np.radians(np.linspace(-half_yaw_deg, half_yaw_deg, n_yaw))
    return np.stack(np.meshgrid(xy, xy, yaw, indexing="ij"), axis=-1).reshape(-1, 3)


def outcome(row: pd.Series, heading_bound: float) -> str:
    """What kind of alignment a start converged to."""
    if row["success"]:
        return "success"
    if row["lane_flip"]:
        return "lane flip"
    if abs(row["lateral_error_m"]) < 0.05 and abs(row["heading_error_deg"]) < heading_bound:
        return "longitudinal slip"  # on the right lines, shifted along them (dash period)
    if row["position_error_m"] < 0.10:
        return "heading only"
    return "other"


def study_track(track: str, extra: Sequence[str], grid: np.ndarray) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """Per-start results on the first frame of a track, and the clouds needed to draw them."""
    cfg = compose([f"dataset.world.track={track}", *QUIET, *extra])
    pipe = build_pipeline(cfg)
    truth, source = pipe.truth(0), pipe.source(0)
    est = pipe.localizer(offsets=grid).step(0, source, truth)  # ROI around the approximate (= true) pose
    if not est.candidates:
        raise SystemExit(f"{track}: first frame not registrable ({est.status})")
    table = candidate_errors(pipe, est.candidates, truth)
    table.insert(0, "track", track)
    table.insert(1, "start_forward_m", grid[:, 0])
    table.insert(2, "start_left_m", grid[:, 1])
    table.insert(3, "start_yaw_deg", np.degrees(grid[:, 2]))
    table.insert(4, "start_offset_m", np.hypot(grid[:, 0], grid[:, 1]))
    table["outcome"] = [outcome(r, pipe.criteria.heading_deg) for _, r in table.iterrows()]
    clouds = {"source": source, "map": est.roi_points, "truth": truth, "starts": est.initial_guesses}
    return table, clouds


def oracle_index(t: pd.DataFrame) -> int:
    """The start with the truly best result: lowest position error, 1° of heading error counting as 1 cm."""
    return int((t["position_error_m"] + 0.01 * t["heading_error_deg"].abs()).idxmin())


def summarize_track(t: pd.DataFrame) -> dict[str, float | int | str | bool]:
    """Does the lowest RMSE pick the truly best start? One row per track."""
    pick = t.loc[t["nn_rmse_px"].idxmin()]
    worst = t.loc[t["nn_rmse_px"].idxmax()]
    oracle = t.loc[oracle_index(t)]
    rmse_rank = t["nn_rmse_px"].rank(method="min")
    rho_pos = spearmanr(t["nn_rmse_px"], t["position_error_m"]).statistic
    rho_head = spearmanr(t["nn_rmse_px"], t["heading_error_deg"].abs()).statistic
    return {
        "track": t["track"].iloc[0],
        "starts": len(t),
        "starts succeeding": float(t["success"].mean()),
        "RMSE px best": float(pick["nn_rmse_px"]),
        "RMSE px median": float(t["nn_rmse_px"].median()),
        "RMSE px worst": float(worst["nn_rmse_px"]),
        "worst pos err m": float(worst["position_error_m"]),
        "Spearman RMSE~pos err": float(rho_pos),
        "Spearman RMSE~|heading err|": float(rho_head),
        "lowest-RMSE pick succeeds": bool(pick["success"]),
        "pick pos err m": float(pick["position_error_m"]),
        "pick heading err deg": float(pick["heading_error_deg"]),
        "oracle pos err m": float(oracle["position_error_m"]),
        "oracle heading err deg": float(oracle["heading_error_deg"]),
        "oracle RMSE rank": int(rmse_rank[oracle.name]),
        "failures among 10 lowest RMSE": int((~t.nsmallest(10, "nn_rmse_px")["success"]).sum()),
    }


def selection_curve(t: pd.DataFrame, sizes: Sequence[int], draws: int, seed: int) -> pd.DataFrame:
    """For K starts drawn at random from the grid: P(lowest-RMSE pick succeeds) vs P(any start succeeds)."""
    rng = np.random.default_rng(seed)
    rmse, ok, err = t["nn_rmse_px"].to_numpy(), t["success"].to_numpy(), t["position_error_m"].to_numpy()
    rows = []
    for k in [*[s for s in sizes if s < len(t)], len(t)]:
        n_draws = 1 if k == len(t) else draws
        subsets = np.argsort(rng.random((n_draws, len(t))), axis=1)[:, :k]
        picked = subsets[np.arange(n_draws), np.argmin(rmse[subsets], axis=1)]
        rows.append(
            {
                "track": t["track"].iloc[0],
                "K": k,
                "draws": n_draws,
                "P(lowest-RMSE pick succeeds)": float(ok[picked].mean()),
                "P(some start succeeds)": float(ok[subsets].any(axis=1).mean()),
                "pick pos err m median": float(np.median(err[picked])),
                "oracle pos err m median": float(np.median(err[subsets].min(axis=1))),
            }
        )
    return pd.DataFrame(rows)


def plot_distribution(table: pd.DataFrame, path: Path) -> None:
    """Histogram of NN RMSE by outcome, and RMSE against true position error, per track."""
    tracks = list(dict.fromkeys(table["track"]))
    fig, axes = plt.subplots(2, len(tracks), figsize=(4.6 * len(tracks), 7.4), squeeze=False)
    for j, track in enumerate(tracks):
        t = table[table["track"] == track]
        bins = np.linspace(0, t["nn_rmse_px"].max() * 1.02, 30)
        ax = axes[0, j]
        stacks = [t.loc[t["outcome"] == o, "nn_rmse_px"] for o in OUTCOMES]
        ax.hist(stacks, bins=bins, stacked=True, color=[OUTCOME_COLORS[o] for o in OUTCOMES], label=list(OUTCOMES))
        ax.set(title=f"{track}: {len(t)} starts", xlabel="NN RMSE after ICP (map px)", ylabel="starts")
        ax = axes[1, j]
        for o in OUTCOMES:
            s = t[t["outcome"] == o]
            ax.scatter(s["nn_rmse_px"], s["position_error_m"], s=9, color=OUTCOME_COLORS[o], alpha=0.7, lw=0)
        pick = t.loc[t["nn_rmse_px"].idxmin()]
        best = t.loc[oracle_index(t)]
        ax.scatter(pick["nn_rmse_px"], pick["position_error_m"], s=90, fc="none", ec="k", lw=1.5, label="lowest RMSE")
        ax.scatter(best["nn_rmse_px"], best["position_error_m"], s=110, marker="*", color="gold", edgecolor="k", label="oracle")
        rho = spearmanr(t["nn_rmse_px"], t["position_error_m"]).statistic
        ax.text(0.97, 0.04, f"Spearman ρ = {rho:.2f}", transform=ax.transAxes, ha="right", va="bottom")
        ax.axhline(0.10, color="0.4", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set(xlabel="NN RMSE after ICP (map px, log scale)", ylabel="true position error (m)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[1, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle("First frame: ICP from a grid of initial poses (±0.3 m, ±15°) around the true pose", y=1.0)
    fig.tight_layout()
    save_figure(fig, path)


def plot_selection(curve: pd.DataFrame, path: Path) -> None:
    """P(lowest-RMSE pick succeeds) and P(some start succeeds) against K."""
    fig, ax = plt.subplots(figsize=(8.6, 4.0))
    for i, (track, c) in enumerate(curve.groupby("track", sort=False)):
        color = f"C{i}"
        ax.plot(c["K"], c["P(lowest-RMSE pick succeeds)"], "o-", color=color, label=f"{track}: lowest-RMSE pick")
        ax.plot(c["K"], c["P(some start succeeds)"], "s--", color=color, alpha=0.6, label=f"{track}: some start (oracle)")
    ax.set_xscale("log")
    ax.set(xlabel="K initial poses drawn from the grid", ylabel="probability of a successful pose", ylim=(-0.03, 1.03))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    ax.set_title("First frame: does lowest NN RMSE pick a correct start?", fontsize=10)
    save_figure(fig, path)


def alignment_layers(t: pd.DataFrame, clouds: dict[str, np.ndarray], margin: float = 0.25, voxel: float = 0.01) -> pd.DataFrame:
    """The points of the best / worst alignment figure (world metres, thinned to `voxel`): the map around
    both panels' clouds, and the source at its initial and aligned pose."""
    source = voxel_downsample(clouds["source"], voxel)
    rows = []
    for label, idx in (("best", t["nn_rmse_px"].idxmin()), ("worst", t["nn_rmse_px"].idxmax())):
        r = t.loc[idx]
        start = clouds["starts"][t.index.get_loc(idx)]
        for layer, pose in (("initial", start), ("aligned", np.array([r["x"], r["y"], r["yaw"]]))):
            p = transform_points(pose, source)
            rows.append(pd.DataFrame({"panel": label, "layer": layer, "x": p[:, 0], "y": p[:, 1]}))
            rows.append(pd.DataFrame({"panel": label, "layer": f"{layer} pose", "x": [pose[0]], "y": [pose[1]]}))
    truth = clouds["truth"]
    rows.append(pd.DataFrame({"panel": "both", "layer": "true pose", "x": [truth[0]], "y": [truth[1]]}))
    pts = pd.concat(rows)
    lo, hi = pts[["x", "y"]].min().to_numpy() - margin, pts[["x", "y"]].max().to_numpy() + margin
    m = voxel_downsample(clouds["map"], voxel)
    m = m[np.all((m >= lo) & (m <= hi), axis=1)]
    return pd.concat([pd.DataFrame({"panel": "both", "layer": "map", "x": m[:, 0], "y": m[:, 1]}), pts]).round(3)


def plot_alignment(layers: pd.DataFrame, t: pd.DataFrame, path: Path) -> None:
    """Best and worst first-frame alignment, drawn like the paper's Figs. 7 and 8 (plus the vehicle positions)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), sharex=True, sharey=True, layout="constrained")
    m = layers[layers["layer"] == "map"]
    truth = layers[layers["layer"] == "true pose"].iloc[0]
    for ax, (label, idx) in zip(axes, (("best", t["nn_rmse_px"].idxmin()), ("worst", t["nn_rmse_px"].idxmax())), strict=True):
        r = t.loc[idx]
        ax.set_facecolor("#9a9a9a")
        ax.scatter(m["x"], m["y"], s=1.5, color="black", lw=0, rasterized=True)
        for layer, color in (("initial", "red"), ("aligned", "white")):
            p = layers[(layers["panel"] == label) & (layers["layer"] == layer)]
            ax.scatter(p["x"], p["y"], s=1.5, color=color, lw=0, rasterized=True)
            pose = layers[(layers["panel"] == label) & (layers["layer"] == f"{layer} pose")].iloc[0]
            ax.plot(pose["x"], pose["y"], "x", color=color, ms=9, mew=2)
        ax.plot(truth["x"], truth["y"], "+", color="deepskyblue", ms=13, mew=2)
        ax.set_aspect("equal")
        ax.set_title(
            f"{label.upper()} of {len(t)}: NN RMSE {r['nn_rmse_px']:.2f} px\n"
            f"start ({r['start_forward_m']:+.2f} m fwd, {r['start_left_m']:+.2f} m left, {r['start_yaw_deg']:+.0f}°)  →  "
            f"error {100 * r['position_error_m']:.1f} cm, {r['heading_error_deg']:+.1f}° ({r['outcome']})",
            fontsize=9,
        )
        ax.set(xlabel="x (m)", ylabel="y (m)")
    handles = [Line2D([], [], ls="", marker="s", color=c, ms=6) for c in ("black", "red", "white")]
    handles += [Line2D([], [], ls="", marker="x", color=c, ms=7, mew=2) for c in ("red", "white")]
    handles.append(Line2D([], [], ls="", marker="+", color="deepskyblue", ms=10, mew=2))
    labels = ["reference map", "initial position (features)", "aligned features", "initial vehicle position"]
    labels += ["estimated vehicle position", "true vehicle position"]
    axes[0].legend(handles, labels, loc="best", fontsize=7.5, facecolor="#9a9a9a", framealpha=0.9)
    fig.suptitle(f"{t['track'].iloc[0]}, first frame: initial position (red), aligned features (white), reference map (black)")
    save_figure(fig, path, dpi=100)


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "(none: single-frame registrations)")
    p.add_argument("--tracks", nargs="+", default=None, choices=TRACKS, help="default: all (oval with --smoke)")
    p.add_argument("--draws", type=int, default=2000, help="random K-subsets per K for the selection curve")
    args: argparse.Namespace = p.parse_args(argv)
    tracks = args.tracks or (["oval"] if args.smoke else list(TRACKS))
    grid = start_grid(0.3, 15.0, 3, 3) if args.smoke else start_grid(0.3, 15.0, 7, 7)
    extra = list(SMOKE_WORLD) if args.smoke else []
    draws = 200 if args.smoke else args.draws
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    tables, summaries, curves = [], [], []
    for track in tracks:
        t, clouds = study_track(track, extra, grid)
        layers = alignment_layers(t, clouds)
        layers.to_csv(out / f"first_frame_alignment_{track}.csv", index=False)
        plot_alignment(layers, t, out / f"first_frame_alignment_{track}.png")
        tables.append(t)
        summaries.append(summarize_track(t))
        curves.append(selection_curve(t, SUBSET_SIZES, draws, seed=0))
        s = summaries[-1]
        print(
            f"{track:10s} RMSE best {s['RMSE px best']:.2f} px / worst {s['RMSE px worst']:.2f} px; "
            f"{s['starts succeeding']:.0%} of starts succeed; Spearman {s['Spearman RMSE~pos err']:.2f}; "
            f"pick err {s['pick pos err m']:.3f} m vs oracle {s['oracle pos err m']:.3f} m",
            flush=True,
        )
    table, curve = pd.concat(tables, ignore_index=True), pd.concat(curves, ignore_index=True)
    regen = command("first_frame.py", args)
    table.round(6).to_csv(out / "first_frame.csv", index=False)
    write_table(pd.DataFrame(summaries), out, "first_frame_summary", regen, notes=SUMMARY_NOTES)
    write_table(curve, out, "first_frame_selection", regen)
    plot_distribution(table, out / "first_frame_distribution.png")
    plot_selection(curve, out / "first_frame_selection.png")
    print(pd.DataFrame(summaries).to_markdown(index=False, floatfmt=".3g"))


SUMMARY_NOTES = (
    "First frame of each track; ICP from every start of the grid (forward, left in ±0.3 m, yaw in ±15°), ROI 4 m around "
    "the true pose. Success: position error < 0.10 m and heading error < 5°. Oracle: the start with the lowest true error. "
    "Oracle RMSE rank: where the truly best result sits when the starts are sorted by NN RMSE (1 = the pick); "
    "1° of heading error counts as 1 cm in picking the oracle."
)


if __name__ == "__main__":
    main()
