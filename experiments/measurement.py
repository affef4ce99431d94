"""The measurement floor: one registration started from the true pose on every frame.

No localizer can be more accurate than the lane cloud it registers. For camera wobble amplitudes of
0, 0.5, 1, 1.5 and 2° (pitch and roll) on every built-in track, each frame is registered once from
its true pose: the paper's ICP (K = 1, camera.yaml's mount), the robust tracker's likelihood-field
registration with camera.yaml's mount, and the same with the per-frame pitch / roll estimated
jointly: in the directions the frame pins apart from the pose (the others stay at camera.yaml's; the
rule of `extractor.mount=estimated` for the paper's localizer), in every direction, and in every
direction under the mount prior the robust tracker carries from frame to frame (the last estimate,
with the spread and rate measured so far); and that last as the tracker registers, where the frame's
real cost leaves a direction free, with the markings' part along it dropped (solution remapping).
Recordings are whole laps at 3 fps (about 100 frames spread around each lap). Then the robust tracker
itself on whole laps at 10 fps with the wobble at 0, 0.7 and 1.5°, with odometry and with constant
velocity: does its success hold when the camera wobbles?
Writes results/measurement.md, measurement_tracker.md and measurement.png.

    python experiments/measurement.py            # about 10 minutes on 2 cores
    python experiments/measurement.py --smoke    # 2 amplitudes, 12 frames, one track
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, TRACKS, command, parser, run_cached, runs_dir, save_figure, write_table

from lanebench.config import compose
from lanebench.features.onboard import OnboardExtractor
from lanebench.metrics import SuccessCriteria, frame_errors
from lanebench.pipeline import Pipeline, build_pipeline
from lanebench.registration.field import Prior, weak_pose_information

AMPLITUDES = (0.0, 0.5, 1.0, 1.5, 2.0)
TRACKER_AMPLITUDES = (0.0, 0.7, 1.5)
MOTIONS = ("odometry", "constant_velocity")
REPEATS = 3
STRICT = SuccessCriteria(position_m=0.05, heading_deg=2.0)
STRICT_OVERRIDES = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
UNSEEN = (
    "trefoil",
    "teardrop",
)  # trefoil: after the robust tracker (but seen while the mount prior was built); teardrop: after both
PINNED = "field, mount estimated (directions the frame pins)"  # MountEstimator's rule (the paper's extractor.mount=estimated)
EVERY = "field, mount estimated (every direction)"
FILTERED = "field, mount estimated (every direction, filtered over frames)"  # the robust tracker's mount prior
REMAPPED = "field, the tracker's registration (filtered mount, a free direction left to the prior)"
BAND = "field, the tracker's registration, paint band (localizer.paint_band=true)"  # offsets within the paint: no misfit
RESIDUALS = {"width as noise": (), "paint band": ("localizer.paint_band=true",)}  # the tracker laps' residual models


def floor(track: str, wobble: float, world: tuple[str, ...]) -> list[dict]:
    """Per-method rows of one recording: errors of one registration from the true pose per frame."""
    cfg = compose(
        ["dataset=synthetic", f"dataset.world.track={track}", f"dataset.world.wobble_deg={wobble}", *world, "localizer=robust"]
    )
    pipe = build_pipeline(cfg)
    rec = pipe.recording
    truth_mount = pd.read_csv(rec.root / rec.extra["truth"]["mount_wobble"])
    paper = pipe.localizer(n_initial=1)
    paper_features = paper_extractor(pipe)
    estimating = pipe.robust(mount="estimated")
    methods = {  # name: (registration, which mount directions are estimated, solution remapping)
        "field, mount fixed": (pipe.robust(mount="fixed"), "none", False),
        PINNED: (estimating, "pinned", False),
        EVERY: (estimating, "all", False),
        FILTERED: (pipe.robust(mount="estimated"), "filtered", False),
        REMAPPED: (pipe.robust(mount="estimated"), "filtered", True),
        BAND: (pipe.robust(mount="estimated", paint_band=True), "filtered", True),
    }
    last_t: float | None = None
    lw = float(pipe.lane_width)
    weak = weak_pose_information(lw)
    poses: dict[str, list[np.ndarray]] = {"paper ICP (K=1), mount fixed": [], **{k: [] for k in methods}}
    times: dict[str, list[float]] = {k: [] for k in poses}
    pitch_err: dict[str, list[float]] = {k: [] for k in methods}
    flat: dict[str, list[bool]] = {k: [] for k in methods}  # the markings leave some direction free (a single arc)
    for i in range(len(rec)):
        gt = rec.groundtruth.pose(i)
        image = rec.image(i)
        feats = pipe.extractor.extract(image)
        source = paper_features.extract(image).points
        t0 = time.perf_counter()
        poses["paper ICP (K=1), mount fixed"].append(paper.step(i, source, gt).pose)
        times["paper ICP (K=1), mount fixed"].append(time.perf_counter() - t0)
        t = float(rec.timestamps[i])
        dt, last_t = (0.0 if last_t is None else t - last_t), t
        for name, (loc, directions, remap) in methods.items():
            pts, cls, _ = loc.measurement(feats, gt)
            lever = float(np.sqrt(np.mean(np.sum(pts**2, axis=1)))) if len(pts) else 1.0
            prior = loc.registration_prior(gt)
            if directions == "filtered":  # the mount prior the tracker carries: last frames' estimate, measured spread
                mount_mean, mount_var = loc.mount_filter.prior(dt)
                prior = Prior.of(np.r_[gt, mount_mean], weak, mount_var)
            elapsed = []
            for _ in range(REPEATS):  # one core shared with other work: the median of a few repeats
                t0 = time.perf_counter()
                seen = None
                if directions == "pinned":
                    seen = loc.field.observable_mount(pts, cls, prior.mean, weak)
                elif directions == "filtered":
                    seen = loc.observable_mount(pts, cls, prior.mean)
                free = directions == "all" or (seen is not None and seen.any)
                fit, std, _ = loc.field.fit_remapped(
                    pts, cls, prior.mean, prior, lever, remap=remap, free_mount=free, observable=seen
                )
                if directions == "filtered":  # the tracker's test of what this frame pins, for the measured spread
                    pinned = loc.field.observable_mount(pts, cls, fit.state, weak)
                elapsed.append(time.perf_counter() - t0)
            if directions == "filtered":
                loc.mount_filter.update_from(prior, fit, seen, pinned)
            times[name].append(float(np.median(elapsed)))
            poses[name].append(fit.pose)
            flat[name].append(std > loc.lanemap.stats.marking_width)
            pitch_err[name].append(abs(np.degrees(fit.mount[0]) - truth_mount.pitch_offset_deg[i]))
    out = []
    gts = rec.groundtruth.poses
    for name, p in poses.items():
        e = frame_errors(np.array(p), gts, lw, STRICT)
        degenerate = np.array(flat.get(name, np.zeros(len(e), bool)))
        out.append(
            {
                "track": track,
                "wobble deg": wobble,
                "method": name,
                "frames": len(e),
                "success": float(e.success.mean()),
                "lateral med mm": 1e3 * float(e.lateral_error_m.abs().median()),
                "longitudinal med mm": 1e3 * float(e.longitudinal_error_m.abs().median()),
                "heading med deg": float(e.heading_error_deg.abs().median()),
                "pitch err med deg": float(np.median(pitch_err[name])) if name in pitch_err else np.nan,
                "degenerate share": float(degenerate.mean()) if name in flat else np.nan,
                "success where pinned": float(e.success[~degenerate].mean()) if name in flat and (~degenerate).any() else np.nan,
                "ms per registration": 1e3 * float(np.median(times[name])),
            }
        )
    return out


def paper_extractor(pipe: Pipeline) -> OnboardExtractor:
    """The paper's onboard extractor (with its polynomial band) beside the robust tracker's."""
    s = pipe.extractor.settings
    return OnboardExtractor(pipe.extractor.bev, replace(s, polyfit=replace(s.polyfit, enabled=True)))


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/measurement").parse_args(argv)
    tracks = TRACKS[:1] if args.smoke else (*TRACKS, *UNSEEN)
    amplitudes = (0.0, 1.5) if args.smoke else AMPLITUDES
    world = ("dataset.world.fps=3", "dataset.world.n_frames=12") if args.smoke else ("dataset.world.fps=3",)
    rows = []
    for track in tracks:
        for w in amplitudes:
            rows += floor(track, w, world)
            print(pd.DataFrame(rows[-7:])[["track", "wobble deg", "method", "success"]].to_string(header=False), flush=True)
    table = pd.DataFrame(rows)
    fixed = table[table.method == "field, mount fixed"].set_index(["track", "wobble deg"])["ms per registration"]
    cost = {
        m: float((table[table.method == m].set_index(["track", "wobble deg"])["ms per registration"] - fixed).median())
        for m in (PINNED, FILTERED)
    }
    notes = (
        "One registration from the true pose on every frame; success = position error < 5 cm and heading error < 2°; "
        "`trefoil` and `teardrop` were added after the mount estimation was developed. "
        "`filtered over frames`: the mount's prior is the robust tracker's, carried from frame to frame with its "
        "measured spread and rate (the pose prior stays weak). `degenerate share`: frames whose real cost leaves some "
        "direction free by more than a marking width (FieldRegistration.weakest: a single arc in view, whose slide "
        "only a motion prior can give; the trackers take it from theirs); `success where pinned`: the other frames. "
        "`the tracker's registration`: as `filtered over frames`, and where the real cost leaves a direction free the "
        "frame is refit with the markings' part along it dropped (Zhang's solution remapping, as the robust tracker and "
        "the particle filter do): along that direction the pose is the prior's, here the true pose, so its success "
        "is the floor of the directions the markings do constrain. `paint band`: the same with a point's offset "
        "within a quarter marking width of its centreline taken as the paint's own width, no misfit "
        "(`localizer.paint_band=true`: the width-as-noise model rewards a state that narrows the band, README). "
        "`ms per registration` includes the probe of the "
        "weakest direction. "
        "Estimating pitch and roll costs "
        f"{cost[FILTERED]:.2f} ms per frame over the fixed-mount registration the robust tracker's way, "
        f"{cost[PINNED]:.2f} ms the paper estimator's way (directions the frame pins); median over recordings of "
        f"the median of {REPEATS} repeats, one core, the machine shared with other work."
    )
    write_table(table, args.out, "measurement", command("measurement.py", args), notes)
    plot(table, args.out / "measurement.png")
    tracker = tracker_rows(args, tracks, world[1:] if args.smoke else ())
    tracker_notes = (
        "The robust tracker (`localizer=robust`, mount estimated) on whole laps at 10 fps: success = position error "
        "< 5 cm and heading error < 2° at each wobble amplitude of pitch and roll, and the drop from no wobble to ±1.5°. "
        "`trefoil` was added after the robust tracker was developed, but the measured mount prior was checked on it; "
        "`teardrop` was added after both: the generalisation check."
    )
    write_table(tracker, args.out, "measurement_tracker", command("measurement.py", args), tracker_notes)


def tracker_rows(args: argparse.Namespace, tracks: Sequence[str], world: tuple[str, ...]) -> pd.DataFrame:
    """Success of the robust tracker per residual model, track and motion model at each wobble amplitude (10 fps laps)."""
    runs = runs_dir(args, "measurement")
    rows = []
    for (residuals, extra), track, motion in itertools.product(RESIDUALS.items(), tracks, MOTIONS):
        row: dict = {"track": track, "unseen": track in UNSEEN, "motion": motion, "residuals": residuals}
        for w in TRACKER_AMPLITUDES:
            overrides = [
                "dataset=synthetic",
                f"dataset.world.track={track}",
                "dataset.world.fps=10",
                f"dataset.world.wobble_deg={w}",
                *world,
                "localizer=robust",
                f"localizer.motion={motion}",
                *extra,
                *STRICT_OVERRIDES,
                *QUIET,
            ]
            name = f"{track}-{motion}-wobble{w:g}" + ("-band" if extra else "")
            summary, _ = run_cached(overrides, runs / "tracker" / name)
            row[f"success wobble {w:g}"] = summary["success_rate"]
            row[f"pitch err med deg, wobble {w:g}"] = summary.get("pitch_error_deg_median", np.nan)
        row["drop 0 -> 1.5 (points)"] = 100 * (row["success wobble 0"] - row["success wobble 1.5"])
        rows.append(row)
        print(pd.DataFrame(rows[-1:]).to_string(header=False), flush=True)
    return pd.DataFrame(rows)


def plot(table: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for method, style in zip(table.method.unique(), ("-o", "--s", "-^", ":v", "-.D", "-x", "-*"), strict=False):
        sub = table[table.method == method].groupby("wobble deg")
        axes[0].plot(sub["success"].min(), style, label=method)
        axes[1].plot(sub["heading med deg"].max(), style, label=method)
    axes[0].set(xlabel="wobble amplitude (deg)", ylabel="frames within 5 cm / 2° (worst track)", ylim=(0, 1.02))
    axes[1].set(xlabel="wobble amplitude (deg)", ylabel="median heading error, deg (worst track)")
    axes[0].axhline(0.99, color="k", lw=0.8, ls="--")
    axes[0].legend(fontsize=8)
    save_figure(fig, path)


if __name__ == "__main__":
    main()
