"""Any road scale: the robust tracker and the paper localizer on the tape, Duckietown and road presets at 10 fps.

One default config for all three (every metric knob derived from the recording's lane width, marking width,
map resolution and camera height: lanebench/scale.py), no per-recording tuning. Success is the issue's bar:
within 5 cm / 2° on the tape and Duckietown presets, within 0.5 m / 2° on the road preset. One variant per
small preset was not used in development (another track shape, another camera height): the generalisation check.
The robust tracker also runs with its odometry taken as read (no learnt calibration): that part's ablation.
Writes results/scales.md (and .csv).

    python experiments/scales.py            # a lap of each preset (about 10 minutes on 2 cores)
    python experiments/scales.py --smoke    # 20-frame recordings, a minute
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import QUIET, command, parser, run_cached, runs_dir, slug, write_table

FPS = 10.0
PRESETS: dict[str, tuple[tuple[str, ...], float, bool]] = {  # name: (world overrides, position bar m, unseen)
    "tape": (("dataset.world.preset=tape",), 0.05, False),
    "duckietown": (("dataset.world.preset=duckietown",), 0.05, False),
    "road": (("dataset.world.preset=road",), 0.5, False),
    **{f"duckietown, seed {k}": (("dataset.world.preset=duckietown", f"seed={k}"), 0.05, False) for k in range(1, 5)},
    "duckietown, 6x3 tiles, camera 0.13 m": (
        ("dataset.world.preset=duckietown", "dataset.world.track=tiles6x3", "dataset.world.mount_z=0.13"),
        0.05,
        True,
    ),
    "road, kidney layout, camera 1.2 m, 12 m/s": (
        ("dataset.world.preset=road", "dataset.world.track=kidney", "dataset.world.mount_z=1.2", "dataset.world.speed=12"),
        0.5,
        True,
    ),
}
LOCALIZERS = {
    "robust": ("localizer=robust",),
    # the ablation of the odometry's learnt calibration: the odometry composed as it reads
    "robust, odometry as read": ("localizer=robust", "localizer.odometry_noise.yaw_bias=0", "localizer.odometry_noise.scale=0"),
    "paper (faithful)": ("localizer=paper",),
}


def derived_values(out: Path) -> dict:
    """The scale a run derived its knobs from (metrics.json)."""
    return json.loads((out / "metrics.json").read_text()).get("road_scale", {})


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/scales").parse_args(argv)
    runs = runs_dir(args, "scales")
    frames = ("dataset.world.n_frames=20",) if args.smoke else ()
    presets = dict(list(PRESETS.items())[1:3]) if args.smoke else PRESETS
    rows = []
    for preset, (world, bar, unseen) in presets.items():
        for name, overrides in LOCALIZERS.items():
            strict = (f"metrics.success.position_m={bar:g}", "metrics.success.heading_deg=2.0")
            base = ("dataset=synthetic", *world, f"dataset.world.fps={FPS:g}", *frames)
            out = runs / slug(preset) / slug(name)
            summary, table = run_cached([*base, *overrides, *strict, *QUIET], out)
            scale = derived_values(out)
            rows.append(
                {
                    "preset": preset,
                    "unseen": unseen,
                    "localizer": name,
                    "frames": summary["n_frames"],
                    "bar": f"{100 * bar:g} cm / 2°" if bar < 0.1 else f"{bar:g} m / 2°",
                    "success": summary["success_rate"],
                    "lateral med m": summary["lateral_error_m_median"],
                    "heading med deg": summary["heading_error_deg_median"],
                    "lane m": scale.get("lane_width_m"),
                    "marking m": scale.get("marking_width_m"),
                    "map m/px": scale.get("map_resolution_m"),
                    "ms/frame": table["time_total_ms"].median(),
                }
            )
            r = rows[-1]
            print(f"{preset:42s} {name:17s} success {r['success']:.3f} lateral {r['lateral med m']:.4f} m", flush=True)
    notes = (
        f"{FPS:g} fps, one lap (or --smoke: 20 frames), odometry available (motion=auto). Success: position error under "
        "the bar and heading error < 2°. `unseen`: variants not run during development. lane / marking / map: what the "
        "run derived its knobs from (marking: measured on the map). ms/frame: median wall time per frame on a loaded machine. "
        "`duckietown, seed k`: other worlds of the preset (`seed=k`: wander, speed, wobble, exposure, clutter). "
        "`robust, odometry as read`: the robust tracker without the odometry calibration it learns from its fixes "
        "(localizer.odometry_noise.yaw_bias=0, .scale=0): the generator's odometry reads 2 % long with a 0.004 rad/s "
        "yaw-rate bias, and where the markings leave the heading free (Duckietown's arcs) that bias held the tracker off."
    )
    write_table(pd.DataFrame(rows), args.out, "scales", command("scales.py", args), notes)


if __name__ == "__main__":
    main()
