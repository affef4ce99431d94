"""What the Rerun recording costs a run: wall-clock fps with and without run.rrd, and its size per 100 frames,
for images on every frame and on every N-th (`logging.image_every`).

    python benchmarks/rerun_cost.py --out results/rerun_cost.md        # 200 frames, median of 3 runs per row
    python benchmarks/rerun_cost.py --frames 60 --repeats 1            # quick look

Each row runs `app.run` on the default recording (paper localizer, K = 9) in a fresh output folder; fps is the
run summary's (frames over the wall time of the frame loop, image decoding and logging included). The static
part of run.rrd (map cloud and aerial image, logged once) is shown apart from the per-frame part.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path

import pandas as pd
from report import load_average, publish, regenerate, timing_parser

from lanebench.app import run
from lanebench.config import compose

CASES = (("off", ["logging.rerun=false"]), ("on", []), ("on, image_every=10", ["logging.image_every=10"]))


def one_run(overrides: list[str], frames: int) -> tuple[float, int]:
    """(fps, run.rrd bytes or 0) of one run of the first `frames` frames."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(["logging.progress=false", f"dataset.max_frames={frames}", *overrides])
        out = run(cfg, Path(tmp))
        rrd = Path(tmp) / "run.rrd"
        return float(out.summary["fps"]), rrd.stat().st_size if rrd.exists() else 0


def main() -> None:
    args = timing_parser(__doc__, frames=200, repeats=3).parse_args()
    static = one_run([], 1)[1]  # one frame: the static map plus one frame's worth
    rows = []
    for name, overrides in CASES:
        runs = [one_run(overrides, args.frames) for _ in range(args.repeats)]
        fps = statistics.median(r[0] for r in runs)
        size = runs[-1][1]
        per_100 = (size - static) / (args.frames - 1) * 100 / 1e6 if size else 0.0
        rows.append({"rerun": name, "fps": fps, "run.rrd MB": size / 1e6, "MB per 100 frames": per_100})
        print(f"{name:20s} {fps:6.1f} fps  {size / 1e6:7.2f} MB", flush=True)
    base = rows[0]["fps"]
    for r in rows:
        r["fps vs off"] = r["fps"] / base
    table = pd.DataFrame(rows).to_markdown(index=False, floatfmt=".2f")
    load = load_average()
    header = (
        regenerate(f"python benchmarks/rerun_cost.py --frames {args.frames} --repeats {args.repeats}", args.out)
        + f"\n\nDefault recording (oval, 640x480, paper K = 9), first {args.frames} frames, median fps of {args.repeats} runs;"
        f" static part of run.rrd (map cloud + aerial image) {static / 1e6:.2f} MB, not in 'MB per 100 frames'."
        f" Load average at the end: {load} (2 cores, shared).\n\n"
    )
    publish(table, header, args.out)


if __name__ == "__main__":
    main()
