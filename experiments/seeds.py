"""Without odometry, over several worlds per track: the robust tracker and the particle filter, seed by seed.

One lap decides most of its score in one or two bends (a single arc in view, where the markings leave the
slide along the arc to the motion prior), so a single lap per track moves by several points from one
world to the next. Here every built-in track (and the unseen trefoil and teardrop) is driven in `--seeds`
worlds (`seed=0..N-1`: other wander, speed, wobble, exposure and clutter) at 30 and 10 fps with
`localizer.motion=constant_velocity`; the table gives the mean, the worst seed, and the worst false
confidence and NEES. Writes results/seeds.md (and .csv).

    python experiments/seeds.py              # 4 seeds (about 20 minutes on 2 cores)
    python experiments/seeds.py --smoke      # 2 seeds of 30-frame recordings, a minute
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, TRACKS, command, parser, run_cached, runs_dir, write_table

UNSEEN = ("trefoil", "teardrop")
STRICT = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
METHODS = {"robust": ("localizer=robust",), "pf": ("localizer=pf",)}


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/seeds")
    p.add_argument("--seeds", type=int, default=4, help="worlds per track (seed=0..N-1; default 4)")
    args = p.parse_args(argv)
    runs = runs_dir(args, "seeds")
    seeds = range(2 if args.smoke else args.seeds)
    world = ("dataset.world.n_frames=30",) if args.smoke else ()
    tracks = ("oval",) if args.smoke else TRACKS + UNSEEN
    rows = []
    for track in tracks:
        for fps in (30.0, 10.0):
            for method, overrides in METHODS.items():
                for seed in seeds:
                    world_seed = (f"dataset.world.track={track}", f"dataset.world.fps={fps:g}", f"seed={seed}", *world)
                    out = runs / f"{track}-{fps:g}fps" / method / f"seed{seed}"
                    cv = ("localizer.motion=constant_velocity",)
                    summary, _ = run_cached(["dataset=synthetic", *world_seed, *overrides, *cv, *STRICT, *QUIET], out)
                    rows.append(
                        {
                            "track": track,
                            "unseen": track in UNSEEN,
                            "fps": fps,
                            "method": method,
                            "seed": seed,
                            "success": summary["success_rate"],
                            "false confidence": summary["false_confidence_rate"],
                            "NEES": summary.get("nees_mean", float("nan")),
                            "flip frames": summary["lane_flips"],
                        }
                    )
                    print(f"{track:9s} {fps:4.0f} fps {method:6s} seed {seed}: success {summary['success_rate']:.3f}", flush=True)
    runs_table = pd.DataFrame(rows)
    table = (
        runs_table.groupby(["track", "unseen", "fps", "method"], sort=False)
        .agg(
            seeds=("seed", "count"),
            success_mean=("success", "mean"),
            success_worst=("success", "min"),
            false_confidence_worst=("false confidence", "max"),
            nees_worst=("NEES", "max"),
            flip_frames=("flip frames", "sum"),
        )
        .reset_index()
    )
    notes = (
        "Constant velocity (no odometry), whole laps, success = position error < 5 cm and heading error < 2°, "
        "the first pose given. Each row: one track and frame rate over `seeds` worlds (`seed=0..N-1`). "
        "False confidence: frames reported `ok` while more than 10 cm off (worst seed). NEES: mean normalised "
        f"estimation error squared of the reported covariance (3 when honest; worst seed). `{', '.join(UNSEEN)}`: "
        "track shapes added after the trackers were developed."
    )
    write_table(table, args.out, "seeds", command("seeds.py", args, "" if args.seeds == 4 else f"--seeds {args.seeds}"), notes)


if __name__ == "__main__":
    main()
