"""Set-up time, peak memory and per-frame time against the map's size, for the paper and the robust localizer.

    python benchmarks/map_scale.py --out results/map_scale.md                  # today's map up to 20000 x 20000 px
    python benchmarks/map_scale.py --sides 2500 5000 --frames 30               # quick look

A map of N x N pixels repeats the default recording's map.png (a tiled track), its lower-left copy at the
original place, so the default recording's frames localize on it unchanged. The folders are written once to
$LANEBENCH_CACHE/map_scale/ (frames linked, not copied). Every (size, localizer) is measured in a fresh
subprocess: set-up = loading the recording and building every map-wide structure the localizer uses (aerial
extraction, LaneMap for the robust tracker) with an empty map cache, then again in a new subprocess that finds
them in the cache; peak memory = the first subprocess's maximum resident set at the end of the set-up, then the
median ms per frame (extraction + localizer update, frames decoded before timing) over the first frames, and the
median CPU ms per frame against the same localizer on today's map run in the same subprocess, frames interleaved
(the ratio a busy machine cannot skew, unlike rows measured minutes apart).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import tifffile
import yaml
from report import load_average, publish, regenerate

from lanebench.recording import load_map_info

ROOT = Path(__file__).resolve().parent.parent
LOCALIZERS = ("paper", "robust")


def default_recording() -> Path:
    """Folder of the default synthetic recording (generated on first use)."""
    from lanebench.config import compose
    from lanebench.datasets import load_dataset

    return load_dataset(compose([]).dataset, progress=False).root


def tiled_recording(source: Path, side: int, cache: Path, fmt: str) -> Path:
    """A copy of `source` whose map is `side` x `side` pixels of its map repeated, as a PNG or a tiled TIFF
    (256 x 256 px zlib tiles, placed by map.yaml); side 0: the original folder."""
    if side == 0:
        return source
    root = cache / f"{source.name}-tiled{side}" if fmt == "png" else cache / f"{source.name}-tiled{side}-tif"
    if (root / "dataset.yaml").exists():
        return root
    root.mkdir(parents=True, exist_ok=True)
    index = yaml.safe_load((source / "dataset.yaml").read_text())
    for name in ("camera", "frames", "frame_index", "groundtruth", "odometry"):
        link = root / index[name]
        if not link.exists():
            link.symlink_to(source / index[name])
    tile = cv2.imread(str(source / "map.png"), cv2.IMREAD_COLOR)
    h, w = tile.shape[:2]
    reps = (-(-side // h), -(-side // w), 1)
    big = np.tile(tile, reps)[-side:, :side]  # the bottom-left copy is the original, at the original origin
    placement = yaml.safe_load((source / "map.yaml").read_text())
    if fmt == "png":
        cv2.imwrite(str(root / "map.png"), big, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        big = cv2.cvtColor(big, cv2.COLOR_BGR2RGB)
        tifffile.imwrite(root / "map.tif", big, photometric="rgb", tile=(256, 256), compression="zlib")
    del big
    (root / "map.yaml").write_text(yaml.safe_dump({**placement, "image": f"map.{fmt}"}))
    index = {k: v for k, v in index.items() if k not in ("truth", "synthetic")}
    (root / "dataset.yaml").write_text(yaml.safe_dump({**index, "name": f"{index['name']}-tiled{side}"}, sort_keys=False))
    return root


def cpu_seconds() -> float:
    """CPU seconds of this process so far, all threads (what a busy machine does not inflate)."""
    return time.process_time()


def measure(root: Path, localizer: str, frames: int, cache: Path, today: Path | None = None) -> dict[str, float]:
    """Set-up seconds (wall and CPU), per-frame ms and peak MB of one localizer on one recording, with the map
    cache in `cache` (run in a child process). With `today` (the original recording), the same localizer on it runs
    in the same process, frames interleaved ten by ten, for a per-frame ratio that the machine's load cannot skew."""
    from lanebench.config import compose
    from lanebench.pipeline import build_pipeline

    def set_up(recording: Path, cache_dir: Path) -> tuple[Any, Any]:
        overrides = ["dataset=folder", f"dataset.path={recording}", f"dataset.cache_dir={cache_dir}", f"localizer={localizer}"]
        pipe = build_pipeline(compose([*overrides, "logging.rerun=false"]))
        return pipe, pipe.make_localizer()  # the robust tracker builds the LaneMap here

    t0, c0 = time.perf_counter(), cpu_seconds()
    big = set_up(root, cache)
    setup, setup_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    peak = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    runs = {"big": Run(*big, frames)}
    if today is not None and frames:
        with tempfile.TemporaryDirectory() as small_cache:
            runs["today"] = Run(*set_up(today, Path(small_cache)), frames)
    for block in range(0, frames, 10):
        for run in runs.values():
            run.frames(range(block, min(block + 10, frames)))
    out = {
        "setup_s": setup,
        "setup_cpu_s": setup_cpu,
        "ms_per_frame": runs["big"].median_ms(),
        "cpu_ms_per_frame": runs["big"].mean_cpu_ms(),
        "peak_mb": peak,
        "median_error_m": float(np.median(runs["big"].errors)) if frames else float("nan"),
    }
    if "today" in runs:
        out["cpu_ratio_side_by_side"] = runs["big"].median_cpu_ms() / runs["today"].median_cpu_ms()
    return out


class Run:
    """One localizer stepping through the first frames of its recording (decoded before timing)."""

    def __init__(self, pipe: Any, loc: Any, frames: int) -> None:
        from lanebench.app import initial_pose

        self.pipe, self.loc = pipe, loc
        rec = pipe.recording
        self.images = [rec.image(i) for i in range(min(frames, len(rec)))]
        loc.start(initial_pose(rec, pipe.cfg.localizer))
        self.times: list[float] = []
        self.cpu: list[float] = []
        self.errors: list[float] = []

    def frames(self, indices: range) -> None:
        from lanebench.app import _odometry_step
        from lanebench.localizers import FrameInput

        rec = self.pipe.recording
        for i in indices:
            if i >= len(self.images):
                return
            t, c = time.perf_counter(), cpu_seconds()
            feats = self.pipe.extractor.extract(self.images[i])
            est = self.loc.update(FrameInput(i, float(rec.timestamps[i]), feats, _odometry_step(rec, i)))
            self.times.append(time.perf_counter() - t)
            self.cpu.append(cpu_seconds() - c)
            self.errors.append(float(np.hypot(*(est.pose[:2] - self.pipe.truth(i)[:2]))))

    def median_ms(self) -> float:
        return 1e3 * float(np.median(self.times)) if self.times else float("nan")

    def mean_cpu_ms(self) -> float:
        return 1e3 * float(np.mean(self.cpu)) if self.cpu else float("nan")

    def median_cpu_ms(self) -> float:
        return 1e3 * float(np.median(self.cpu)) if self.cpu else float("nan")


def child(root: Path, localizer: str, frames: int, cache: str, today: Path | None = None) -> dict[str, float]:
    """measure() in a fresh interpreter (its peak memory is its own)."""
    cmd = [sys.executable, __file__, "--frames", str(frames), "--child", str(root), localizer, cache, str(today or "")]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{localizer} on {root} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sides", nargs="+", type=int, default=[0, 2500, 5000, 10000, 20000], help="0 = today's map")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--format", choices=("png", "tif"), default="png", help="the large maps' image format")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    parser.add_argument("--child", nargs=4, metavar=("ROOT", "LOCALIZER", "CACHE", "TODAY"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        today = Path(args.child[3]) if args.child[3] else None
        print(json.dumps(measure(Path(args.child[0]), args.child[1], args.frames, Path(args.child[2]), today)))
        return

    source = default_recording()
    cache = Path(os.environ.get("LANEBENCH_CACHE", "~/.cache/lanebench")).expanduser() / "map_scale"
    rows = []
    for side in args.sides:
        root = tiled_recording(source, side, cache, args.format)
        info = load_map_info(root / "map.yaml")
        h, w = info.height, info.width
        for name in LOCALIZERS:
            with tempfile.TemporaryDirectory() as fresh:  # cold: an empty map cache; warm: the same cache again
                cold = child(root, name, args.frames, fresh, None if root == source else source)
                warm = child(root, name, 0, fresh)
            size = {"map px": f"{w} x {h} {info.image.suffix[1:]}", "Mpx": w * h / 1e6, "localizer": name}
            rows.append({**size, **cold, "cached_setup_s": warm["setup_s"]})
            print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    if "cpu_ratio_side_by_side" not in table:
        table["cpu_ratio_side_by_side"] = np.nan
    table["cpu_ratio_side_by_side"] = table["cpu_ratio_side_by_side"].fillna(1.0)  # today's own rows
    names = {"setup_s": "set-up s", "setup_cpu_s": "set-up CPU s", "cached_setup_s": "set-up s, cached", "peak_mb": "peak MB"}
    names["cpu_ratio_side_by_side"] = "median CPU ms vs today, side by side"
    frame = {"ms_per_frame": "ms / frame", "cpu_ms_per_frame": "CPU ms / frame", "median_error_m": "median error m"}
    table = table.rename(columns={**names, **frame})
    text = table.to_markdown(index=False, floatfmt=".3g")
    load = load_average()
    header = (
        regenerate(
            f"python benchmarks/map_scale.py --frames {args.frames}"
            + (f" --sides {' '.join(map(str, args.sides))} --format {args.format}" if args.format != "png" else ""),
            args.out,
        )
        + f"\n\nDefault recording's map repeated to N x N px (first row: today's map), first {args.frames} frames,"
        " one subprocess per row (cold: empty map cache; 'cached': a second subprocess on the cache the first filled)."
        " Targets at 20000 x 20000: set-up < 60 s, peak < 4000 MB, ms / frame within 1.2x of today."
        " Wall times are inflated by the machine's load; CPU seconds (all threads of the process;"
        " per frame: the mean) are the comparable numbers, and the side-by-side ratio the per-frame target's:"
        " today's map in the same subprocess, frames interleaved ten by ten."
        f" Load average at the end: {load} (2 cores, shared with other jobs).\n\n"
    )
    publish(text, header, args.out)


if __name__ == "__main__":
    main()
