"""The paper's localizer over a whole lap of every built-in track, against ground truth.

Regenerates results/paper_baseline.{csv,md}:

    python experiments/paper_baseline.py            # full laps (a few minutes; recordings are cached)
    python experiments/paper_baseline.py --frames 40 --out /tmp/smoke   # CI-sized

Each row is one run of `python -m lanebench` with the overrides shown; the faithful variant is
the default configuration, `+odometry` only switches the motion model on.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
from common import run_cached  # experiments/ is on sys.path when this file runs as a script

TRACKS = ("oval", "kidney", "rectangle")
VARIANTS = {"paper (faithful)": [], "paper + odometry": ["localizer.motion=odometry"]}
COLUMNS = {
    "n_frames": "frames",
    "success_rate": "success",
    "ate_m": "ATE m",
    "rpe_trans_m": "RPE m",
    "lateral_error_m_median": "lateral med m",
    "heading_error_deg_median": "heading med deg",
    "lane_flips": "flip frames",
    "frames_flagged": "flagged",
    "nn_rmse_px_median": "NN RMSE med px",
    "fps": "fps",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=None, help="process only the first N frames of each lap")
    parser.add_argument("--tracks", nargs="+", default=list(TRACKS), choices=TRACKS)
    parser.add_argument("--out", type=Path, default=Path("results"), help="where the table goes")
    parser.add_argument("--runs", type=Path, default=Path("outputs/experiments/paper_baseline"), help="per-run outputs")
    args = parser.parse_args()

    rows = []
    for track in args.tracks:
        for variant, extra in VARIANTS.items():
            overrides = [f"dataset.world.track={track}", "logging.rerun=false", "logging.progress=false", *extra]
            if args.frames:
                overrides.append(f"dataset.max_frames={args.frames}")
            tag = f"{track}-{'odometry' if extra else 'paper'}" + (f"-{args.frames}f" if args.frames else "")
            summary, _ = run_cached(overrides, args.runs / tag)
            rows.append({"track": track, "variant": variant, **{v: summary.get(k) for k, v in COLUMNS.items()}})
            print(f"{track:10s} {variant:18s} success {summary['success_rate']:.1%}  ATE {summary['ate_m']:.3f} m", flush=True)
    table = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "paper_baseline.csv", index=False)
    header = "Regenerate: `python experiments/paper_baseline.py`" + (f" --frames {args.frames}" if args.frames else "")
    (args.out / "paper_baseline.md").write_text(f"{header}\n\n{table.to_markdown(index=False, floatfmt='.3g')}\n")
    print(table.to_markdown(index=False, floatfmt=".3g"))


if __name__ == "__main__":
    main()
