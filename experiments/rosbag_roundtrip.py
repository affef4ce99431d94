"""ROS bags in: a built-in recording written as ROS 1 and ROS 2 (sqlite3, MCAP) bags, imported back with
`lanebench-import`, must localize exactly as the original does (every metric to 1e-9).

Each bag carries the frames (raw sensor_msgs/Image or the frame files' bytes as CompressedImage),
sensor_msgs/CameraInfo, nav_msgs/Odometry and the ground truth as PoseStamped, tf, TransformStamped or
Odometry. The import takes the intrinsics from CameraInfo and the mount, lane width and initial pose
from the command line, as a user would. Regenerates results/rosbag_roundtrip.{csv,md}:

    python experiments/rosbag_roundtrip.py                 # 150 frames of the default oval, ~1 minute
    python experiments/rosbag_roundtrip.py --smoke --out /tmp/smoke
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from common import QUIET, SMOKE_WORLD, command, parser, runs_dir, write_table

from lanebench.app import run
from lanebench.commands import import_main
from lanebench.config import compose
from lanebench.datasets import load_dataset
from lanebench.importers.rosbag_export import BagTopics, write_bag
from lanebench.recording import Recording

# (storage, compressed images, ground-truth message kind): every reader path and message type once
BAGS = (
    ("rosbag1", False, "pose"),
    ("rosbag1", True, "tf"),
    ("sqlite3", False, "transform"),
    ("mcap", True, "odometry"),
)
TIMING = ("fps", "wall_time_s")


def comparable(summary: dict[str, Any]) -> dict[str, float]:
    """The numeric metrics of a run that must not depend on where the frames came from (no timings)."""
    return {
        k: float(v)
        for k, v in summary.items()
        if isinstance(v, int | float) and not isinstance(v, bool) and k not in TIMING and not k.startswith("time_")
    }


def difference(a: float, b: float) -> float:
    """|a - b|, 0 when both are NaN (undefined alike), infinite when only one is."""
    if np.isnan(a) or np.isnan(b):
        return 0.0 if np.isnan(a) and np.isnan(b) else float("inf")
    return abs(a - b)


def import_args(rec: Recording, bag: Path, out: Path, compressed: bool, gt_kind: str, topics: BagTopics) -> list[str]:
    """The lanebench-import command line for a bag written by write_bag."""
    m = rec.camera.mount
    args = [
        str(bag),
        str(out),
        "--image-topic",
        topics.image + ("/compressed" if compressed else ""),
        "--camera-info-topic",
        topics.camera_info,
        "--mount",
        f"x={m.x},y={m.y},z={m.z},pitch_deg={m.pitch_deg},yaw_deg={m.yaw_deg},roll_deg={m.roll_deg}",
        "--map",
        str(rec.map_info.image.parent / "map.yaml"),
        "--groundtruth-topic",
        topics.groundtruth,
        "--name",
        rec.name,
    ]
    if gt_kind == "tf":
        args += ["--groundtruth-frame", topics.vehicle_frame]
    if rec.odometry is not None:
        args += ["--odom-topic", topics.odometry]
    if rec.lane_width is not None:
        args += ["--lane-width", repr(rec.lane_width)]
    if rec.initial_pose is not None:
        args.append("--initial-pose=" + ",".join(repr(float(v)) for v in rec.initial_pose))  # '=': x may be negative
    return args


def roundtrip(world: Sequence[str], work: Path) -> pd.DataFrame:
    """One row per bag kind: the largest metric and pose difference between original and imported runs."""
    base = compose(["dataset=synthetic", *world, *QUIET])
    rec = load_dataset(base.dataset, progress=False)
    original = run(compose(["dataset=folder", f"dataset.path={rec.root}", *QUIET]), work / "run-original")
    ref, ref_poses = comparable(original.summary), original.table[["x", "y", "yaw"]].to_numpy()
    topics = BagTopics()
    rows = []
    for storage, compressed, gt_kind in BAGS:
        tag = f"{storage}-{'compressed' if compressed else 'raw'}-{gt_kind}"
        bag, folder = work / (f"{tag}.bag" if storage == "rosbag1" else tag), work / f"imported-{tag}"
        for p in (bag, folder):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        write_bag(rec, bag, storage, compressed=compressed, groundtruth_as=gt_kind, topics=topics)
        t0 = time.perf_counter()
        import_main(import_args(rec, bag, folder, compressed, gt_kind, topics))
        import_s = time.perf_counter() - t0
        got = run(compose(["dataset=folder", f"dataset.path={folder}", *QUIET]), work / f"run-{tag}")
        metrics = comparable(got.summary)
        diffs = [difference(metrics.get(k, np.nan), v) for k, v in ref.items()]
        size = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.rglob("*")) if f.is_file())
        rows.append(
            {
                "bag": storage,
                "images": "CompressedImage" if compressed else "Image",
                "groundtruth": gt_kind,
                "frames": got.summary["n_frames"],
                "metrics_compared": len(ref),
                "max_metric_diff": max(diffs),
                "max_pose_diff": float(np.abs(got.table[["x", "y", "yaw"]].to_numpy() - ref_poses).max()),
                "success_rate": metrics.get("success_rate", np.nan),
                "bag_MB": size / 1e6,
                "import_s": import_s,
            }
        )
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/rosbag_roundtrip").parse_args(argv)
    world = (*SMOKE_WORLD[1:], "dataset.world.n_frames=6") if args.smoke else ("dataset.world.n_frames=150",)
    table = roundtrip(world, runs_dir(args, "rosbag_roundtrip"))
    notes = (
        "A built-in recording (" + " ".join(world) + ") written as each bag kind, imported with lanebench-import "
        "(intrinsics from CameraInfo, mount / lane width / initial pose on the command line), then localized. "
        "max_metric_diff: largest |difference| over every metric of metrics.json but the timings; "
        "max_pose_diff: over every estimated x, y (m) and yaw (rad). Both must be <= 1e-9."
    )
    write_table(table, Path(args.out), "rosbag_roundtrip", command("rosbag_roundtrip.py", args), notes, floatfmt=".3g")
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
