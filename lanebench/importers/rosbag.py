"""`lanebench-import`: a ROS 1 bag or ROS 2 bag (sqlite3 or MCAP) to a recording folder.

Two passes over the bag: the first reads stamps, poses and camera info (image pixels are not
kept); the second decodes the frames in stamp order and streams them into write_recording.
Each frame gets the ground-truth and odometry pose interpolated at its stamp; frames outside
a pose stream's span (beyond half a frame period) are dropped, and every drop is reported.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from lanebench.camera import Camera, Intrinsics, Mount
from lanebench.camera_files import MOUNT_KEYS, intrinsics_fields
from lanebench.errors import LanebenchError
from lanebench.geotiff import crs_offset_of, is_tiff
from lanebench.importers.messages import (
    CAMERA_INFO_TYPE,
    IMAGE_TYPES,
    POSE_TYPES,
    camera_info_parts,
    image_bgr,
    image_problem,
    planar_poses,
    stamp_ns,
)
from lanebench.recording import Trajectory, load_camera, load_map_info, load_recording, write_recording


class BagError(LanebenchError):
    """A bag, topic or option the importer cannot use (one line naming it and what to do)."""


@dataclass
class ImportOptions:
    """What to read from the bag and how to complete the recording folder."""

    image_topic: str
    map_path: Path
    odom_topic: str | None = None
    groundtruth_topic: str | None = None
    groundtruth_frame: str | None = None  # child frame to follow on a tf2_msgs/TFMessage topic
    groundtruth_in_crs: bool = False  # ground truth in the GeoTIFF map's CRS (e.g. UTM): shift it by crs_offset
    odom_frame: str | None = None
    camera_info_topic: str | None = None
    camera_file: Path | None = None
    mount: dict[str, float] | None = None
    name: str | None = None
    lane_width: float | None = None
    initial_pose: tuple[float, ...] | None = None
    crs_offset: tuple[float, ...] | None = None
    frame_format: str = "png"


@dataclass
class PoseStream:
    """Planar poses of one topic, sorted by stamp."""

    topic: str
    t: np.ndarray  # seconds
    poses: np.ndarray  # Nx3
    frames: str  # 'parent -> child' as the messages name them

    def span(self, half_period: float) -> tuple[float, float]:
        return float(self.t[0]) - half_period, float(self.t[-1]) + half_period

    def at(self, times: np.ndarray) -> np.ndarray:
        """Poses at `times` (inside the span): linear in x, y and in the shortest yaw turn; clamped at the ends."""
        k = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 1)
        k1 = np.minimum(k + 1, len(self.t) - 1)
        dt = self.t[k1] - self.t[k]
        frac = np.where(dt > 0, np.clip((times - self.t[k]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0), 0.0)
        a, b = self.poses[k], self.poses[k1]
        turn = np.arctan2(np.sin(b[:, 2] - a[:, 2]), np.cos(b[:, 2] - a[:, 2]))
        out = a + frac[:, None] * np.column_stack([b[:, :2] - a[:, :2], turn])
        out[:, 2] = np.where(frac > 0, np.arctan2(np.sin(out[:, 2]), np.cos(out[:, 2])), a[:, 2])
        return out


@dataclass
class ImportReport:
    """What went into the folder and what was dropped, one line each."""

    out: Path
    n_frames: int = 0
    lines: list[str] = field(default_factory=list)

    def add(self, line: str) -> None:
        self.lines.append(line)


def _bag_paths(bag: Path) -> list[Path]:
    """AnyReader's argument: a ROS 1 .bag file, or a ROS 2 bag folder (a .db3 / .mcap inside it also names it)."""
    if not bag.exists():
        raise BagError(f"{bag}: no such bag (give a ROS 1 .bag file or a ROS 2 bag folder)")
    if bag.is_file() and bag.suffix in (".db3", ".mcap") and (bag.parent / "metadata.yaml").is_file():
        return [bag.parent]
    return [bag]


@contextmanager
def open_bag(bag: Path) -> Iterator[AnyReader]:
    """An open AnyReader over the bag; unreadable bags are one-line BagErrors."""
    try:
        reader = AnyReader(_bag_paths(bag), default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BagError(f"{bag}: cannot read the bag ({why})") from None
    try:
        yield reader
    finally:
        reader.close()


def _topic_list(reader: AnyReader) -> str:
    seen = {c.topic: c.msgtype for c in reader.connections}
    return ", ".join(f"{t} ({m})" for t, m in sorted(seen.items())) or "none"


def _connections(reader: AnyReader, bag: Path, topic: str, allowed: tuple[str, ...], option: str) -> list[Any]:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise BagError(f"{bag}: no topic {topic} for {option}; the bag has: {_topic_list(reader)}")
    wrong = sorted({c.msgtype for c in conns if c.msgtype not in allowed})
    if wrong:
        raise BagError(f"{bag}: topic {topic} carries {wrong[0]}, but {option} needs one of {', '.join(allowed)}")
    if sum(c.msgcount for c in conns) == 0:
        raise BagError(f"{bag}: topic {topic} has no messages")
    return conns


def _stamp(msg: Any, bag_time: int) -> int:
    """Sensor stamp when the message has one, else the time the bag recorded it."""
    s = stamp_ns(msg)
    return s if s > 0 else bag_time


def _pose_stream(reader: AnyReader, bag: Path, topic: str, option: str, child: str | None, report: ImportReport) -> PoseStream:
    conns = _connections(reader, bag, topic, POSE_TYPES, option)
    if conns[0].msgtype in ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage") and not child:
        raise BagError(
            f"{bag}: {topic} is a tf topic: also give the frame to follow ({option.replace('-topic', '-frame')}, e.g. base_link)"
        )
    rows, frames = [], set()
    for conn, bag_time, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        for s, x, y, yaw, parent, ch in planar_poses(msg, conn.msgtype, child):
            rows.append((s if s > 0 else bag_time, x, y, yaw))
            frames.add(f"{parent or '?'} -> {ch}" if ch else parent or "?")
    if not rows:
        raise BagError(f"{bag}: {topic} has no transform with child frame {child!r}")
    if len(frames) > 1:
        raise BagError(
            f"{bag}: {topic} mixes poses of several frames ({', '.join(sorted(frames))}): record one parent -> child pair"
        )
    arr = np.array(sorted(rows), dtype=np.float64)
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 0])
    if not keep.all():
        report.add(f"{topic}: dropped {int((~keep).sum())} poses with a repeated stamp")
    arr = arr[keep]
    return PoseStream(topic, arr[:, 0] * 1e-9, arr[:, 1:], frames.pop())


def _frame_stamps(reader: AnyReader, conns: list[Any], bag: Path, topic: str) -> tuple[np.ndarray, list[int], Any]:
    """(stamps ns in bag order, positions in bag order of the readable images, first image message)."""
    stamps, readable, first = [], [], None
    for pos, (conn, bag_time, raw) in enumerate(reader.messages(connections=conns)):
        msg = reader.deserialize(raw, conn.msgtype)
        problem = image_problem(msg, conn.msgtype)
        if problem is not None:
            raise BagError(f"{bag}: {topic}: {problem}")
        stamps.append(_stamp(msg, bag_time))
        readable.append(pos)
        first = msg if first is None else first
    return np.array(stamps, dtype=np.int64), readable, first


def _camera_from_info(reader: AnyReader, bag: Path, topic: str, mount: dict[str, float] | None, report: ImportReport) -> Camera:
    conns = _connections(reader, bag, topic, (CAMERA_INFO_TYPE,), "--camera-info-topic")
    infos = [camera_info_parts(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=conns)]
    width, height, k, d, model, (bx, by, rw, rh) = infos[0]
    if bx > 1 or by > 1 or (rw and (rw, rh) != (width, height)):
        raise BagError(f"{bag}: {topic} describes a binned or cropped image (binning {bx}x{by}, roi {rw}x{rh}): not supported")
    changed = sum(
        1 for w, h, kk, dd, *_ in infos[1:] if (w, h) != (width, height) or not np.array_equal(kk, k) or not np.array_equal(dd, d)
    )
    if changed:
        report.add(f"{topic}: {changed} of {len(infos)} CameraInfo messages differ from the first; the first is used")
    f = intrinsics_fields(f"{bag}:{topic}", width, height, k, d, model)
    if not mount or "z" not in mount:
        raise BagError(f"{bag}: CameraInfo has no mount: give --mount z=HEIGHT,pitch_deg=DEG[,x=..,y=..,yaw_deg=..,roll_deg=..]")
    intr = Intrinsics(int(f["width"]), int(f["height"]), f["fx"], f["fy"], f["cx"], f["cy"], tuple(f["distortion"]))
    return Camera(intr, Mount(**{key: float(mount.get(key, 0.0)) for key in MOUNT_KEYS}))


def _map_yaml(opts: ImportOptions, out: Path) -> Path:
    """The map.yaml to copy in: the given one, or one written next to a bare GeoTIFF (validated either way)."""
    src = opts.map_path
    if not src.is_file():
        raise BagError(f"{src}: map file not found (give a map.yaml or a GeoTIFF orthomosaic)")
    if is_tiff(src):
        data: dict[str, Any] = {"image": str(src.resolve())}
        if opts.crs_offset is not None:
            data["crs_offset"] = [float(v) for v in opts.crs_offset]
        src = out / ".import-map.yaml"
        src.write_text(yaml.safe_dump(data))
    elif opts.crs_offset is not None:
        raise BagError("--crs-offset applies to a GeoTIFF given as --map; write crs_offset into the map.yaml instead")
    load_map_info(src)
    return src


def _keep_frames(times: np.ndarray, streams: list[PoseStream], half: float, report: ImportReport) -> np.ndarray:
    """Mask of frames inside every pose stream's span; reports what is dropped and what is unused."""
    keep = np.ones(len(times), bool)
    for s in streams:
        lo, hi = s.span(half)
        before, after = times < lo, times > hi
        if before.any() or after.any():
            report.add(
                f"{s.topic}: dropped {int(before.sum())} frames before its first and {int(after.sum())} after its last pose"
            )
        keep &= ~before & ~after
        gaps = np.diff(s.t)
        if len(gaps) and gaps.max() > 4 * half:
            report.add(f"{s.topic}: poses interpolated across gaps up to {gaps.max():.3f} s (frame period {2 * half:.3f} s)")
    if keep.any():
        lo_t, hi_t = times[keep][0] - half, times[keep][-1] + half
        for s in streams:
            unused = int(np.sum((s.t < lo_t) | (s.t > hi_t)))
            if unused:
                report.add(f"{s.topic}: {unused} of {len(s.t)} poses lie outside the frames' time span (unused)")
    return keep


def import_bag(bag: Path, out: Path, opts: ImportOptions) -> ImportReport:
    """Write the recording folder `out` from `bag`; raises BagError / RecordingError on unusable input,
    leaving no half-written folder behind."""
    if out.exists() and any(out.iterdir()):
        raise BagError(f"{out}: output folder exists and is not empty: choose a new one")
    if (opts.camera_file is None) == (opts.camera_info_topic is None):
        raise BagError("give exactly one of --camera camera.yaml or --camera-info-topic TOPIC (with --mount)")
    existed = out.exists()
    try:
        return _import(bag, out, opts)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        if existed:
            out.mkdir()
        raise


def _import(bag: Path, out: Path, opts: ImportOptions) -> ImportReport:
    report = ImportReport(out)
    with open_bag(bag) as reader:
        if not any(c.msgcount for c in reader.connections):
            raise BagError(f"{bag}: the bag has no messages")
        img_conns = _connections(reader, bag, opts.image_topic, IMAGE_TYPES, "--image-topic")
        stamps, readable, first = _frame_stamps(reader, img_conns, bag, opts.image_topic)
        order = np.argsort(stamps, kind="stable")
        if np.any(np.diff(stamps) < 0):
            report.add(f"{opts.image_topic}: images are out of stamp order in the bag; sorted by stamp")
        unique = np.concatenate([[True], np.diff(stamps[order]) > 0])
        if not unique.all():
            report.add(f"{opts.image_topic}: dropped {int((~unique).sum())} images with a repeated stamp")
        order = order[unique]
        times = stamps[order] * 1e-9
        period = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
        streams = {}
        for key, topic, frame in (
            ("groundtruth", opts.groundtruth_topic, opts.groundtruth_frame),
            ("odometry", opts.odom_topic, opts.odom_frame),
        ):
            if topic:
                option = "--groundtruth-topic" if key == "groundtruth" else "--odom-topic"
                streams[key] = _pose_stream(reader, bag, topic, option, frame, report)
        keep = _keep_frames(times, list(streams.values()), period / 2, report)
        if not keep.any():
            spans = "; ".join(f"{s.topic} {s.t[0]:.3f}..{s.t[-1]:.3f} s" for s in streams.values())
            raise BagError(
                f"{bag}: no image of {opts.image_topic} ({times[0]:.3f}..{times[-1]:.3f} s) falls within {spans}: "
                "are the topics stamped by the same clock?"
            )
        order, times = order[keep], times[keep]
        camera = (
            load_camera(opts.camera_file, opts.mount)
            if opts.camera_file is not None
            else _camera_from_info(reader, bag, str(opts.camera_info_topic), opts.mount, report)
        )
        k = camera.intrinsics
        if hasattr(first, "width") and (int(first.width), int(first.height)) != (k.width, k.height):
            raise BagError(
                f"{bag}: {opts.image_topic} images are {first.width}x{first.height} but the camera says {k.width}x{k.height}"
            )
        out.mkdir(parents=True, exist_ok=True)
        map_yaml = _map_yaml(opts, out)
        frames_idx = np.arange(len(times))
        trajectories = {key: Trajectory.from_poses(frames_idx, times, s.at(times)) for key, s in streams.items()}
        if opts.groundtruth_in_crs:
            if "groundtruth" not in trajectories:
                raise BagError("--groundtruth-in-crs needs --groundtruth-topic")
            e0, n0 = crs_offset_of(load_map_info(map_yaml))
            gt = trajectories["groundtruth"]
            trajectories["groundtruth"] = Trajectory(gt.frame, gt.timestamp, gt.x - e0, gt.y - n0, gt.yaw)
            report.add(f"groundtruth: shifted from the map's CRS to the world frame by crs_offset [{e0}, {n0}]")
        wanted = [readable[i] for i in order]
        write_recording(
            out,
            name=opts.name or bag.stem,
            map_image=map_yaml,
            camera=camera,
            frames=_frames(reader, img_conns, wanted, (k.width, k.height), bag, opts.image_topic),
            timestamps=times,
            groundtruth=trajectories.get("groundtruth"),
            odometry=trajectories.get("odometry"),
            initial_pose=None if opts.initial_pose is None else np.array(opts.initial_pose, dtype=np.float64),
            lane_width=opts.lane_width,
            extra={
                "source": {
                    "bag": str(bag),
                    "image_topic": opts.image_topic,
                    **{f"{k}_topic": s.topic for k, s in streams.items()},
                }
            },
            frame_format=opts.frame_format,
        )
        if map_yaml.name.startswith(".import-"):
            map_yaml.unlink()
    report.n_frames = len(times)
    for key, s in streams.items():
        report.add(f"{key}: {s.topic} ({s.frames}), {len(s.t)} poses interpolated at the frame stamps")
    dropped = len(stamps) - len(times)
    report.lines.insert(0, f"{out}: {len(times)} frames from {opts.image_topic} ({len(stamps)} in the bag, {dropped} dropped)")
    load_recording(out)  # the folder must read back as a valid recording
    return report


def _frames(
    reader: AnyReader, conns: list[Any], wanted: list[int], size: tuple[int, int], bag: Path, topic: str
) -> Iterator[np.ndarray]:
    """Decoded frames in stamp order (bag positions `wanted`), buffering only out-of-order ones."""
    slot = {pos: n for n, pos in enumerate(wanted)}
    pending: dict[int, np.ndarray] = {}
    nxt = 0
    for pos, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
        if pos not in slot:
            continue
        img = image_bgr(reader.deserialize(raw, conn.msgtype), conn.msgtype)
        if img is None:
            raise BagError(f"{bag}: {topic}: image {pos} cannot be decoded (corrupt data)")
        if (img.shape[1], img.shape[0]) != size:
            raise BagError(f"{bag}: {topic}: image {pos} is {img.shape[1]}x{img.shape[0]}, the camera says {size[0]}x{size[1]}")
        pending[slot[pos]] = img
        while nxt in pending:
            yield pending.pop(nxt)
            nxt += 1
