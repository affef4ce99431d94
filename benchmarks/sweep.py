"""Wall time of one sweep on 1 and on 2 joblib workers (the ratio is what a second core buys).

    python benchmarks/sweep.py --out results/sweep_scaling.md          # 6 jobs of 150 frames, median of 3 sweeps
    python benchmarks/sweep.py --frames 40 --repeats 1                 # quick look

Each sweep is `python -m lanebench -m AXIS hydra/launcher=joblib hydra.launcher.n_jobs=N` in a fresh sweep
folder (resume=false, rerun off), timed from the command's start to its exit: worker start-up, the recording
and map set-up of every job, the jobs and the aggregation all count. The default axis gives 6 jobs of equal
cost on the default recording (an odd count would leave one worker idle for a round). The recording is
generated before the first timing (the cache is warm, as for any sweep after the first run). Each worker count
runs in three frame-cache modes (lanebench.frame_cache): `off` (`dataset.frame_cache=false`: every job decodes
every frame), `cold` (the default `auto`, its cache file removed first: the first sweep on a recording, whose
first job(s) decode and store the frames) and `warm` (the cache the cold sweep left: any later sweep). The machine's
load average is recorded beside each time: other processes on the 2 cores make the 2-worker time worse. CPU
seconds are those of the sweep's processes (launcher and workers; waited-for children), and CPU over wall the
cores the sweep actually got: with the kernel's autogroup scheduling, the processes of one session share one
fair share of a busy machine, however many workers it starts.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from lanebench.app import frame_cache
from lanebench.config import compose
from lanebench.datasets import load_dataset
from lanebench.frame_cache import FrameCache

ROOT = Path(__file__).resolve().parent.parent


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


MODES = ("off", "cold", "warm")


def sweep_seconds(workers: int, frames: int, axis: str, mode: str, cache: FrameCache) -> tuple[float, float, float]:
    """(wall seconds, CPU seconds of the sweep's processes, 1-minute load average just before) of one sweep
    on `workers` joblib workers in frame-cache `mode`."""
    if mode == "cold":
        cache.path.unlink(missing_ok=True)
        cache.bad_path.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "lanebench",
            "-m",
            axis,
            "hydra/launcher=joblib",
            f"hydra.launcher.n_jobs={workers}",
            f"hydra.sweep.dir={tmp}/sweep",
            f"dataset.max_frames={frames}",
            "logging.rerun=false",
            "logging.progress=false",
            "resume=false",
            *(["dataset.frame_cache=false"] if mode == "off" else []),
        ]
        load = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), children_cpu()
        done = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        wall, cpu = time.perf_counter() - t0, children_cpu() - c0
        if done.returncode != 0:
            raise SystemExit(f"sweep failed ({' '.join(cmd)}):\n{done.stderr[-3000:]}")
        return wall, cpu, load


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--axis", default="localizer.spread_xy=0.02,0.03,0.04,0.05,0.06,0.07", help="swept override")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    args = parser.parse_args()
    cfg = compose([f"dataset.max_frames={args.frames}"])
    rec = load_dataset(cfg.dataset, progress=False)  # generation is not timed
    cache = frame_cache(cfg.dataset, rec, args.frames, in_sweep=True)  # the one the sweep's jobs use
    assert cache is not None, "the frame cache needs dataset.cache_dir"
    rows = []
    for rep in range(args.repeats):
        for mode in MODES:  # cold right before warm: the warm sweeps read what the cold ones stored
            for workers in (1, 2):  # interleaved, so that a change in the machine's load hits both
                wall, cpu, load = sweep_seconds(workers, args.frames, args.axis, mode, cache)
                row = {"repeat": rep, "frame cache": mode, "workers": workers, "wall s": wall, "CPU s": cpu}
                rows.append({**row, "cores used": cpu / wall, "load before": load})
                print(rows[-1], flush=True)
    runs = pd.DataFrame(rows)
    numbers = {"wall s": "median", "CPU s": "median", "cores used": "median", "load before": "median"}
    med = runs.groupby(["frame cache", "workers"], sort=False).agg(numbers).reset_index()
    one = med[med.workers == 1].set_index("frame cache")["wall s"]
    med["vs 1 worker"] = med["wall s"] / med["frame cache"].map(one)
    med = med.rename(columns={"wall s": "median wall s", "load before": "median load (1 min)"})
    text = med.to_markdown(index=False, floatfmt=".2f")
    each = runs.to_markdown(index=False, floatfmt=".2f")
    header = (
        f"Regenerate: `python benchmarks/sweep.py --axis {args.axis} --frames {args.frames} --repeats {args.repeats}"
        + (f" --out {args.out}`" if args.out else "`")
        + f"\n\n`-m {args.axis}` (default recording) with `dataset.max_frames={args.frames}`, rerun off, joblib launcher,"
        " median of"
        f" {args.repeats} sweeps per worker count on {os.cpu_count()} cores shared with other jobs (load average"
        " before each sweep beside it), in each frame-cache mode (off: every job decodes every frame; cold: the first"
        " sweep on the recording; warm: a later one). Target: 2 workers <= 0.6x the 1-worker time.\n\n"
    )
    print(text)
    if args.out:
        args.out.write_text(header + text + "\n\nEvery sweep:\n\n" + each + "\n")


if __name__ == "__main__":
    main()
