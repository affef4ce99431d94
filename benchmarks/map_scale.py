"""Set-up time, peak memory and per-frame time against the map's size, for the paper and the robust localizer.

    python benchmarks/map_scale.py --out results/map_scale.md                  # today's map up to 20000 x 20000 px
    python benchmarks/map_scale.py --sides 2500 5000 --frames 30               # quick look

A map of N x N pixels repeats the default recording's map.png (a tiled track), its lower-left copy at the
original place, so the default recording's frames localize on it unchanged. The folders are written once to
$LANEBENCH_CACHE/map_scale/ (frames linked, not copied). Every (size, localizer) is measured in a fresh
subprocess: set-up = loading the recording and building every map-wide structure the localizer uses (aerial
extraction, LaneMap for the robust tracker), peak memory = the subprocess's maximum resident set, then the
median ms per frame (extraction + localizer update, frames decoded before timing) over the first frames.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml

from lanebench.recording import image_size

ROOT = Path(__file__).resolve().parent.parent
LOCALIZERS = ("paper", "robust")


def default_recording() -> Path:
    """Folder of the default synthetic recording (generated on first use)."""
    from lanebench.config import compose
    from lanebench.datasets import load_dataset

    return load_dataset(compose([]).dataset, progress=False).root


def tiled_recording(source: Path, side: int, cache: Path) -> Path:
    """A copy of `source` whose map is `side` x `side` pixels of its map repeated (0: the original folder)."""
    if side == 0:
        return source
    root = cache / f"{source.name}-tiled{side}"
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
    cv2.imwrite(str(root / "map.png"), big, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    del big
    (root / "map.yaml").write_text((source / "map.yaml").read_text())
    index = {k: v for k, v in index.items() if k not in ("truth", "synthetic")}
    (root / "dataset.yaml").write_text(yaml.safe_dump({**index, "name": f"{index['name']}-tiled{side}"}, sort_keys=False))
    return root


def measure(root: Path, localizer: str, frames: int) -> dict[str, float]:
    """Set-up seconds, per-frame ms and peak MB of one localizer on one recording (run in a child process)."""
    from lanebench.app import _odometry_step, initial_pose
    from lanebench.config import compose
    from lanebench.localizers import FrameInput
    from lanebench.pipeline import build_pipeline

    t0 = time.perf_counter()
    cfg = compose(["dataset=folder", f"dataset.path={root}", f"localizer={localizer}", "logging.rerun=false"])
    pipe = build_pipeline(cfg)
    loc = pipe.make_localizer()  # the robust tracker builds the LaneMap here
    setup = time.perf_counter() - t0
    rec = pipe.recording
    images = [rec.image(i) for i in range(min(frames, len(rec)))]
    loc.start(initial_pose(rec, cfg.localizer))
    times, errors = [], []
    for i, image in enumerate(images):
        t = time.perf_counter()
        feats = pipe.extractor.extract(image)
        est = loc.update(FrameInput(i, float(rec.timestamps[i]), feats, _odometry_step(rec, i)))
        times.append(time.perf_counter() - t)
        errors.append(float(np.hypot(*(est.pose[:2] - pipe.truth(i)[:2]))))
    return {
        "setup_s": setup,
        "ms_per_frame": 1e3 * float(np.median(times)),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "median_error_m": float(np.median(errors)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sides", nargs="+", type=int, default=[0, 2500, 5000, 10000, 20000], help="0 = today's map")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    parser.add_argument("--child", nargs=2, metavar=("ROOT", "LOCALIZER"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(Path(args.child[0]), args.child[1], args.frames)))
        return

    source = default_recording()
    cache = Path(os.environ.get("LANEBENCH_CACHE", "~/.cache/lanebench")).expanduser() / "map_scale"
    rows = []
    for side in args.sides:
        root = tiled_recording(source, side, cache)
        h, w = image_size(root / "map.png")
        for name in LOCALIZERS:
            cmd = [sys.executable, __file__, "--frames", str(args.frames), "--child", str(root), name]
            env = {**os.environ, "PYTHONPATH": str(ROOT)}
            done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            if done.returncode != 0:
                raise SystemExit(f"{name} on {root} failed:\n{done.stderr[-2000:]}")
            cell = json.loads(done.stdout.strip().splitlines()[-1])
            rows.append({"map px": f"{w} x {h}", "Mpx": w * h / 1e6, "localizer": name, **cell})
            print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    small = table.groupby("localizer")["ms_per_frame"].transform("first")
    table["ms vs today"] = table["ms_per_frame"] / small
    table = table.rename(
        columns={"setup_s": "set-up s", "ms_per_frame": "ms / frame", "peak_mb": "peak MB", "median_error_m": "median error m"}
    )
    text = table.to_markdown(index=False, floatfmt=".3g")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    header = (
        f"Regenerate: `python benchmarks/map_scale.py --frames {args.frames}"
        + (f" --out {args.out}`" if args.out else "`")
        + f"\n\nDefault recording's map repeated to N x N px  (first row: today's map), first {args.frames} frames,"
        " one subprocess per row. Targets at 20000 x 20000: set-up < 60 s, peak < 4000 MB, ms / frame within 1.2x of today."
        f" Load average at the end: {load} (2 cores, shared with other jobs).\n\n"
    )
    print(text)
    if args.out:
        args.out.write_text(header + text + "\n")


if __name__ == "__main__":
    main()
