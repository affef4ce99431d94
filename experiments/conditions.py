"""Noise and conditions: how the faithful paper localizer degrades with the world's difficulty knobs.

One Hydra multirun per knob of the synthetic world (conf/sweep/<knob>.yaml, aggregated with pandas by
lanebench.aggregate): camera noise (`dataset.world.noise_strength`), exposure changes
(`exposure_strength`), specular glare in the aerial map (`glare_strength`) and worn paint (`dash_drop`,
missing centre-line dashes), each on a shortened run (a 150-frame recording per value: the straight
and the entry of the first curve of the oval). It answers: at what level does each condition break the
method — success rate and ATE against the knob.

Regenerates results/conditions.{csv,md,png} (about 5 minutes on 2 cores the first time: every value is a new
recording; finished sweeps are reused):

    python experiments/conditions.py                  # --jobs 2: Hydra's joblib launcher
    python -m lanebench +sweep=glare                  # one knob alone, table in the sweep folder
    python experiments/conditions.py --smoke --out /tmp/smoke
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
from common import command, parser, run_sweep, runs_dir, save_figure, write_table

from lanebench.config import compose

# sweep config -> (swept key, label, smoke values)
KNOBS = {
    "noise": ("dataset.world.noise_strength", "camera noise strength", "1.0,4.0"),
    "exposure": ("dataset.world.exposure_strength", "exposure change strength", "1.0,3.0"),
    "glare": ("dataset.world.glare_strength", "aerial glare strength", "0.5,1.0"),
    "worn_paint": ("dataset.world.dash_drop", "fraction of dashes missing", "0.0,0.5"),
}
METRICS = ["success_rate", "ate_m", "lane_flips", "heading_error_deg_p95", "frames_flagged", "nn_rmse_px_median", "fps"]
SMOKE = ("dataset.world.n_frames=3", "dataset.world.ground_resolution=0.005")


def knob_rows(knob: str, runs: pd.DataFrame) -> pd.DataFrame:
    """The sweep's jobs as (knob, value, metrics) rows, sorted by value."""
    key, label, _ = KNOBS[knob]
    t = runs[[key, "status", *[m for m in METRICS if m in runs.columns]]].rename(columns={key: "value"})
    t.insert(0, "knob", knob)
    t.insert(1, "key", key)
    t.insert(2, "label", label)
    return t.sort_values("value").reset_index(drop=True)


def plot_conditions(table: pd.DataFrame, defaults: dict[str, float], path: Path) -> None:
    """Success rate and ATE against each knob (default value marked)."""
    knobs = list(dict.fromkeys(table["knob"]))
    fig, axes = plt.subplots(2, len(knobs), figsize=(3.4 * len(knobs), 5.6), squeeze=False, sharey="row")
    for j, knob in enumerate(knobs):
        t = table[table["knob"] == knob]
        for i, (col, ylabel) in enumerate((("success_rate", "success rate"), ("ate_m", "ATE (m)"))):
            ax = axes[i, j]
            ax.plot(t["value"], t[col], "o-", color="tab:blue" if i == 0 else "tab:red")
            ax.axvline(defaults[knob], color="0.5", ls=":", lw=1, label="default")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(ylabel)
            if i == 1:
                ax.set_xlabel(t["label"].iloc[0])
                ax.set_yscale("log")
            else:
                ax.set_title(t["key"].iloc[0].removeprefix("dataset.world."), fontsize=10)
                ax.set_ylim(-0.03, 1.03)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.suptitle("Paper localizer under harder conditions (first 150 frames of the oval, one recording per value)", fontsize=11)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/conditions")
    p.add_argument("--knobs", nargs="+", default=list(KNOBS), choices=list(KNOBS))
    p.add_argument("--jobs", type=int, default=2, help="parallel sweep jobs (Hydra joblib launcher)")
    args: argparse.Namespace = p.parse_args(argv)
    runs, out = runs_dir(args, "conditions"), Path(args.out)
    world = compose().dataset.world
    parts = []
    for knob in args.knobs:
        key, _, smoke_values = KNOBS[knob]
        overrides = [f"{key}={smoke_values}", *SMOKE] if args.smoke else []
        sweep = run_sweep(knob, overrides, runs / knob, 1 if args.smoke else args.jobs)
        parts.append(knob_rows(knob, sweep))
        print(parts[-1][["knob", "value", "success_rate", "ate_m"]].to_string(index=False), flush=True)
    table = pd.concat(parts, ignore_index=True)
    defaults = {k: float(world[KNOBS[k][0].removeprefix("dataset.world.")]) for k in args.knobs}
    notes = "One Hydra multirun per knob (`python -m lanebench +sweep=<knob>`), seed 0; " + (
        "smoke: 3-frame recordings." if args.smoke else "150-frame recordings of the oval (straight + first curve entry)."
    )
    write_table(table, out, "conditions", command("conditions.py", args), notes=notes)
    plot_conditions(table, defaults, out / "conditions.png")
    print(table.to_markdown(index=False, floatfmt=".3g"))


if __name__ == "__main__":
    main()
