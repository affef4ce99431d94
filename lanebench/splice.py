"""Kidnapped-vehicle recordings: two stretches of one recording spliced into one (the shared folder format).

The camera jumps from the end of the first stretch to the start of the second, while the odometry keeps
counting as if nothing had happened: across the splice it takes the step the car made into the second
stretch's first frame, composed onto the first stretch's last odometry pose. Ground truth follows the
camera (it jumps). Timestamps run on at the source's frame period. dataset.yaml records the frame of
the jump (`kidnap_frame`), so an experiment knows when to expect `lost`.

    python -m lanebench.splice SOURCE OUT --first 0:60 --second 400:460
"""

from __future__ import annotations

import argparse
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from lanebench.errors import RecordingError
from lanebench.geometry import compose, relative
from lanebench.recording import Trajectory, copy_map, load_recording, write_camera_yaml, write_trajectory_csv


def _link(src: Path, dst: Path) -> None:
    """Hard-link a frame (no copy on the same file system), else copy it."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def splice_recording(source: Path, out: Path, first: tuple[int, int], second: tuple[int, int]) -> Path:
    """Write frames [first) then [second) of `source` (which needs ground truth and odometry) to `out`."""
    rec = load_recording(source)
    if rec.groundtruth is None or rec.odometry is None:
        raise RecordingError(source, "splicing needs groundtruth.csv and odometry.csv")
    n = len(rec)
    for a, b in (first, second):
        if not 0 <= a < b <= n:
            raise RecordingError(source, f"stretch [{a}, {b}) is not within its {n} frames")
    if second[0] == 0:
        raise RecordingError(source, "the second stretch needs a frame before it (the step into it)")
    src = [*range(*first), *range(*second)]
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames").mkdir(exist_ok=True)
    for i, k in enumerate(src):
        path = rec.frame_paths[k]
        _link(path, out / "frames" / f"{i:06d}{path.suffix}")
    period = float(np.median(np.diff(rec.timestamps)))
    stamps = rec.timestamps[first[0]] + period * np.arange(len(src))
    odom = [rec.odometry.pose(first[0])]
    for j in range(1, len(src)):
        prev = src[j - 1] if src[j] == src[j - 1] + 1 else src[j] - 1  # across the splice: the normal step
        odom.append(compose(odom[-1], relative(rec.odometry.pose(prev), rec.odometry.pose(src[j]))))
    frames = np.arange(len(src))
    gt = np.array([rec.groundtruth.pose(k) for k in src])
    write_trajectory_csv(out / "groundtruth.csv", Trajectory.from_poses(frames, stamps, gt))
    write_trajectory_csv(out / "odometry.csv", Trajectory.from_poses(frames, stamps, np.array(odom)))
    (out / "frames.csv").write_text("frame,timestamp\n" + "".join(f"{i},{t:.6f}\n" for i, t in enumerate(stamps)))
    assert rec.map_info.source is not None
    copy_map(rec.map_info.source, out)
    write_camera_yaml(out / "camera.yaml", rec.camera)
    index = {
        "name": f"{rec.name}-kidnap-{first[0]}-{first[1]}-{second[0]}-{second[1]}",
        "map": "map.yaml",
        "camera": "camera.yaml",
        "frames": "frames",
        "frame_index": "frames.csv",
        "groundtruth": "groundtruth.csv",
        "odometry": "odometry.csv",
        "initial_pose": [float(v) for v in gt[0]],
        **({"lane_width": rec.lane_width} if rec.lane_width is not None else {}),
        "kidnap_frame": first[1] - first[0],
    }
    (out / "dataset.yaml").write_text(yaml.safe_dump(index, sort_keys=False))
    return out


def _stretch(text: str) -> tuple[int, int]:
    a, _, b = text.partition(":")
    return int(a), int(b)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--first", type=_stretch, required=True, help="frames A:B of the source before the jump")
    p.add_argument("--second", type=_stretch, required=True, help="frames C:D after it")
    args = p.parse_args(argv)
    print(splice_recording(args.source, args.out, args.first, args.second))


if __name__ == "__main__":
    main()
