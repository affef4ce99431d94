"""The robust tracker beside the paper's localizer: whole laps of every built-in track at 30 and 10 fps.

Variants per track and frame rate: the faithful paper localizer (results/paper_baseline.md has the
paper with odometry too), the robust tracker and the particle filter (`localizer=pf`), each with
odometry and with constant velocity (no odometry).
Success here is the issue's bar: position error < 5 cm and heading error < 2°. `trefoil` is a track shape added after the robust
tracker was developed (a check of generalisation, reported apart). An ablation on one track switches
each part of the robust tracker off in turn, another the particle filter's. Writes results/robust.md,
robust_ablation.md, pf_ablation.md and robust.png.

    python experiments/robust.py            # full laps (about 20 minutes on 2 cores)
    python experiments/robust.py --smoke    # 30-frame recordings, a minute
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, command, parser, run_cached, runs_dir, save_figure, slug, write_table

TRACKS = ("oval", "kidney", "rectangle")
UNSEEN = ("trefoil",)
STRICT = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
VARIANTS = {
    "paper (faithful)": ("localizer=paper",),
    "robust, odometry": ("localizer=robust", "localizer.motion=odometry"),
    "robust, constant velocity": ("localizer=robust", "localizer.motion=constant_velocity"),
    "pf, odometry": ("localizer=pf", "localizer.motion=odometry"),
    "pf, constant velocity": ("localizer=pf", "localizer.motion=constant_velocity"),
}
ABLATIONS = {
    "robust (all parts)": (),
    "- motion prior (motion=none)": ("localizer.motion=none",),
    "- solid/dashed classes": ("localizer.class_aware=false",),
    "- map cleaning": ("localizer.clean_map=false",),
    "- dash-period candidates": ("localizer.dash_candidates=false",),
    "- posterior selection (best fit wins)": ("localizer.selection=likelihood",),
    "- fusion (registration alone)": ("localizer.fusion=false",),
    "- remapping (the markings' flat directions fused too)": ("localizer.remap=false",),
    "- mount estimation (camera.yaml pitch)": ("localizer.mount=fixed",),
    "- every marking blob (the paper's polynomial band instead)": ("localizer.polyfit=true",),
}

PF_ABLATIONS = {
    "pf (all parts)": (),
    "- random injection": ("localizer.injection=false",),
    "- local refinement (the particles' mode mean reported)": ("localizer.refine=false",),
    "- mount estimation (camera.yaml pitch)": ("localizer.mount=fixed",),
}


def row(summary: dict, table: pd.DataFrame) -> dict:
    """The table's numbers of one run."""
    ms = table["time_total_ms"].median()
    return {
        "frames": summary["n_frames"],
        "success": summary["success_rate"],
        "lateral med mm": 1e3 * summary["lateral_error_m_median"],
        "longitudinal med mm": 1e3 * summary["longitudinal_error_m_median"],
        "heading med deg": summary["heading_error_deg_median"],
        "flip frames": summary["lane_flips"],
        "ok share": summary["frames_ok"] / summary["n_frames"],
        "false confidence": summary["false_confidence_rate"],
        "NEES": summary.get("nees_mean", np.nan),
        "pitch err med deg": summary.get("pitch_error_deg_median", np.nan),
        "NaN poses": int(table[["x", "y", "yaw"]].isna().any(axis=1).sum()),
        "ms/frame": ms,
        "fps (1 core)": 1e3 / ms,
        "particles med": summary.get("particles_median", np.nan),
    }


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/robust").parse_args(argv)
    runs = runs_dir(args, "robust")
    world = ("dataset.world.n_frames=30",) if args.smoke else ()
    rates = (10.0,) if args.smoke else (30.0, 10.0)
    tracks = (TRACKS[0], *UNSEEN) if args.smoke else TRACKS + UNSEEN
    ablations = dict(list(ABLATIONS.items())[:3]) if args.smoke else ABLATIONS
    rows = []
    for track in tracks:
        for fps in rates:
            for name, overrides in VARIANTS.items():
                base = ("dataset=synthetic", f"dataset.world.track={track}", f"dataset.world.fps={fps:g}", *world)
                out = runs / f"{track}-{fps:g}fps" / slug(name)
                summary, table = run_cached([*base, *overrides, *STRICT, *QUIET], out)
                rows.append({"track": track, "unseen": track in UNSEEN, "fps": fps, "variant": name, **row(summary, table)})
                r = rows[-1]
                print(f"{track:9s} {fps:4.0f} fps {name:28s} success {r['success']:.3f} {r['ms/frame']:.1f} ms/frame", flush=True)
    table = pd.DataFrame(rows)
    paper_ms = table[table.variant == "paper (faithful)"].set_index(["track", "fps"])["ms/frame"]
    table["time vs paper"] = [r["ms/frame"] / paper_ms[(r["track"], r["fps"])] for _, r in table.iterrows()]
    notes = (
        "Success: position error < 5 cm and heading error < 2° (the issue's bar; the README's default bar is 10 cm / 5°). "
        "False confidence: frames reported `ok` more than 10 cm off. NEES: mean normalised estimation error squared of "
        "the reported 3x3 covariance (3 when honest). ms/frame: median wall time of BEV + extraction + localization per "
        "frame on one core while other work shared the machine (compare within a row group). "
        f"`{', '.join(UNSEEN)}` was added after development: the generalisation check."
    )
    write_table(table, args.out, "robust", command("robust.py", args), notes)

    ablation = []
    track, fps = ("kidney", 10.0)
    for name, overrides in ablations.items():
        base = ("dataset=synthetic", f"dataset.world.track={track}", f"dataset.world.fps={fps:g}", *world)
        out = runs / "ablation" / slug(name)
        robust = ("localizer=robust", "localizer.motion=constant_velocity")
        summary, tbl = run_cached([*base, *robust, *overrides, *STRICT, *QUIET], out)
        ablation.append({"variant": name, **row(summary, tbl)})
    abl = pd.DataFrame(ablation)
    write_table(
        abl,
        args.out,
        "robust_ablation",
        command("robust.py", args),
        f"Each part of the robust tracker switched off in turn ({track}, {fps:g} fps, constant velocity, no odometry).",
    )
    pf_rows = []
    track, fps = ("trefoil", 30.0)  # the unseen track, whose weak stretch tests the injection
    for name, overrides in (dict(list(PF_ABLATIONS.items())[:2]) if args.smoke else PF_ABLATIONS).items():
        base = ("dataset=synthetic", f"dataset.world.track={track}", f"dataset.world.fps={fps:g}", *world)
        out = runs / "pf_ablation" / slug(name)
        summary, tbl = run_cached([*base, "localizer=pf", "localizer.motion=odometry", *overrides, *STRICT, *QUIET], out)
        pf_rows.append({"variant": name, **row(summary, tbl), "injected": summary.get("injected_particles", 0)})
    write_table(
        pd.DataFrame(pf_rows),
        args.out,
        "pf_ablation",
        command("robust.py", args),
        f"Parts of the particle filter switched off in turn ({track}, {fps:g} fps, odometry).",
    )
    plot(table, args.out / "robust.png")


def plot(table: pd.DataFrame, path: Path) -> None:
    """Success per track, frame rate and variant."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), sharey=True)
    for ax, fps in zip(axes, sorted(table.fps.unique(), reverse=True), strict=False):
        sub = table[table.fps == fps]
        tracks = list(dict.fromkeys(sub.track))
        width = 0.8 / len(VARIANTS)
        for k, name in enumerate(VARIANTS):
            vals = [sub[(sub.track == t) & (sub.variant == name)]["success"].iloc[0] for t in tracks]
            ax.bar(np.arange(len(tracks)) + (k - len(VARIANTS) / 2 + 0.5) * width, vals, width, label=name)
        ax.set_xticks(np.arange(len(tracks)), [t + (" (unseen)" if t in UNSEEN else "") for t in tracks])
        ax.axhline(0.99, color="k", lw=0.8, ls="--")
        ax.set_title(f"{fps:g} fps: frames within 5 cm / 2°")
        ax.set_ylim(0, 1.02)
    axes[0].legend(fontsize=8, loc="lower left")
    save_figure(fig, path)


if __name__ == "__main__":
    main()
