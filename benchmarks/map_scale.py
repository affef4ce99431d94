"""Set-up time, peak memory and per-frame time against the map's size, for the paper and the robust localizer.

    python benchmarks/map_scale.py --out results/map_scale.md                  # today's map up to 20000 x 20000 px
    python benchmarks/map_scale.py --sides 2500 5000 --frames 30               # quick look

A map of N x N pixels repeats the default recording's map.png (a tiled track), its lower-left copy at the
original place, so the default recording's frames localize on it unchanged. The folders are written once to
$LANEBENCH_CACHE/map_scale/ (frames linked, not copied). Every (size, localizer) is measured in a fresh
subprocess: set-up = loading the recording and building every map-wide structure the localizer uses (aerial
extraction, LaneMap for the robust tracker) with an empty map cache, then again in a new subprocess that finds
them in the cache; peak memory = the first subprocess's maximum resident set, then the
median ms per frame (extraction + localizer update, frames decoded before timing) over the first frames.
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

import cv2
import numpy as np
import pandas as pd
import tifffile
import yaml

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


def measure(root: Path, localizer: str, frames: int, cache: Path) -> dict[str, float]:
    """Set-up seconds (wall and CPU), per-frame ms and peak MB of one localizer on one recording, with the map
    cache in `cache` (run in a child process)."""
    from lanebench.app import _odometry_step, initial_pose
    from lanebench.config import compose
    from lanebench.localizers import FrameInput
    from lanebench.pipeline import build_pipeline

    t0, c0 = time.perf_counter(), cpu_seconds()
    overrides = ["dataset=folder", f"dataset.path={root}", f"dataset.cache_dir={cache}", f"localizer={localizer}"]
    cfg = compose([*overrides, "logging.rerun=false"])
    pipe = build_pipeline(cfg)
    loc = pipe.make_localizer()  # the robust tracker builds the LaneMap here
    setup, setup_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    rec = pipe.recording
    images = [rec.image(i) for i in range(min(frames, len(rec)))]
    loc.start(initial_pose(rec, cfg.localizer))
    times, cpu, errors = [], [], []
    for i, image in enumerate(images):
        t, c = time.perf_counter(), cpu_seconds()
        feats = pipe.extractor.extract(image)
        est = loc.update(FrameInput(i, float(rec.timestamps[i]), feats, _odometry_step(rec, i)))
        times.append(time.perf_counter() - t)
        cpu.append(cpu_seconds() - c)
        errors.append(float(np.hypot(*(est.pose[:2] - pipe.truth(i)[:2]))))
    return {
        "setup_s": setup,
        "setup_cpu_s": setup_cpu,
        "ms_per_frame": 1e3 * float(np.median(times)) if times else float("nan"),
        "cpu_ms_per_frame": 1e3 * float(np.mean(cpu)) if cpu else float("nan"),
        "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "median_error_m": float(np.median(errors)) if errors else float("nan"),
    }


def child(root: Path, localizer: str, frames: int, cache: str) -> dict[str, float]:
    """measure() in a fresh interpreter (its peak memory is its own)."""
    cmd = [sys.executable, __file__, "--frames", str(frames), "--child", str(root), localizer, cache]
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
    parser.add_argument("--child", nargs=3, metavar=("ROOT", "LOCALIZER", "CACHE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(Path(args.child[0]), args.child[1], args.frames, Path(args.child[2]))))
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
                cold = child(root, name, args.frames, fresh)
                warm = child(root, name, 0, fresh)
            size = {"map px": f"{w} x {h} {info.image.suffix[1:]}", "Mpx": w * h / 1e6, "localizer": name}
            rows.append({**size, **cold, "cached_setup_s": warm["setup_s"]})
            print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    small = table.groupby("localizer")["cpu_ms_per_frame"].transform("first")
    table["CPU ms vs today"] = table["cpu_ms_per_frame"] / small
    names = {"setup_s": "set-up s", "setup_cpu_s": "set-up CPU s", "cached_setup_s": "set-up s, cached", "peak_mb": "peak MB"}
    frame = {"ms_per_frame": "ms / frame", "cpu_ms_per_frame": "CPU ms / frame", "median_error_m": "median error m"}
    table = table.rename(columns={**names, **frame})
    text = table.to_markdown(index=False, floatfmt=".3g")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    header = (
        f"Regenerate: `python benchmarks/map_scale.py --frames {args.frames}"
        + (f" --sides {' '.join(map(str, args.sides))} --format {args.format}" if args.format != "png" else "")
        + (f" --out {args.out}`" if args.out else "`")
        + f"\n\nDefault recording's map repeated to N x N px (first row: today's map), first {args.frames} frames,"
        " one subprocess per row (cold: empty map cache; 'cached': a second subprocess on the cache the first filled)."
        " Targets at 20000 x 20000: set-up < 60 s, peak < 4000 MB, ms / frame within 1.2x of today."
        " Wall times are inflated by the machine's load; CPU seconds (all threads of the process;"
        " per frame: the mean) are the comparable numbers."
        f" Load average at the end: {load} (2 cores, shared with other jobs).\n\n"
    )
    print(text)
    if args.out:
        args.out.write_text(header + text + "\n")


if __name__ == "__main__":
    main()
