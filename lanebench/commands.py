"""Console scripts that bring a user's own data in: `lanebench-import` (ROS bag -> recording
folder) and `lanebench-calibrate` (chessboard photos -> camera.yaml). Bad input is one line
on stderr naming the file or topic and what to do, exit status 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from lanebench.errors import LanebenchError

_MOUNT_HELP = (
    "camera mount in the vehicle frame, e.g. z=0.2,pitch_deg=20[,x=0.1,y=0,yaw_deg=0,roll_deg=0] "
    "(metres; pitch > 0 tilts down); overrides the camera file's mount block"
)


def _numbers(text: str, n: int, option: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise LanebenchError(f"{option} {text!r}: expected {n} comma-separated numbers")
    return values


def _run(
    prog: str, body: Callable[[argparse.Namespace], None], parser: argparse.ArgumentParser, argv: Sequence[str] | None
) -> None:
    args = parser.parse_args(argv)
    try:
        body(args)
    except LanebenchError as exc:
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        sys.exit(2)


def _import_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lanebench-import",
        description="Write a lanebench recording folder from a ROS 1 bag or a ROS 2 bag (sqlite3 or MCAP).",
    )
    p.add_argument("bag", type=Path, help="ROS 1 .bag file, or ROS 2 bag folder (with metadata.yaml)")
    p.add_argument("out", type=Path, help="recording folder to write (new or empty)")
    p.add_argument("--image-topic", required=True, help="sensor_msgs/Image or CompressedImage topic")
    p.add_argument("--odom-topic", help="odometry: nav_msgs/Odometry, PoseStamped, TransformStamped or tf")
    p.add_argument("--odom-frame", help="child frame to follow when --odom-topic is a tf topic")
    p.add_argument("--groundtruth-topic", help="ground truth: nav_msgs/Odometry, PoseStamped, TransformStamped or tf")
    p.add_argument("--groundtruth-frame", help="child frame to follow when --groundtruth-topic is a tf topic")
    p.add_argument(
        "--groundtruth-in-crs", action="store_true", help="ground truth is in the GeoTIFF map's CRS (e.g. UTM from RTK GNSS)"
    )
    cam = p.add_mutually_exclusive_group(required=True)
    cam.add_argument("--camera", type=Path, help="camera.yaml (lanebench layout or ROS camera_info YAML with a mount block)")
    cam.add_argument("--camera-info-topic", help="sensor_msgs/CameraInfo topic for the intrinsics (then --mount is needed)")
    p.add_argument("--mount", help=_MOUNT_HELP)
    p.add_argument("--map", required=True, type=Path, help="map.yaml (+ its image), or a GeoTIFF orthomosaic")
    p.add_argument("--crs-offset", help="E,N: world = CRS - offset for a GeoTIFF --map (default: its lower-left corner)")
    p.add_argument("--name", help="recording name (default: the bag's name)")
    p.add_argument("--lane-width", type=float, help="metres between adjacent marking centres (dataset.yaml lane_width)")
    p.add_argument("--initial-pose", help="x,y,yaw of the first frame in the world frame, when there is no ground truth")
    p.add_argument("--frame-format", choices=("png", "jpg"), default="png", help="png is lossless (default)")
    return p


def _do_import(args: argparse.Namespace) -> None:
    from lanebench.camera_files import parse_mount
    from lanebench.importers.rosbag import ImportOptions, import_bag

    opts = ImportOptions(
        image_topic=args.image_topic,
        map_path=args.map,
        odom_topic=args.odom_topic,
        odom_frame=args.odom_frame,
        groundtruth_topic=args.groundtruth_topic,
        groundtruth_frame=args.groundtruth_frame,
        groundtruth_in_crs=args.groundtruth_in_crs,
        camera_info_topic=args.camera_info_topic,
        camera_file=args.camera,
        mount=parse_mount(args.mount) if args.mount else None,
        name=args.name,
        lane_width=args.lane_width,
        initial_pose=_numbers(args.initial_pose, 3, "--initial-pose") if args.initial_pose else None,
        crs_offset=_numbers(args.crs_offset, 2, "--crs-offset") if args.crs_offset else None,
        frame_format=args.frame_format,
    )
    if opts.lane_width is not None and opts.lane_width <= 0:
        raise LanebenchError(f"--lane-width {opts.lane_width}: must be > 0 (metres)")
    report = import_bag(args.bag, args.out, opts)
    print("\n".join(report.lines))
    print(f"run it: python -m lanebench dataset=folder dataset.path={args.out}")


def import_main(argv: Sequence[str] | None = None) -> None:
    """`lanebench-import BAG OUT --image-topic ... --map MAP (--camera FILE | --camera-info-topic T --mount ...)`."""
    _run("lanebench-import", _do_import, _import_parser(), argv)


def _calibrate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lanebench-calibrate",
        description="Calibrate a camera from chessboard photos (OpenCV) and write camera.yaml (ROS camera_info + mount).",
    )
    p.add_argument("images", nargs="+", type=Path, help="chessboard photos, or folders of them")
    p.add_argument("--pattern", required=True, help="inner corners per row x per column, e.g. 9x6")
    p.add_argument("--square", required=True, type=float, help="chessboard square size in metres")
    p.add_argument("--out", required=True, type=Path, help="camera.yaml to write")
    p.add_argument("--mount", help=_MOUNT_HELP + "; without it the mount block is left for you to fill in")
    return p


def _photos(paths: list[Path]) -> list[Path]:
    from lanebench.recording import IMAGE_SUFFIXES

    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise LanebenchError(f"{p}: no .png or .jpg photos in this folder")
            out.extend(found)
        else:
            out.append(p)
    return out


def _do_calibrate(args: argparse.Namespace) -> None:
    from lanebench.calibration import calibrate, parse_pattern
    from lanebench.camera_files import MOUNT_KEYS, camera_info_yaml, parse_mount

    result = calibrate(_photos(args.images), parse_pattern(args.pattern), args.square)
    given = parse_mount(args.mount) if args.mount else {}
    placeholder = {"x": 0.0, "y": 0.0, "z": None, "pitch_deg": None, "yaw_deg": 0.0, "roll_deg": 0.0}
    mount = {k: given.get(k, placeholder[k]) for k in MOUNT_KEYS}
    comment = (
        f"lanebench-calibrate: {len(result.used)} photos of a {args.pattern} chessboard ({args.square} m squares), "
        f"reprojection RMS {result.rms_px:.3f} px"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(camera_info_yaml(result.intrinsics, mount, comment=comment))
    print(result.report())
    if result.rms_px > 1.0:
        print("reprojection RMS above 1 px: check --square and --pattern, and drop blurred photos")
    unfilled = [k for k, v in mount.items() if v is None]
    print(f"wrote {args.out}" + (f"; fill in mount {', '.join(unfilled)} (or rerun with --mount)" if unfilled else ""))


def calibrate_main(argv: Sequence[str] | None = None) -> None:
    """`lanebench-calibrate IMAGES... --pattern 9x6 --square 0.025 --out camera.yaml [--mount ...]`."""
    _run("lanebench-calibrate", _do_calibrate, _calibrate_parser(), argv)
