"""The trackers started anywhere on the lap: from the true pose, with nothing learnt yet.

robust.md starts every run at the lap's start, where the tracker meets two parallel lines first and learns
the camera's wobble before any bend. A user puts the car down anywhere: in a bend, where one arc cannot tell
the camera's pitch and roll from the heading, and (at constant velocity) before any motion is known. Per
built-in track, short recordings (3 s of driving) start at evenly spread places of the lap, the first pose
the true one (as dataset.yaml's initial_pose would give it); the robust tracker with odometry and with
constant velocity, the paper's localizer beside it. Reported per track, rate and method: the mean share of
frames within 5 cm / 2° over the starts, the worst start, the starts under 99 % and the false confidence
(share of frames claimed `ok` more than 10 cm off). `trefoil` was not seen in development.
Writes results/starts.md, starts.csv and starts_runs.csv (one row per run).

    python experiments/starts.py            # 8 starts on each track, 30 and 10 fps
    python experiments/starts.py --smoke    # 2 starts on the oval, 30 fps, 12 frames
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, command, parser, run_cached, runs_dir, slug, write_table

from lanebench.world.track import make_track

STRICT = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
SECONDS = 3.0  # of driving from each start
METHODS = {
    "robust, odometry": ("localizer=robust", "localizer.motion=odometry"),
    "robust, constant velocity": ("localizer=robust", "localizer.motion=constant_velocity"),
    "paper (faithful)": ("localizer=paper",),
}
UNSEEN = ("trefoil",)


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/starts").parse_args(argv)
    runs = runs_dir(args, "starts")
    tracks = ("oval",) if args.smoke else ("oval", "kidney", "rectangle", "trefoil")
    rates = (30,) if args.smoke else (30, 10)
    n_starts = 2 if args.smoke else 8
    rows = []
    for track in tracks:
        length = make_track(track).length
        for fps in rates:
            frames = 12 if args.smoke else round(SECONDS * fps)
            for k in range(n_starts):
                start_s = round(length * (k + 0.5) / n_starts, 2)  # off the lap's own start (robust.md has it)
                data = (
                    *("dataset=synthetic", f"dataset.world.track={track}", f"dataset.world.fps={fps}"),
                    *(f"dataset.world.n_frames={frames}", f"dataset.world.start_s={start_s}"),
                )
                for method, chosen in METHODS.items():
                    out = runs / f"{track}-{fps}-{start_s:g}-{slug(method)}"
                    summary, table = run_cached((*data, *chosen, *STRICT, *QUIET), out)
                    rows.append(
                        {
                            "track": track,
                            "unseen": track in UNSEEN,
                            "fps": fps,
                            "method": method,
                            "start s (m)": start_s,
                            "success": float(table.success.mean()),
                            "false confidence": summary["false_confidence_rate"],
                        }
                    )
                    print(rows[-1], flush=True)
    runs_table = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    runs_table.to_csv(args.out / "starts_runs.csv", index=False)
    table = (
        runs_table.groupby(["track", "fps", "method"], sort=False)
        .agg(
            starts=("success", "size"),
            success_mean=("success", "mean"),
            success_worst=("success", "min"),
            starts_under_99=("success", lambda x: int((x < 0.99).sum())),
            false_confidence=("false confidence", "mean"),
        )
        .reset_index()
    )
    notes = (
        f"{n_starts} starts per track spread over the lap (none at its start), {frames} frames each at {rates[-1]} fps "
        f"({frames / rates[-1]:g} s of driving at 0.5 m/s, as at every rate), "
        "the first pose the true one; success = share of frames within 5 cm / 2° (mean over the starts and the worst "
        "start); false confidence = share of frames claimed ok more than 10 cm off. trefoil unseen in "
        "development. One row per run in starts_runs.csv."
    )
    write_table(table, args.out, "starts", command("starts.py", args), notes)


if __name__ == "__main__":
    main()
