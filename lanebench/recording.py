"""Read, validate and write the recording-folder format of ../shared/spec/dataset-format.md.

Loading checks every file up front (names the file and the problem on failure) but reads
frame images lazily, one at a time, so a long recording never sits in memory.
"""

from __future__ import annotations

import csv
import hashlib
import math
import re
import shutil
import struct
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import yaml

from lanebench.camera import Camera, Intrinsics, Mount
from lanebench.camera_files import camera_fields
from lanebench.errors import RecordingError, warn
from lanebench.geotiff import is_tiff, map_placement, read_map

if TYPE_CHECKING:
    from lanebench.frame_cache import FrameCache

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEFLATE_MAX_RATIO = 1032  # zlib cannot compress more than this: a PNG declaring more pixel bytes is corrupt


class _YamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads YAML 1.2 floats such as `5e-3` and `4.2e2` as numbers
    (YAML 1.1 needs a dot: hand-written ROS map.yaml files often use the short form)."""


_YamlLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


@dataclass(frozen=True)
class MapInfo:
    """Aerial map metadata in ROS map_server convention (origin = lower-left corner)."""

    image: Path
    resolution: float
    origin: tuple[float, float]
    height: int
    width: int
    source: Path | None = None  # the map.yaml this came from

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Integer pixel (col, row) centres to Nx2 world metres."""
        x = self.origin[0] + (np.asarray(u, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin[1] + (self.height - np.asarray(v, dtype=np.float64) - 0.5) * self.resolution
        return np.column_stack([x, y])

    def world_to_pixel(self, pts: np.ndarray) -> np.ndarray:
        """Nx2 world metres to continuous pixel (u, v) with centres at integer + 0.5 - 0.5."""
        u = (pts[:, 0] - self.origin[0]) / self.resolution - 0.5
        v = self.height - (pts[:, 1] - self.origin[1]) / self.resolution - 0.5
        return np.column_stack([u, v])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map in world metres."""
        return (
            self.origin[0],
            self.origin[0] + self.width * self.resolution,
            self.origin[1],
            self.origin[1] + self.height * self.resolution,
        )


@dataclass(frozen=True)
class Trajectory:
    """Poses per frame: frame index, timestamp (s), x, y (m), yaw (rad)."""

    frame: np.ndarray
    timestamp: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    def pose(self, i: int) -> np.ndarray:
        return np.array([self.x[i], self.y[i], self.yaw[i]])

    @property
    def poses(self) -> np.ndarray:
        return np.column_stack([self.x, self.y, self.yaw])

    @classmethod
    def from_poses(cls, frame: np.ndarray, timestamp: np.ndarray, poses: np.ndarray) -> Trajectory:
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        return cls(np.asarray(frame, dtype=int), np.asarray(timestamp, dtype=np.float64), poses[:, 0], poses[:, 1], poses[:, 2])


@dataclass
class Recording:
    """A validated recording folder; frame images are read on demand by `image(i)`."""

    root: Path
    name: str
    map_info: MapInfo
    camera: Camera
    frame_paths: list[Path]
    timestamps: np.ndarray
    groundtruth: Trajectory | None = None
    odometry: Trajectory | None = None
    initial_pose: np.ndarray | None = None
    lane_width: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    strict: bool = False  # try_image raises instead of flagging an unreadable frame (dataset.strict)

    def __len__(self) -> int:
        return len(self.frame_paths)

    def image(self, i: int) -> np.ndarray:
        """BGR image of frame i, read from disk now; unreadable, truncated or wrongly sized raises RecordingError."""
        img = read_image(self.frame_paths[i])
        k = self.camera.intrinsics
        if img.shape[:2] != (k.height, k.width):
            raise RecordingError(
                self.frame_paths[i], f"image is {img.shape[1]}x{img.shape[0]} but camera.yaml says {k.width}x{k.height}"
            )
        return img

    def try_image(self, i: int) -> np.ndarray | None:
        """Frame i, or None with a one-line warning naming the file when it is unreadable (`strict` raises)."""
        try:
            return self.image(i)
        except RecordingError as exc:
            if self.strict:
                raise
            warn(f"{exc} (frame {i} flagged 'unreadable'; dataset.strict=true stops instead)")
            return None

    def prefetched(self, n: int, depth: int = 4, cache: FrameCache | None = None) -> Iterator[np.ndarray | None]:
        """try_image(0), ..., try_image(n - 1) in order, read and decoded on one background thread up to `depth`
        frames ahead: OpenCV's decoder releases the GIL, so decoding overlaps the localization of earlier frames.
        A strict run's RecordingError is raised here, at the frame it belongs to. With a `cache` of these n frames,
        they come from it when it is complete, and this read fills it when it is not (lanebench.frame_cache)."""
        cache = cache if cache is not None and cache.shape[0] == n else None
        stored = cache.load() if cache is not None else None
        writer = cache.writer() if cache is not None and stored is None else None
        if stored is not None:

            def read(i: int) -> np.ndarray | None:  # an undecodable frame is read again: warned, or raised when strict
                return self.try_image(i) if i in stored.bad else stored.read(i)

        elif writer is not None:

            def read(i: int) -> np.ndarray | None:
                return writer.put(i, self.try_image(i))

        else:
            read = self.try_image
        try:
            with ThreadPoolExecutor(max_workers=1, thread_name_prefix="lanebench-reader") as pool:
                pending = deque(pool.submit(read, i) for i in range(min(depth, n)))
                for i in range(n):
                    image = pending.popleft().result()
                    if i + depth < n:
                        pending.append(pool.submit(read, i + depth))
                    yield image
        finally:
            if writer is not None:
                writer.finish()  # in place if every frame was read, else dropped
            if stored is not None:
                stored.close()

    def blank_image(self) -> np.ndarray:
        """A black frame of the camera's size: what an unreadable frame shows in the logs."""
        return np.zeros((self.camera.intrinsics.height, self.camera.intrinsics.width, 3), np.uint8)

    def images(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self.image(i)

    def map_image(self) -> np.ndarray:
        return self.map_layers()[0]

    def map_layers(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(BGR aerial map, mask of the pixels that show the ground, None when all do: GeoTIFF alpha / nodata)."""
        if is_tiff(self.map_info.image):
            return read_map(self.map_info.image)
        return read_image(self.map_info.image), None


def read_image(path: Path) -> np.ndarray:
    """Read an image as 3-channel BGR; a missing, truncated or undecodable file raises RecordingError."""
    if not path.is_file():
        raise RecordingError(path, "image file is missing")
    data = path.read_bytes()
    _check_image_bytes(path, data)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise RecordingError(path, f"cannot decode image ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise RecordingError(path, "cannot decode image (corrupt or not an image)")
    return img


def image_size(path: Path) -> tuple[int, int]:
    """(height, width) of an image file: a PNG's from its header (checked, not decoded: a large map is
    decoded once, when it is used), any other by decoding it."""
    if not path.is_file():
        raise RecordingError(path, "image file is missing")
    data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return read_image(path).shape[:2]
    _check_image_bytes(path, data)
    width, height = struct.unpack(">II", data[16:24])
    return int(height), int(width)


def _check_image_bytes(path: Path, data: bytes) -> None:
    """Refuse what a decoder would accept with only a warning (truncated JPEG) or choke on (absurd PNG header)."""
    if data[:2] == b"\xff\xd8" and data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda"):
        raise RecordingError(path, "truncated JPEG (no end-of-image marker after its last scan)")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        width, height = struct.unpack(">II", data[16:24])
        if width * height > DEFLATE_MAX_RATIO * len(data):
            raise RecordingError(path, f"PNG header declares {width}x{height} pixels, impossible in a {len(data)}-byte file")
        if not data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82"):
            raise RecordingError(path, "truncated PNG (no IEND chunk at its end)")


def _read_text(path: Path) -> str:
    """A text file's contents (UTF-8, an optional byte-order mark dropped); other encodings raise RecordingError."""
    try:
        return path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not UTF-8 text (byte {exc.start}); save it as UTF-8") from None


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise RecordingError(path, "file is missing")
    try:
        data = yaml.load(_read_text(path), Loader=_YamlLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise RecordingError(path, f"malformed YAML{where}") from None
    if not isinstance(data, dict):
        raise RecordingError(path, "expected a YAML mapping at top level")
    return data


def _number(path: Path, data: dict[str, Any], key: str, *, positive: bool = False, default: float | None = None) -> float:
    if key not in data:
        if default is not None:
            return default
        raise RecordingError(path, f"missing key '{key}'")
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RecordingError(path, f"'{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise RecordingError(path, f"'{key}' must be > 0, got {value}")
    return float(value)


def _pose3(path: Path, value: Any, key: str) -> np.ndarray:
    if not isinstance(value, list | tuple) or len(value) != 3 or not all(_is_number(v) for v in value):
        raise RecordingError(path, f"'{key}' must be a list of three finite numbers [x, y, yaw], got {value!r}")
    return np.array(value, dtype=np.float64)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _tiff_map_info(path: Path, data: dict[str, Any]) -> MapInfo:
    """A (Geo)TIFF map: resolution and origin from its geotransform, map.yaml's checked against them."""
    res = _number(path, data, "resolution", positive=True) if "resolution" in data else None
    org = _pose3(path, data["origin"], "origin") if "origin" in data else None
    if org is not None and abs(org[2]) > 1e-9:
        raise RecordingError(path, f"origin yaw must be 0, got {org[2]}")
    origin = None if org is None else (float(org[0]), float(org[1]))
    image = path.parent / data["image"]
    return MapInfo(image, *map_placement(path, image, res, origin, data.get("crs_offset")), source=path)


def load_map_info(path: Path) -> MapInfo:
    data = _read_yaml(path)
    if isinstance(data.get("image"), str) and is_tiff(data["image"]):
        return _tiff_map_info(path, data)
    res = _number(path, data, "resolution", positive=True)
    if "origin" not in data:
        raise RecordingError(path, "missing key 'origin'")
    origin = _pose3(path, data["origin"], "origin")
    if abs(origin[2]) > 1e-9:
        raise RecordingError(path, f"origin yaw must be 0, got {origin[2]}")
    if "image" not in data or not isinstance(data["image"], str):
        raise RecordingError(path, "missing key 'image' (file name of the aerial map)")
    image = path.parent / data["image"]
    if not image.is_file():
        raise RecordingError(image, "map image is missing")
    height, width = image_size(image)
    return MapInfo(image, res, (float(origin[0]), float(origin[1])), height, width, path)


def load_camera(path: Path, mount: dict[str, float] | None = None) -> Camera:
    """camera.yaml (lanebench layout or ROS camera_info + mount); `mount` keys override the file's."""
    data = camera_fields(path, _read_yaml(path), mount)
    width = _number(path, data, "width", positive=True)
    height = _number(path, data, "height", positive=True)
    if width != int(width) or height != int(height):
        raise RecordingError(path, "'width' and 'height' must be whole pixel counts")
    dist = data.get("distortion", [0, 0, 0, 0, 0]) or [0, 0, 0, 0, 0]
    if not isinstance(dist, list) or not all(_is_number(d) for d in dist) or len(dist) not in (4, 5, 8):
        raise RecordingError(path, f"'distortion' must be a list of 4, 5 or 8 finite numbers (OpenCV order), got {dist!r}")
    intr = Intrinsics(
        int(width),
        int(height),
        _number(path, data, "fx", positive=True),
        _number(path, data, "fy", positive=True),
        _number(path, data, "cx"),
        _number(path, data, "cy"),
        tuple(float(d) for d in dist),
    )
    mount_data = data.get("mount")
    if not isinstance(mount_data, dict):
        raise RecordingError(path, "missing 'mount' mapping (x, y, z, pitch_deg, yaw_deg, roll_deg)")
    mount = Mount(
        x=_number(path, mount_data, "x", default=0.0),
        y=_number(path, mount_data, "y", default=0.0),
        z=_number(path, mount_data, "z", positive=True),
        pitch_deg=_number(path, mount_data, "pitch_deg", default=0.0),
        yaw_deg=_number(path, mount_data, "yaw_deg", default=0.0),
        roll_deg=_number(path, mount_data, "roll_deg", default=0.0),
    )
    if not -89.0 < mount.pitch_deg < 89.0:
        raise RecordingError(path, f"mount pitch_deg must be within (-89, 89), got {mount.pitch_deg}")
    return Camera(intr, mount)


def _read_csv(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise RecordingError(path, "file is missing")
    with path.open(newline="", encoding="utf-8-sig") as fh:  # -sig: Excel writes a byte-order mark
        reader = csv.reader(_utf8_lines(path, fh))
        header = next(reader, None)
        if header is None:
            raise RecordingError(path, "empty CSV (a header row is required)")
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise RecordingError(path, f"missing column(s) {', '.join(missing)} in header {header}")
        idx = [header.index(c) for c in columns]
        rows: list[list[float]] = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) < len(header):
                raise RecordingError(path, f"line {lineno}: expected {len(header)} fields, got {len(row)}")
            try:
                values = [float(row[i]) for i in idx]
            except ValueError:
                raise RecordingError(path, f"line {lineno}: non-numeric value in {row}") from None
            if not all(math.isfinite(v) for v in values):
                raise RecordingError(path, f"line {lineno}: non-finite value in {row}")
            rows.append(values)
    arr = np.array(rows, dtype=np.float64).reshape(-1, len(columns))
    return {c: arr[:, k] for k, c in enumerate(columns)}


def _utf8_lines(path: Path, lines: Iterator[str]) -> Iterator[str]:
    try:
        yield from lines
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not UTF-8 text (byte {exc.start}); save it as UTF-8") from None


def _load_trajectory(path: Path, n_frames: int) -> Trajectory:
    cols = _read_csv(path, ("frame", "timestamp", "x", "y", "yaw"))
    frame = cols["frame"]
    if len(frame) != n_frames:
        raise RecordingError(path, f"has {len(frame)} rows but the recording has {n_frames} frames")
    if not np.array_equal(frame, np.arange(n_frames)):
        raise RecordingError(path, "'frame' must list 0, 1, 2, ... in order")
    return Trajectory(frame.astype(int), cols["timestamp"], cols["x"], cols["y"], cols["yaw"])


def load_recording(root: Path | str) -> Recording:
    """Load and validate a recording folder; raises RecordingError naming the bad file."""
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(root, "recording folder does not exist")
    index_path = root / "dataset.yaml"
    index = _read_yaml(index_path)
    for key in ("map", "camera", "frames", "frame_index"):
        if not isinstance(index.get(key), str):
            raise RecordingError(index_path, f"missing key '{key}' (a relative path)")
    map_info = load_map_info(root / index["map"])
    camera = load_camera(root / index["camera"])
    frames_dir = root / index["frames"]
    if not frames_dir.is_dir():
        raise RecordingError(frames_dir, "frames folder is missing")
    frame_paths = sorted((p for p in frames_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
    if not frame_paths:
        raise RecordingError(frames_dir, "no .png or .jpg images in the frames folder")
    index_csv = root / index["frame_index"]
    cols = _read_csv(index_csv, ("frame", "timestamp"))
    if len(cols["frame"]) != len(frame_paths):
        raise RecordingError(index_csv, f"lists {len(cols['frame'])} frames but {frames_dir} holds {len(frame_paths)} images")
    if not np.array_equal(cols["frame"], np.arange(len(frame_paths))):
        raise RecordingError(index_csv, "'frame' must list 0, 1, 2, ... in order")
    if np.any(np.diff(cols["timestamp"]) < 0):
        raise RecordingError(index_csv, "timestamps must not decrease")
    gt = _load_trajectory(root / index["groundtruth"], len(frame_paths)) if index.get("groundtruth") else None
    odom = _load_trajectory(root / index["odometry"], len(frame_paths)) if index.get("odometry") else None
    for name, traj in (("groundtruth", gt), ("odometry", odom)):
        if traj is not None:
            check_trajectory(root / index[name], traj, cols["timestamp"])
    initial = _pose3(index_path, index["initial_pose"], "initial_pose") if index.get("initial_pose") is not None else None
    lane_width = _number(index_path, index, "lane_width", positive=True) if index.get("lane_width") is not None else None
    known = {"name", "map", "camera", "frames", "frame_index", "groundtruth", "odometry", "initial_pose", "lane_width"}
    rec = Recording(
        root=root,
        name=str(index.get("name", root.name)),
        map_info=map_info,
        camera=camera,
        frame_paths=frame_paths,
        timestamps=cols["timestamp"],
        groundtruth=gt,
        odometry=odom,
        initial_pose=initial,
        lane_width=lane_width,
        extra={k: v for k, v in index.items() if k not in known},
    )
    rec.image(0)  # frame 0 must be readable and match camera.yaml (a mismatch there means camera.yaml is wrong)
    return rec


def natural_key(path: Path) -> tuple[Any, ...]:
    """Sort key that orders the numbers inside names numerically (0.png, 2.png, 10.png), then by text."""
    parts = re.split(r"(\d+)", path.name)
    return (tuple(int(p) if p.isdigit() else p.lower() for p in parts), path.name)


def check_trajectory(path: Path, traj: Trajectory, frame_times: np.ndarray) -> None:
    """Warn (naming the file) about a trajectory whose yaw looks like degrees or whose timestamps disagree with frames.csv."""
    yaw = traj.yaw
    jumps = np.abs(np.diff(yaw))
    turns = float(np.mean(np.abs(yaw) > 2 * np.pi)) if len(yaw) else 0.0
    looks_wrong = bool(jumps.size and jumps.max() > 2 * np.pi + 1.0) or turns > 0.25
    if looks_wrong and not _follows_travel(traj, yaw):
        warn(
            f"{path}: yaw looks like degrees (|yaw| > 2 pi on {turns:.0%} of rows, largest jump {jumps.max(initial=0):.1f}); "
            "lanebench reads radians"
        )
    if len(frame_times) > 1:
        period = float(np.median(np.diff(frame_times)))
        worst = float(np.max(np.abs(traj.timestamp - frame_times)))
        if period > 0 and worst > period / 2:
            warn(f"{path}: timestamps differ from frames.csv by up to {worst:.3f} s (more than half a frame period)")


def _follows_travel(traj: Trajectory, yaw: np.ndarray) -> bool:
    """Whether yaw (radians, wrapped or not) points along the direction the positions move, on most steps."""
    dx, dy = np.diff(traj.x), np.diff(traj.y)
    moving = np.hypot(dx, dy) > 0
    if moving.sum() < 3:
        return False
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    mid = yaw[:-1] + wrap(np.diff(yaw)) / 2  # heading halfway between two poses = direction of the chord on an arc
    error = np.abs(wrap(mid - np.arctan2(dy, dx)))[moving]
    return float(np.median(error)) < 0.35  # 20 degrees: wander and noise, not a unit mix-up


def recording_fingerprint(root: Path) -> str:
    """Cheap digest of a recording folder's data: contents of its small index files, size and mtime of every image.

    Part of a run's resume key, so that editing groundtruth.csv or replacing a frame reruns the job.
    """
    digest = hashlib.sha256()
    if not root.is_dir():
        return "missing"
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        stat = path.stat()
        digest.update(f"{path.relative_to(root)}\0{stat.st_size}\0".encode())
        if path.suffix.lower() in (".yaml", ".yml", ".csv"):
            digest.update(path.read_bytes())
        else:
            digest.update(str(stat.st_mtime_ns).encode())
    return digest.hexdigest()[:16]


# ---------------------------------------------------------------- writing


def write_trajectory_csv(path: Path, traj: Trajectory) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "timestamp", "x", "y", "yaw"])
        for f, t, x, y, a in zip(traj.frame, traj.timestamp, traj.x, traj.y, traj.yaw, strict=True):
            w.writerow([int(f), f"{t:.6f}", f"{x:.6f}", f"{y:.6f}", f"{a:.6f}"])


def write_camera_yaml(path: Path, camera: Camera) -> None:
    k, m = camera.intrinsics, camera.mount
    data = {
        "width": k.width,
        "height": k.height,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "distortion": list(k.distortion),
        "mount": {"x": m.x, "y": m.y, "z": m.z, "pitch_deg": m.pitch_deg, "yaw_deg": m.yaw_deg, "roll_deg": m.roll_deg},
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def copy_map(map_yaml: Path, root: Path) -> None:
    """Copy a (validated) map.yaml and its image into a recording folder as root/map.yaml + the image's name."""
    info = load_map_info(map_yaml)
    shutil.copyfile(info.image, root / info.image.name)
    (root / "map.yaml").write_text(yaml.safe_dump({**_read_yaml(map_yaml), "image": info.image.name}, sort_keys=False))


def write_recording(
    root: Path,
    *,
    name: str,
    map_image: np.ndarray | Path,
    resolution: float | None = None,
    origin: tuple[float, float] | None = None,
    camera: Camera,
    frames: Iterator[np.ndarray] | list[np.ndarray],
    timestamps: np.ndarray,
    groundtruth: Trajectory | None = None,
    odometry: Trajectory | None = None,
    initial_pose: np.ndarray | None = None,
    lane_width: float | None = None,
    extra: dict[str, Any] | None = None,
    frame_format: str = "png",
    jpeg_quality: int = 95,
) -> Path:
    """Write a recording folder in the shared format; frames may be a generator (streamed).

    `frame_format` is 'png' (lossless) or 'jpg' (about 6x smaller for noisy camera frames).
    `map_image` is the aerial image (with `resolution` and `origin`) or a map.yaml to copy in with its image.
    """
    if frame_format not in ("png", "jpg"):
        raise ValueError(f"frame_format must be 'png' or 'jpg', got {frame_format!r}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if frame_format == "jpg" else []
    root.mkdir(parents=True, exist_ok=True)
    (root / "frames").mkdir(exist_ok=True)
    if isinstance(map_image, Path):
        copy_map(map_image, root)
    else:
        if resolution is None or origin is None:
            raise ValueError("a map image needs its resolution and origin")
        cv2.imwrite(str(root / "map.png"), map_image)
        placement = {"resolution": float(resolution), "origin": [float(origin[0]), float(origin[1]), 0.0]}
        (root / "map.yaml").write_text(yaml.safe_dump({"image": "map.png", **placement}))
    write_camera_yaml(root / "camera.yaml", camera)
    n = 0
    for i, img in enumerate(frames):
        cv2.imwrite(str(root / "frames" / f"{i:06d}.{frame_format}"), img, params)
        n += 1
    if n != len(timestamps):
        raise ValueError(f"wrote {n} frames but got {len(timestamps)} timestamps")
    with (root / "frames.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "timestamp"])
        for i, t in enumerate(timestamps):
            w.writerow([i, f"{t:.6f}"])
    index: dict[str, Any] = {
        "name": name,
        "map": "map.yaml",
        "camera": "camera.yaml",
        "frames": "frames",
        "frame_index": "frames.csv",
    }
    if groundtruth is not None:
        write_trajectory_csv(root / "groundtruth.csv", groundtruth)
        index["groundtruth"] = "groundtruth.csv"
    if odometry is not None:
        write_trajectory_csv(root / "odometry.csv", odometry)
        index["odometry"] = "odometry.csv"
    if initial_pose is not None:
        index["initial_pose"] = [float(v) for v in initial_pose]
    if lane_width is not None:
        index["lane_width"] = float(lane_width)
    index.update(extra or {})
    (root / "dataset.yaml").write_text(yaml.safe_dump(index, sort_keys=False))
    return root


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Nx4 (qx, qy, qz, qw) of rotations about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)])


def write_tum(path: Path, traj: Trajectory) -> None:
    """TUM trajectory file: `timestamp tx ty tz qx qy qz qw`, z = 0 (evo_ape / evo_rpe read it)."""
    q = yaw_to_quaternion(traj.yaw)
    with path.open("w") as fh:
        for t, x, y, qq in zip(traj.timestamp, traj.x, traj.y, q, strict=True):
            fh.write(f"{t:.6f} {x:.9f} {y:.9f} 0.0 {qq[0]:.9f} {qq[1]:.9f} {qq[2]:.9f} {qq[3]:.9f}\n")
