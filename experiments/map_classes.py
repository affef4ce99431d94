"""How well the map tells solid from dashed: the aerial map's line classes against the generator's truth.

Every robust and particle-filter match is made within a class (a dashed onboard point pairs only with
dashed paint), so a solid line the map calls dashed matches nothing onboard, and the tracker loses it.
For every built-in track (and the unseen trefoil and teardrop) in `--seeds` worlds (`seed=0..N-1`: other
clutter, glare, light streaks and exposure) and for experiments/scales.py's presets and variants, the map is built as every run
builds it (`lanebench.lanemap.LaneMap`) and compared pixel by pixel with `truth/map_labels.png`: the
share of the true solid paint the map keeps as dashed, and of the true dashed paint it keeps as solid, and
of all its kept paint the share it keeps as either class (where a dash meets a solid line in line with it);
beside them the dash length and period the map measured. Writes results/map_classes.md (and .csv).

    python experiments/map_classes.py            # 4 seeds (about 10 minutes, recordings generated once)
    python experiments/map_classes.py --smoke    # 2 seeds of one track, 12-frame recordings
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import TRACKS, command, parser, write_table
from scales import FPS, PRESETS

from lanebench.config import compose
from lanebench.lanemap import LineClass
from lanebench.pipeline import build_pipeline
from lanebench.world.markings import MarkingKind

UNSEEN = ("trefoil", "teardrop")  # after the robust tracker, not after the split rule


def classes_row(world: Sequence[str]) -> dict[str, float]:
    """Misclassified shares of one world's map (kept paint only) and the map's dash measurements."""
    pipe = build_pipeline(compose(["dataset=synthetic", "localizer=robust", *world]))  # the map robust and pf match against
    lanemap, rec = pipe.lanemap, pipe.recording
    truth_file = rec.root / rec.extra["truth"]["map_labels"]
    truth = cv2.imread(str(truth_file), cv2.IMREAD_UNCHANGED)
    kept = lanemap.classes >= 0
    solid, dashed = kept & (truth == MarkingKind.SOLID), kept & (truth == MarkingKind.DASHED)
    return {
        "solid kept as dashed": float(np.mean(lanemap.classes[solid] == LineClass.DASHED)) if solid.any() else np.nan,
        "dashed kept as solid": float(np.mean(lanemap.classes[dashed] == LineClass.SOLID)) if dashed.any() else np.nan,
        "kept as either": float(np.mean(lanemap.classes[kept] == LineClass.UNKNOWN)) if kept.any() else np.nan,
        "dash length m": lanemap.stats.dash_length,
        "dash period m": lanemap.stats.dash_period,
    }


def preset_seed(world: Sequence[str]) -> int:
    """The world seed a scale preset sets (`seed=k` among its overrides), 0 where it sets none."""
    return next((int(o.split("=", 1)[1]) for o in world if o.startswith("seed=")), 0)


def main(argv: Sequence[str] | None = None) -> None:
    p = parser(__doc__, "outputs/experiments/map_classes")
    p.add_argument("--seeds", type=int, default=4, help="worlds per track (seed=0..N-1; default 4)")
    args = p.parse_args(argv)
    seeds = range(2 if args.smoke else args.seeds)
    frames = ("dataset.world.n_frames=12",) if args.smoke else ()
    tracks = ("oval",) if args.smoke else TRACKS + UNSEEN
    worlds = [(t, s, (f"dataset.world.track={t}",)) for t in tracks for s in seeds]
    presets = [(name, preset_seed(world), (*world, f"dataset.world.fps={FPS:g}")) for name, (world, _, _) in PRESETS.items()]
    worlds += [] if args.smoke else presets  # the recordings experiments/scales.py drives
    rows = []
    for name, seed, overrides in worlds:
        row = {"world": name, "seed": seed, **classes_row([*overrides, f"seed={seed}", *frames])}
        rows.append(row)
        print(
            f"{name:18s} seed {seed}: solid kept as dashed {100 * row['solid kept as dashed']:5.1f} %, "
            f"dashed kept as solid {100 * row['dashed kept as solid']:5.1f} %",
            flush=True,
        )
    notes = (
        "Shares of the generator's true solid (dashed) marking pixels that the map keeps and labels dashed (solid); "
        "paint the map drops is not counted. Kept as either: the share of the kept paint labelled either class (a dash in "
        "line with a solid line, and that line's paint near it; all of a line with such dashes at both ends: a merged "
        "dash run). Dash length and period: measured from the map (the tape-scale tracks "
        "paint 0.15 m dashes every 0.30 m). The split rule (dash pattern) was written for the oval's seed 2 and the "
        "rectangle's and trefoil's seed 1, and chosen over a variant by this table's numbers: no world here is unseen. "
        "The either rule and the dash pattern per colour were written for the rectangle's and trefoil's seed 0 and "
        "Duckietown's seeds 1, 2 and 4 (a tight 45 degree bound and a dash's elongation after the oval's seed 0 and "
        "the road preset, where a first version relabelled sound paint)."
    )
    write_table(pd.DataFrame(rows), args.out, "map_classes", command("map_classes.py", args), notes)


if __name__ == "__main__":
    main()
