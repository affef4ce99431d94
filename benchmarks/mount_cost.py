"""What estimating the camera's pitch and roll costs the robust tracker per frame (the mount issue's < 1 ms).

    python benchmarks/mount_cost.py --out results/mount_cost.md     # 200 frames, 5 runs per side
    python benchmarks/mount_cost.py --frames 60 --repeats 1         # quick look

Per recording, the first `--frames` frames are extracted once; then the robust tracker (its default motion,
odometry on these recordings) runs over them with `localizer.mount=fixed` and `=estimated` in turn, side by
side, `--repeats` times. Each run's figure is the median of its frames' registration time (`time_register_ms`:
everything the tracker does with a frame after extraction); the table gives the median over the runs of each
side and of their differences, and the smallest and largest difference (the machine's noise). One core:
OpenCV on one thread.
"""

from __future__ import annotations

import statistics

import cv2
import numpy as np
import pandas as pd
from report import load_average, publish, regenerate, timing_parser

from lanebench.app import initial_pose
from lanebench.config import compose
from lanebench.geometry import relative
from lanebench.localizers import FrameInput
from lanebench.pipeline import build_pipeline

RECORDINGS = {
    "default (oval, ±0.7° wobble)": (),
    "trefoil, ±1.5° wobble": ("dataset.world.track=trefoil", "dataset.world.wobble_deg=1.5"),
    "rectangle, ±1.5° wobble": ("dataset.world.track=rectangle", "dataset.world.wobble_deg=1.5"),
}


def frames_of(overrides: tuple[str, ...], n: int) -> list[FrameInput]:
    """The recording's first n frames with their features and odometry steps."""
    cfg = compose(["localizer=robust", "logging.progress=false", *overrides])
    pipe = build_pipeline(cfg)
    rec = pipe.recording
    n = min(n, len(rec))
    frames = []
    for i in range(n):
        odometry = None if rec.odometry is None or i == 0 else relative(rec.odometry.pose(i - 1), rec.odometry.pose(i))
        frames.append(FrameInput(i, float(rec.timestamps[i]), pipe.extractor.extract(rec.image(i)), odometry))
    return frames


def median_ms(overrides: tuple[str, ...], mount: str, frames: list[FrameInput]) -> float:
    """Median registration ms per frame of one run of the robust tracker with the given mount choice."""
    run_cfg = compose(["localizer=robust", "logging.progress=false", *overrides, f"localizer.mount={mount}"])
    pipe = build_pipeline(run_cfg)
    loc = pipe.make_localizer()
    loc.start(initial_pose(pipe.recording, run_cfg.localizer, True))
    return 1e3 * float(np.median([loc.update(f).register_time_s for f in frames]))


def main() -> None:
    args = timing_parser(__doc__, frames=200, repeats=5).parse_args()
    cv2.setNumThreads(1)
    rows = []
    for name, overrides in RECORDINGS.items():
        frames = frames_of(overrides, args.frames)
        fixed, estimated = [], []
        for _ in range(args.repeats):  # side by side: the machine's load drifts between runs
            fixed.append(median_ms(overrides, "fixed", frames))
            estimated.append(median_ms(overrides, "estimated", frames))
        diff = [e - f for e, f in zip(estimated, fixed, strict=True)]
        rows.append(
            {
                "recording": name,
                "frames": len(frames),
                "mount fixed ms": statistics.median(fixed),
                "mount estimated ms": statistics.median(estimated),
                "cost ms (median)": statistics.median(diff),
                "cost ms (min)": min(diff),
                "cost ms (max)": max(diff),
            }
        )
        print(pd.DataFrame(rows[-1:]).to_string(index=False, header=len(rows) == 1), flush=True)
    table = pd.DataFrame(rows).to_markdown(index=False, floatfmt=".2f")
    load = load_average()
    header = (
        regenerate(f"python benchmarks/mount_cost.py --frames {args.frames} --repeats {args.repeats}", args.out)
        + f"\n\nThe robust tracker's registration time per frame (median of each run's frames, median of {args.repeats}"
        " runs per side, run side by side) with the camera mount fixed at camera.yaml and estimated per frame; the cost"
        f" is their difference. One core (OpenCV on one thread); load average at the end: {load}.\n\n"
    )
    publish(table, header, args.out)


if __name__ == "__main__":
    main()
