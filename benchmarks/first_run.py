"""How long a new user waits: generation of the default synthetic recording per stage (fast vs exact renderer),
and the whole first `python -m lanebench` from an empty cache.

    python benchmarks/first_run.py --out results/first_run.md                # stages, generation, first runs
    python benchmarks/first_run.py --skip-runs                               # stages and generation only
    python benchmarks/first_run.py --baseline-src /tmp/old-lanebench         # also time another source tree

Wall seconds depend on what else runs on the machine, so every row also gives CPU seconds (user + system, all
threads) and the table header the load average seen. Stage rows are medians over sampled frames of the default
lap; the first runs are subprocesses with a fresh $LANEBENCH_CACHE each. Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from lanebench.world.aerial import render_aerial
from lanebench.world.camera_render import RENDERERS, render_scene
from lanebench.world.generate import SyntheticConfig, camera_schedules, generate_recording, simulate_run
from lanebench.world.noise import rng_for
from lanebench.world.photometric import apply_optics_and_sensor
from lanebench.world.scene import build_world
from lanebench.world.schedules import wobbled_mount

ROOT = Path(__file__).resolve().parent.parent


def timed(fn: Callable[[], object]) -> tuple[object, float, float]:
    """(result, wall s, CPU s of this process) of one call."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def stage_table(frames: int, exact_frames: int) -> pd.DataFrame:
    """Seconds of the one-off stages and milliseconds per frame of the per-frame ones, single thread."""
    cv2.setNumThreads(1)
    cfg = SyntheticConfig()
    world, w_build, c_build = timed(lambda: build_world(cfg.world_spec()))
    _, w_aerial, c_aerial = timed(lambda: render_aerial(world, cfg.aerial_style(), rng_for(cfg.seed, "aerial")))
    run, w_run, c_run = timed(lambda: simulate_run(cfg, world))
    n = len(run.groundtruth)
    (exposures, wobble), w_sched, c_sched = timed(lambda: camera_schedules(cfg, n))
    camera, style = cfg.camera(), cfg.onboard_style()
    rows = [
        ("world (floor texture, walls, clutter)", "once", w_build, c_build),
        ("aerial map", "once", w_aerial, c_aerial),
        ("drive and odometry", "once", w_run, c_run),
        ("exposure and wobble schedules", "once", w_sched, c_sched),
    ]
    render_scene(world, camera, run.groundtruth.pose(0), renderer="fast")  # warm the per-camera caches
    scenes = {}
    for renderer in RENDERERS:
        count = frames if renderer == "fast" else exact_frames
        walls, cpus = [], []
        for i in np.linspace(0, n - 1, count).astype(int):
            mount = wobbled_mount(camera.mount, wobble[i])
            img, w, c = timed(lambda i=i, mount=mount, r=renderer: render_scene(world, camera, run.groundtruth.pose(i), mount, r))
            scenes[renderer, int(i)] = img
            walls.append(w)
            cpus.append(c)
        rows.append((f"scene radiance, {renderer} renderer", "per frame", np.median(walls), np.median(cpus)))
    sensor, encode = [], []
    for i in np.linspace(0, n - 1, frames).astype(int):
        scene, rng = scenes["fast", int(i)], rng_for(cfg.seed, "sensor", i)
        img8, w, c = timed(lambda i=i, scene=scene, rng=rng: apply_optics_and_sensor(scene, exposures[i], style, rng))
        sensor.append((w, c))
        _, w, c = timed(lambda img8=img8: cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, cfg.frame_jpeg_quality]))
        encode.append((w, c))
    rows.append(("blur, vignetting, exposure, noise", "per frame", *np.median(sensor, axis=0)))
    rows.append(("JPEG encoding", "per frame", *np.median(encode, axis=0)))
    table = pd.DataFrame(rows, columns=["stage", "cost", "wall", "cpu"])
    per_frame = table["cost"] == "per frame"
    table.loc[per_frame, ["wall", "cpu"]] *= 1e3
    table["unit"] = np.where(per_frame, "ms", "s")
    table.attrs["frames"] = n
    return table[["stage", "cost", "unit", "wall", "cpu"]]


def generation_table(workers: list[int], repeats: int) -> pd.DataFrame:
    """Seconds to write the whole default recording, per number of render threads (median of repeats)."""
    rows = []
    for n in workers:
        walls, cpus = [], []
        for _ in range(repeats):
            out = Path(tempfile.mkdtemp(prefix="lanebench-first-run-"))
            try:
                rec = out / "rec"
                _, w, c = timed(lambda rec=rec, n=n: generate_recording(SyntheticConfig(), rec, progress=False, workers=n))
            finally:
                shutil.rmtree(out, ignore_errors=True)
            walls.append(w)
            cpus.append(c)
        rows.append({"render threads": n, "wall s": np.median(walls), "cpu s": np.median(cpus), "runs": repeats})
    return pd.DataFrame(rows)


def first_run(src: Path, overrides: list[str]) -> dict[str, object]:
    """Wall and CPU seconds of `python -m lanebench OVERRIDES` from src with an empty cache, and the fps it printed."""
    with tempfile.TemporaryDirectory(prefix="lanebench-first-run-") as tmp:
        env = {**os.environ, "LANEBENCH_CACHE": str(Path(tmp) / "cache"), "PYTHONPATH": str(src)}
        cmd = [sys.executable, "-m", "lanebench", f"hydra.run.dir={tmp}/out", "logging.progress=false", *overrides]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = os.getloadavg()[0]
        t = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"first_run: {' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    fps = re.search(r"^\s*fps\s+([\d.]+)", proc.stdout, re.MULTILINE)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "source": src.name if src != ROOT else "this tree",
        "command": " ".join(["python -m lanebench", *overrides]),
        "wall s": wall,
        "cpu s": cpu,
        "printed fps": float(fps.group(1)) if fps else np.nan,
        "load avg (1 min) at start": load,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="sampled frames for the fast per-frame stages")
    parser.add_argument("--exact-frames", type=int, default=8, help="sampled frames for the exact renderer")
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2], help="render threads to time generation with")
    parser.add_argument("--repeats", type=int, default=1, help="whole generations per thread count (median)")
    parser.add_argument("--skip-runs", action="store_true", help="do not time whole `python -m lanebench` runs")
    parser.add_argument("--baseline-src", type=Path, default=None, help="another source tree to time the first run of")
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this Markdown file")
    args = parser.parse_args()

    load0 = os.getloadavg()
    stages = stage_table(args.frames, args.exact_frames)
    n = stages.attrs["frames"]
    generation = generation_table(args.workers, args.repeats)
    runs = []
    if not args.skip_runs:
        for src in [ROOT] + ([args.baseline_src.resolve()] if args.baseline_src else []):
            for overrides in ([], ["logging.rerun=false"], ["logging.rerun=false", "dataset.max_frames=100"]):
                runs.append(first_run(src, overrides))
    load1 = os.getloadavg()

    fast = stages.set_index("stage").loc["scene radiance, fast renderer", "cpu"]
    exact = stages.set_index("stage").loc["scene radiance, exact renderer", "cpu"]
    text = [
        f"Machine: {os.cpu_count()} cores; load average (1, 5, 15 min) {load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f} at start, "
        f"{load1[0]:.1f} {load1[1]:.1f} {load1[2]:.1f} at the end (other processes share the cores: compare CPU seconds).",
        "",
        f"### Generation stages (default recording: {n} frames, 640x480; one thread; per-frame rows are medians)",
        "",
        stages.to_markdown(index=False, floatfmt=".2f"),
        "",
        f"Scene radiance, CPU per frame: exact {exact:.1f} ms, fast {fast:.1f} ms ({exact / fast:.1f}x).",
        "",
        "### Whole generation of the default recording (`generate_recording`, everything written)",
        "",
        generation.to_markdown(index=False, floatfmt=".1f"),
    ]
    if runs:
        table = pd.DataFrame(runs).to_markdown(index=False, floatfmt=".1f")
        text += ["", "### First run from an empty cache (generation included)", "", table]
    out = "\n".join(text)
    print(out)
    if args.out:
        command = " ".join(["python benchmarks/first_run.py", *sys.argv[1:]])
        args.out.write_text(
            "# First run: generation of the default recording and the first `python -m lanebench`\n\n"
            f"Regenerate: `{command}` (the baseline tree: `git archive e782011 | tar -x -C DIR`)\n\n{out}\n"
        )


if __name__ == "__main__":
    main()
