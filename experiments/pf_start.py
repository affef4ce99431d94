"""The particle filter from a uniform start (no first pose): when it claims a pose, and whether that pose is right.

Per built-in track, short recordings (10 fps, odometry) that start at evenly spread places of the lap;
`localizer=pf localizer.init=global`. Reported per start: the first frame not `searching` (time to first
fix), whether the frames from then on are within 5 cm / 2°, and the false confidence (frames `ok` but
more than 10 cm off). Writes results/pf_start.md.

    python experiments/pf_start.py            # 4 starts on each of oval, kidney, rectangle, trefoil
    python experiments/pf_start.py --smoke    # 2 starts on the kidney, 12 frames
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, command, parser, run_cached, runs_dir, write_table

from lanebench.world.track import make_track

STRICT = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
FRAMES = 30  # 3 s of driving at 10 fps


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/pf_start").parse_args(argv)
    runs = runs_dir(args, "pf_start")
    tracks = ("kidney",) if args.smoke else ("oval", "kidney", "rectangle", "trefoil")
    n_starts = 2 if args.smoke else 4
    frames = 12 if args.smoke else FRAMES
    rows = []
    for track in tracks:
        length = make_track(track).length
        for k in range(n_starts):
            start_s = round(length * k / n_starts, 2)
            overrides = (
                *("dataset=synthetic", f"dataset.world.track={track}", "dataset.world.fps=10"),
                *(f"dataset.world.n_frames={frames}", f"dataset.world.start_s={start_s}"),
                *("localizer=pf", "localizer.init=global", *STRICT, *QUIET),
            )
            summary, table = run_cached(overrides, runs / f"{track}-{start_s:g}")
            claimed = table[table.status != "searching"]
            rows.append(
                {
                    "track": track,
                    "start s (m)": start_s,
                    "first fix frame": int(claimed.frame.iloc[0]) if len(claimed) else np.nan,
                    "correct after fix": float(claimed.success.mean()) if len(claimed) else np.nan,
                    "false confidence": summary["false_confidence_rate"],
                    "particles at start": summary["particles_global_start"],
                }
            )
            print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    notes = (
        f"{frames} frames at 10 fps with odometry from each start; success = within 5 cm / 2°; false confidence = "
        "share of all frames reported `ok` more than 10 cm off."
    )
    write_table(table, args.out, "pf_start", command("pf_start.py", args), notes)


if __name__ == "__main__":
    main()
