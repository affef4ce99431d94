"""Global initialisation and kidnapped-vehicle recovery of the robust tracker on every built-in track.

Starts: the robust tracker with `init=global` (no pose at all) from start frames spread over the lap,
with odometry and with constant velocity, each for a short run. Per start: the frame of the first fix
(status ok / degenerate), whether it was correct (< 5 cm, < 2°), the first correct fix within 10 frames,
false confidence (a frame claimed ok / degenerate more than 10 cm off), and whether the global search of
the first frame kept the true pose among its hypotheses (its recall). Kidnap: recordings spliced by
`lanebench.splice` (the camera jumps a third of a lap on, odometry keeps counting), the tracker started at the
true pose with odometry: frames until the jump is flagged (lost / searching), until a correct fix again.
`trefoil` was not seen in development. Writes results/global.md, global.csv, global_kidnap.csv, global.png.

    python experiments/global.py            # 20 starts and 20 kidnaps per track (long)
    python experiments/global.py --starts 6 --kidnaps 6 --frames 30   # the reduced run
    python experiments/global.py --tracks oval kidney --out /tmp/part   # some tracks' runs, tabled by a later full call
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import command, parser, runs_dir, save_figure, spread_frames

from lanebench.config import compose, config_fingerprint
from lanebench.geometry import relative, wrap_angle
from lanebench.localizers import FrameInput
from lanebench.localizers.hypotheses import HypothesisSet
from lanebench.pipeline import Pipeline, build_pipeline
from lanebench.recording import Recording, load_recording
from lanebench.splice import splice_recording

TRACKS = ("oval", "kidney", "rectangle")
UNSEEN = ("trefoil",)
MOTIONS = ("odometry", "constant_velocity")
FIXED = ("ok", "degenerate")
POSITION_M, HEADING_DEG = 0.05, 2.0  # the bar for a correct pose
FALSE_M = 0.10  # claimed but farther off than this: false confidence (metrics.success.false_confidence_m)
WITHIN = 10  # frames


def errors(pose: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.hypot(*(pose[:2] - truth[:2]))), float(abs(np.degrees(wrap_angle(pose[2] - truth[2]))))


def cached_drive(path: Path, pipe: Pipeline, *args: object) -> list[dict]:
    """`drive`, its rows kept in `path` (CSV) so that an interrupted experiment resumes: reused only beside a stamp
    of the same config and code (`config_fingerprint`; without it, a rerun after a code change reused old drives)."""
    stamp = path.with_suffix(".fingerprint")
    key = config_fingerprint(pipe.cfg)
    if path.is_file() and stamp.is_file() and stamp.read_text() == key:
        return pd.read_csv(path).to_dict("records")
    rows = drive(pipe, *args)  # type: ignore[arg-type]
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)
    stamp.write_text(key)
    return rows


def drive(pipe: Pipeline, rec: Recording, motion: str, frames: range, start: np.ndarray | None, cache: dict) -> list[dict]:
    """One run of the robust tracker over `frames` of `rec` (features cached by frame), one row per frame."""
    loc = pipe.robust(motion=motion)
    loc.start(start)
    rows = []
    for i in frames:
        if (rec.root, i) not in cache:
            cache[(rec.root, i)] = pipe.extractor.extract(rec.image(i))
        odo = relative(rec.odometry.pose(i - 1), rec.odometry.pose(i)) if i > frames[0] and rec.odometry is not None else None
        est = loc.update(FrameInput(i, float(rec.timestamps[i]), cache[(rec.root, i)], odo))
        truth = rec.groundtruth.pose(i)
        pos, head = errors(est.pose, truth)
        hyp = est.view.hypotheses
        near = np.inf
        if hyp is not None and len(hyp):
            near = float(np.min(np.hypot(hyp[:, 0] - truth[0], hyp[:, 1] - truth[1])))
        rows.append(
            {
                "frame": i,
                "status": est.status,
                "pos": pos,
                "head": head,
                "correct": pos < POSITION_M and head < HEADING_DEG,
                "hypotheses": len(hyp) if hyp is not None else 0,
                "truth_kept": near < POSITION_M,
                "ms": est.register_time_s * 1e3,
                "recoveries": loc.recoveries,
                "rival_alike": rival_alike(loc.search, truth),
            }
        )
    return rows


def rival_alike(search: HypothesisSet | None, truth: np.ndarray) -> bool:
    """Whether the most probable hypothesis not at the truth sees what the truth would: the map's paint in the two
    views differs by less than one dash missing (HypothesisSet.defect_cost), so no localizer could decide."""
    if search is None:
        return False
    rivals = [t for t in search.tracks if not all(np.less(errors(t.pose, truth), (POSITION_M, HEADING_DEG)))]
    if not rivals:
        return False
    return not search.tells_apart(truth, min(rivals, key=lambda t: t.excess).pose, search.defect_cost)


def first_fix(t: pd.DataFrame) -> tuple[np.ndarray, int]:
    """(per frame: a pose is claimed, the first such frame or -1) of one run's rows."""
    fixed = t.status.isin(FIXED).to_numpy()
    return fixed, int(np.argmax(fixed)) if fixed.any() else -1


def odometer(rec: Recording, frames: range) -> np.ndarray:
    """Metres driven along the ground truth from the first of `frames` to each of them."""
    truth = np.array([rec.groundtruth.pose(i)[:2] for i in frames])
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(truth, axis=0).T))]


def start_row(rows: list[dict]) -> dict:
    t = pd.DataFrame(rows)
    fixed, first = first_fix(t)
    good = (fixed & t.correct.to_numpy()).nonzero()[0]
    return {
        "first fix frame": first,
        "first fix correct": bool(first >= 0 and t.correct.iloc[first]),
        "correct within 10": bool(len(good) and good[0] < WITHIN),
        "correct by end": bool(len(good)),
        "false confidence frames": int((fixed & (t.pos > FALSE_M).to_numpy()).sum()),
        "truth among first hypotheses": bool(t.truth_kept.iloc[0]),
        # still searching after 10 frames: with the truth among the hypotheses left (the view is ambiguous), or without
        "ambiguous at 10": bool(len(t) >= WITHIN and t.status.iloc[WITHIN - 1] == "searching" and t.truth_kept.iloc[WITHIN - 1]),
        # ambiguous at 10 and the best rival's view indistinguishable from the truth's on the map (a true symmetry)
        "indistinguishable at 10": bool(
            len(t) >= WITHIN
            and t.status.iloc[WITHIN - 1] == "searching"
            and t.truth_kept.iloc[WITHIN - 1]
            and t.rival_alike.iloc[WITHIN - 1]
        ),
        "truth dropped by 10": bool(
            len(t) >= WITHIN and t.status.iloc[WITHIN - 1] == "searching" and not t.truth_kept.iloc[WITHIN - 1]
        ),
        "hypotheses at start": int(t.hypotheses.iloc[0]),
        "first frame ms": float(t.ms.iloc[0]),
        "searching ms/frame": float(t.ms[t.status == "searching"].iloc[1:].median())
        if (t.status == "searching").sum() > 1
        else np.nan,
    }


def long_row(rows: list[dict], driven: np.ndarray) -> dict:
    """A start driven until one hypothesis is left: where the first fix came (metres driven, `driven` per frame
    from the start), whether it was right, and how the rest of the drive went."""
    t = pd.DataFrame(rows)
    fixed, first = first_fix(t)
    after = t.iloc[first:] if first >= 0 else t.iloc[:0]
    return {
        "first fix frame": first,
        "first fix m": float(driven[first]) if first >= 0 else np.nan,
        "first fix correct": bool(first >= 0 and t.correct.iloc[first]),
        "false confidence frames": int((fixed & (t.pos > FALSE_M).to_numpy()).sum()),
        "correct after fix": float(after.correct.mean()) if len(after) else np.nan,
        "searches": int(t.recoveries.iloc[-1]),
    }


def kidnap_row(rows: list[dict], jump: int) -> dict:
    t = pd.DataFrame(rows).iloc[jump:].reset_index(drop=True)
    flagged = (~t.status.isin(FIXED)).to_numpy()
    good = (t.status.isin(FIXED) & t.correct).to_numpy() & (np.cumsum(flagged) > 0)  # correct again after the flag
    return {
        "flagged after frames": int(np.argmax(flagged)) if flagged.any() else -1,
        "recovered after frames": int(np.argmax(good)) if good.any() else -1,
        "recovered within 10": bool(good[:WITHIN].any()),
        "recovered by end": bool(good.any()),
        "false confidence frames": int((t.status.isin(FIXED) & (t.pos > FALSE_M)).sum()),
        "recoveries": int(t.recoveries.iloc[-1]),
    }


def kidnap_trials(pipe: Pipeline, runs: Path, track: str, trials: int, frames: int, suffix: str) -> list[dict]:
    """`trials` kidnaps on `track`'s recording: 20 frames tracked from the true pose with odometry, then the camera
    jumps a third of a lap on for `frames` frames while odometry keeps counting (spliced recordings under `runs`)."""
    rec, before, out = pipe.recording, 20, []
    for a in spread_frames(len(rec) - frames - 1 - before, trials):
        b = max((a + before + len(rec) // 3) % (len(rec) - frames - 1), 1)  # a third of a lap on (half is symmetric)
        folder = runs / f"{track}-{a}-{b}{suffix}"
        if not (folder / "dataset.yaml").is_file():
            splice_recording(rec.root, folder, (a, a + before), (b, b + frames))
        spliced = load_recording(folder)
        rows = cached_drive(folder / "rows.csv", pipe, spliced, "odometry", range(len(spliced)), spliced.initial_pose, {})
        driven = odometer(spliced, range(before, len(spliced)))
        r = kidnap_row(rows, before)
        r["recovered after m"] = float(driven[r["recovered after frames"]]) if r["recovered after frames"] >= 0 else np.nan
        out.append({"track": track, "unseen": track in UNSEEN, "from": a + before, "to": b, **r})
        print(
            f"{track:9s} kidnap {a + before:4d} -> {b:4d} ({frames} frames) flagged after {r['flagged after frames']} "
            f"recovered after {r['recovered after frames']}",
            flush=True,
        )
    return out


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/global")
    p.add_argument("--starts", type=int, default=20, help="start frames per track")
    p.add_argument("--kidnaps", type=int, default=20, help="kidnap trials per track")
    p.add_argument("--frames", type=int, default=40, help="frames per start / after each jump")
    p.add_argument("--long-starts", type=int, default=8, help="starts per track driven until one hypothesis is left")
    p.add_argument("--long-frames", type=int, default=300, help="frames of those drives and of the long kidnaps")
    p.add_argument("--long-kidnaps", type=int, default=8, help="kidnap trials per track driven --long-frames after the jump")
    p.add_argument("--tracks", nargs="+", default=None, help="only these tracks (their runs are kept for a later full run)")
    args = p.parse_args(argv)
    if args.smoke:
        args.starts, args.kidnaps, args.frames, args.long_starts, args.long_frames, args.long_kidnaps = 2, 2, 8, 1, 12, 1
    runs = runs_dir(args, "global")
    tracks = (TRACKS[0], *UNSEEN) if args.smoke else TRACKS + UNSEEN
    tracks = tuple(args.tracks) if args.tracks else tracks
    starts, kidnaps, longs, long_kidnaps = [], [], [], []
    for track in tracks:
        pipe = build_pipeline(compose(["localizer=robust", f"dataset.world.track={track}", "logging.progress=false"]))
        rec = pipe.recording
        n = len(rec) - args.frames - 1
        cache: dict = {}
        for motion in MOTIONS:
            for s in spread_frames(n, args.starts):
                path = runs / "starts" / f"{track}-{motion}-{s}-{args.frames}.csv"
                rows = cached_drive(path, pipe, rec, motion, range(s, s + args.frames), None, cache)
                starts.append({"track": track, "unseen": track in UNSEEN, "motion": motion, "start": s, **start_row(rows)})
                r = starts[-1]
                print(
                    f"{track:9s} {motion:17s} start {s:4d} first fix {r['first fix frame']:3d} "
                    f"correct within 10: {r['correct within 10']}",
                    flush=True,
                )
        for motion in MOTIONS:
            for s in spread_frames(len(rec) - args.long_frames - 1, args.long_starts):
                path = runs / "long" / f"{track}-{motion}-{s}-{args.long_frames}.csv"
                rows = cached_drive(path, pipe, rec, motion, range(s, s + args.long_frames), None, cache)
                driven = odometer(rec, range(s, s + args.long_frames))
                longs.append({"track": track, "unseen": track in UNSEEN, "motion": motion, "start": s, **long_row(rows, driven)})
                r = longs[-1]
                print(
                    f"{track:9s} {motion:17s} long start {s:4d} first fix {r['first fix m']:.2f} m "
                    f"correct: {r['first fix correct']}",
                    flush=True,
                )
        kidnaps += kidnap_trials(pipe, runs / "kidnap", track, args.kidnaps, args.frames, "")
        long_kidnaps += kidnap_trials(pipe, runs / "kidnap", track, args.long_kidnaps, args.long_frames, f"-{args.long_frames}")
    st, kd, lg, lk = pd.DataFrame(starts), pd.DataFrame(kidnaps), pd.DataFrame(longs), pd.DataFrame(long_kidnaps)
    args.out.mkdir(parents=True, exist_ok=True)
    st.to_csv(args.out / "global.csv", index=False)
    kd.to_csv(args.out / "global_kidnap.csv", index=False)
    lg.to_csv(args.out / "global_long.csv", index=False)
    lk.to_csv(args.out / "global_kidnap_long.csv", index=False)
    lksum = (
        lk.groupby("track", sort=False)
        .agg(
            trials=("from", "size"),
            recovered=("recovered after frames", lambda x: float((x >= 0).mean())),
            recovered_m_median=("recovered after m", "median"),
            recovered_m_max=("recovered after m", "max"),
            false_confidence_trials=("false confidence frames", lambda x: float((x > 0).mean())),
            searches_median=("recoveries", "median"),
        )
        .reset_index()
    )
    right = lg["first fix correct"].astype(bool)
    lg["first fix wrong"] = (lg["first fix frame"] >= 0) & ~right
    lg["correct after right fix"] = lg["correct after fix"].where(right)
    lsum = (
        lg.groupby(["track", "motion"], sort=False)
        .agg(
            starts=("start", "size"),
            fixed_correct=("first fix correct", "mean"),
            fixed_wrong=("first fix wrong", "mean"),
            never_fixed=("first fix frame", lambda x: float((x < 0).mean())),
            first_fix_m_median=("first fix m", "median"),
            first_fix_m_max=("first fix m", "max"),
            false_confidence_starts=("false confidence frames", lambda x: float((x > 0).mean())),
            correct_after_right_fix=("correct after right fix", "mean"),
        )
        .reset_index()
    )
    summary = (
        st.groupby(["track", "motion"], sort=False)
        .agg(
            starts=("start", "size"),
            correct_within_10=("correct within 10", "mean"),
            correct_by_end=("correct by end", "mean"),
            first_fix_correct=("first fix correct", "mean"),
            fixed_at_all=("first fix frame", lambda x: float((x >= 0).mean())),
            false_confidence_starts=("false confidence frames", lambda x: float((x > 0).mean())),
            truth_in_hypotheses=("truth among first hypotheses", "mean"),
            ambiguous_at_10=("ambiguous at 10", "mean"),
            indistinguishable_at_10=("indistinguishable at 10", "mean"),
            truth_dropped_by_10=("truth dropped by 10", "mean"),
            hypotheses_median=("hypotheses at start", "median"),
            first_frame_ms=("first frame ms", "median"),
            searching_ms=("searching ms/frame", "median"),
        )
        .reset_index()
    )
    ksum = (
        kd.groupby("track", sort=False)
        .agg(
            trials=("from", "size"),
            flagged=("flagged after frames", lambda x: float((x >= 0).mean())),
            flagged_median_frames=("flagged after frames", lambda x: float(np.median(x[x >= 0])) if (x >= 0).any() else np.nan),
            recovered_within_10=("recovered within 10", "mean"),
            recovered_by_end=("recovered by end", "mean"),
            false_confidence_trials=("false confidence frames", lambda x: float((x > 0).mean())),
        )
        .reset_index()
    )
    timing = args.out / "global_search_timing.md"
    notes = (
        f"{args.starts} start frames per track spread over the lap, {args.frames} frames each (30 fps, 0.5 m/s), "
        f"init=global; correct = < {POSITION_M * 100:.0f} cm and < {HEADING_DEG:g}°; false confidence = a frame "
        f"claimed ok / degenerate more than {FALSE_M * 100:.0f} cm off; truth in hypotheses = the first frame's "
        "search kept a hypothesis within 5 cm of the true pose; ambiguous at 10 = still searching at the 10th frame "
        "with the truth among the hypotheses left (rivals explain the view within the margin), indistinguishable at 10 = "
        "ambiguous at 10 and the map shows the most probable rival the same paint in view as the truth, give or take one "
        "dash (no localizer "
        "can decide: the oval's and rectangle's 180° turn, the trefoil's 120°, an arc or a dash-run), truth dropped by 10 = "
        "still searching without it. Times: wall ms on one core of a shared, loaded machine. "
        f"Kidnap: {args.kidnaps} trials per track, 20 frames tracked from the true pose with odometry, then the "
        f"camera jumps a third of a lap on ({args.frames} frames more) while odometry keeps counting. "
        f"Driven until one hypothesis is left: {args.long_starts} starts per track spread over the lap's first "
        f"{args.long_frames} frames short of its end, {args.long_frames} frames each (a lap is 830-960 frames, 14-16 m); "
        "first fix m = metres driven from the start to the first frame claimed ok / degenerate; correct after right fix = "
        "share of the frames from that fix on within 5 cm / 2°, over the starts whose first fix was right. "
        f"Kidnapped, driven on: {args.long_kidnaps} trials per track as above with {args.long_frames} frames after the "
        "jump; recovered m = metres driven after the jump to the first correct fix after the jump was flagged."
    )
    if args.starts < 20 or args.kidnaps < 20:
        notes += (
            f" Reduced run: {args.starts} starts and {args.kidnaps} kidnaps per track instead of the issue's 20 "
            "(hypothesis tracking costs about 100 ms a frame while many hypotheses live, on a shared machine)."
        )
    options = f"--starts {args.starts} --kidnaps {args.kidnaps} --frames {args.frames} "
    options += f"--long-starts {args.long_starts} --long-frames {args.long_frames} --long-kidnaps {args.long_kidnaps}"
    body = [
        f"Regenerate: `{command('global.py', args, options)}`",
        notes,
        "## Global initialisation",
        summary.to_markdown(index=False, floatfmt=".3g"),
        "## Driven until one hypothesis is left",
        lsum.to_markdown(index=False, floatfmt=".3g"),
        "## Kidnapped vehicle",
        ksum.to_markdown(index=False, floatfmt=".3g"),
        "## Kidnapped vehicle, driven on after the jump",
        lksum.to_markdown(index=False, floatfmt=".3g"),
    ]
    if timing.is_file():
        body += ["## One global search against the map area", timing.read_text()]
    (args.out / "global.md").write_text("\n\n".join(body) + "\n")
    plot(summary, ksum, lsum, args.out / "global.png")


def plot(summary: pd.DataFrame, ksum: pd.DataFrame, lsum: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(17, 3.8))
    tracks = list(dict.fromkeys(summary.track))
    x = np.arange(len(tracks))
    for k, motion in enumerate(MOTIONS):
        sub = summary[summary.motion == motion].set_index("track").reindex(tracks)
        axes[0].bar(x + (k - 0.5) * 0.4, sub.correct_by_end, 0.4, alpha=0.35, color=f"C{k}")
        axes[0].bar(
            x + (k - 0.5) * 0.4,
            sub.correct_within_10,
            0.4,
            color=f"C{k}",
            label=f"{motion}: within 10 frames (light: by the end)",
        )
    axes[0].set_xticks(x, [t + (" (unseen)" if t in UNSEEN else "") for t in tracks])
    axes[0].set_ylim(0, 1.02)
    axes[0].set_title("init=global: starts with a correct fix")
    axes[0].legend(fontsize=7)
    kt = list(ksum.track)
    axes[1].bar(np.arange(len(kt)) - 0.2, ksum.flagged, 0.4, label="jump flagged")
    axes[1].bar(np.arange(len(kt)) + 0.2, ksum.recovered_by_end, 0.4, label="correct fix again")
    axes[1].set_xticks(np.arange(len(kt)), kt)
    axes[1].set_ylim(0, 1.02)
    axes[1].set_title("kidnapped vehicle")
    axes[1].legend(fontsize=7)
    for k, motion in enumerate(MOTIONS):
        sub = lsum[lsum.motion == motion].set_index("track").reindex(tracks)
        axes[2].bar(x + (k - 0.5) * 0.4, sub.fixed_correct, 0.4, color=f"C{k}", label=f"{motion}: first fix right")
        axes[2].bar(x + (k - 0.5) * 0.4, sub.fixed_wrong, 0.4, bottom=sub.fixed_correct, color="C3", alpha=0.6)
    axes[2].set_xticks(x, tracks)
    axes[2].set_ylim(0, 1.02)
    axes[2].set_title("driven until one hypothesis is left (red: first fix wrong)")
    axes[2].legend(fontsize=7)
    save_figure(fig, path)


if __name__ == "__main__":
    main()
