"""Write one Rerun ``.rrd`` recording per localization run, straight to a file (no viewer is spawned).

Open a run with ``rerun run.rrd``; the file carries a default blueprint (map view, camera, BEV,
time series). Timelines: ``frame`` (sequence, the frame index) and ``time`` (the frame
timestamp: a duration in seconds, or a Unix timestamp when the first one is later than 1973).

Entity paths (stable; everything under ``world`` is in world metres, REP-103, y up):

================================  ==============================================================
``world``                         static ``Transform3D`` mirror diag(1, -1, 1) (see *y* below)
``world/map/cloud``               static ``Points2D``: map lane cloud, dark grey (downsampled)
``world/map/image``               static ``EncodedImage`` (JPEG) aerial map, placed by its extent
``world/roi/cloud``               ``Points2D``: map points inside this frame's ROI, black
``world/roi/box``                 ``LineStrips2D``: closed ROI rectangle, amber
``world/aligned``                 ``Points2D``: source points placed by the estimate, white
``world/initial_guesses``         ``Arrows2D``: initial poses tried this frame, red
``world/estimate``                ``Arrows2D``: estimated pose, green
``world/groundtruth``             ``Arrows2D``: true pose, blue (cleared when unknown)
``world/trajectory/estimate``     ``LineStrips2D`` children ``history`` + ``recent``, green
``world/trajectory/groundtruth``  ``LineStrips2D`` children ``history`` + ``recent``, blue
``camera/image``                  ``EncodedImage`` (JPEG) onboard image
``bev/image``                     ``EncodedImage`` (JPEG) bird's-eye view
``bev/mask``                      ``SegmentationImage`` 0 = background, 1 = lane (class colours
                                  from the static ``AnnotationContext`` on ``bev``)
``vehicle``                       static ``Transform3D`` vehicle metres -> display (forward up)
``vehicle/source``                ``Points2D``: lane points in the vehicle frame (metres)
``vehicle/heading``               static ``Arrows2D``: vehicle +x axis
``metrics/<name>``                ``Scalars`` (a ``/`` in a name nests, e.g. ``metrics/time_ms/icp``)
``flags/<name>``                  ``Scalars`` 0/1
================================  ==============================================================

*y*: Rerun 2-D views draw +y downwards. All ``world/**`` data is logged in true world metres
(y up) and the static transform on ``world`` mirrors y, so in the map view (space origin ``/``)
world +y points up the screen and x right: a top-down map with the correct handedness. The
aerial image is placed under that mirror so that its pixel (0, 0) lands on (x_min, y_max).
Likewise ``vehicle`` rotates vehicle x (forward) to screen up and y (left) to screen left.

Trajectories grow in two pieces so that a long run stays linear in file size: ``recent`` (the
last <= ``trajectory_block`` poses, re-logged every frame) and ``history`` (everything before,
re-logged only every ``trajectory_block`` frames).
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

if TYPE_CHECKING:
    from lanebench.camera import BevSpec

MAP_CLOUD_COLOR = (55, 55, 55)
ROI_CLOUD_COLOR = (0, 0, 0)
ROI_BOX_COLOR = (255, 190, 0)
ALIGNED_COLOR = (245, 245, 245)
SOURCE_COLOR = (245, 245, 245)
GUESS_COLOR = (230, 30, 30)
ESTIMATE_COLOR = (40, 210, 60)
GROUNDTRUTH_COLOR = (40, 110, 255)
LANE_CLASS_COLOR = (255, 0, 255, 255)
MAP_BACKGROUND = (135, 135, 135)

EPOCH_THRESHOLD_S = 1e8  # timestamps above this (1973-03) are taken as Unix seconds

DEFAULT_METRIC_GROUPS: dict[str, list[str]] = {
    "errors [m]": ["position_error_m", "lateral_error_m", "nn_rmse_m", "inlier_rmse_m"],
    "heading [deg]": ["heading_error_deg"],
    "rmse [px]": ["nn_rmse_px"],
    "time [ms]": ["time_bev_ms", "time_extract_ms", "time_register_ms", "time_total_ms", "time_ms/**"],
    "fitness": ["fitness"],
    "all metrics": ["**"],
}


@dataclass
class FrameLog:
    """Everything logged for one frame; arrays in metres (world or vehicle frame) unless noted."""

    frame: int
    timestamp: float
    image_bgr: np.ndarray | None  # onboard camera image, BGR uint8; None = not logged this frame
    bev_bgr: np.ndarray | None  # bird's-eye view, BGR uint8; None = not logged this frame
    lane_mask: np.ndarray | None  # 0/255 uint8 mask in BEV pixels; None = not logged this frame
    source_vehicle: np.ndarray  # Nx2 lane points, vehicle frame
    aligned_world: np.ndarray  # Nx2 the same points placed by the estimated pose
    roi_world: np.ndarray  # Mx2 map points inside the ROI
    roi_polygon: np.ndarray  # 4x2 ROI rectangle corners
    initial_guesses: np.ndarray  # Kx3 initial poses (x, y, yaw)
    estimate: np.ndarray  # (3,) estimated pose
    groundtruth: np.ndarray | None  # (3,) true pose if known
    scalars: dict[str, float | None] = field(default_factory=dict)  # NaN / None skipped
    flags: dict[str, bool] = field(default_factory=dict)


@dataclass
class _Trail:
    """A growing polyline logged as a rarely re-logged history plus a short recent tail."""

    path: str
    block: int
    points: list[tuple[float, float]] = field(default_factory=list)
    split: int = 0  # points[:split + 1] is the history, points[split:] the recent tail

    def append(self, rec: rr.RecordingStream, x: float, y: float, color: tuple[int, int, int]) -> None:
        """Add a pose position and log the pieces that changed."""
        self.points.append((x, y))
        if len(self.points) - 1 - self.split >= self.block:
            self.split = len(self.points) - 1
            rec.log(f"{self.path}/history", _strip(self.points[: self.split + 1], color))
        rec.log(f"{self.path}/recent", _strip(self.points[self.split :], color))


def _strip(points: Sequence[tuple[float, float]], color: tuple[int, int, int]) -> rr.LineStrips2D:
    """One line strip with a constant on-screen width."""
    return rr.LineStrips2D(
        [np.asarray(points, dtype=np.float32)], colors=[color], radii=rr.Radius.ui_points(1.2), draw_order=25.0
    )


def _xy(a: np.ndarray | None) -> np.ndarray:
    """Nx2 (or Nx3, z dropped) points as an (N, 2) float32 array; None or empty gives (0, 2)."""
    p = np.zeros((0, 2), dtype=np.float32) if a is None else np.asarray(a, dtype=np.float32)
    if p.size == 0:
        return p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"expected Nx2 or Nx3 points, got shape {p.shape}")
    return np.ascontiguousarray(p[:, :2])


def _poses(a: np.ndarray | None) -> np.ndarray:
    """A (3,) pose or Kx3 poses (x, y, yaw) as a (K, 3) float64 array of its finite rows."""
    p = np.zeros((0, 3)) if a is None else np.asarray(a, dtype=np.float64)
    if p.size == 0:
        return p.reshape(0, 3)
    p = np.atleast_2d(p)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected a (3,) pose or Kx3 poses (x, y, yaw), got shape {p.shape}")
    return p[np.all(np.isfinite(p), axis=1)]


def _subsample(pts: np.ndarray, max_points: int, seed: int = 0) -> np.ndarray:
    """A reproducible random subset of at most max_points rows, in the original order (0 = all)."""
    if max_points <= 0 or len(pts) <= max_points:
        return pts
    keep = np.sort(np.random.default_rng(seed).choice(len(pts), size=max_points, replace=False))
    return pts[keep]


def _entity(prefix: str, name: str) -> str:
    """Entity path ``prefix/<name>`` with every ``/``-separated part of name escaped."""
    parts = [rr.escape_entity_path_part(p) for p in str(name).split("/") if p]
    return "/".join([prefix, *parts])


def _jpeg(img: np.ndarray, quality: int, *, opacity: float | None = None, draw_order: float = -20.0) -> rr.EncodedImage:
    """JPEG-encode a BGR (or grey) uint8 image for Rerun."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"cv2.imencode failed for an image of shape {img.shape} and dtype {img.dtype}")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg", opacity=opacity, draw_order=draw_order)


def _view_filter(names: Sequence[str]) -> list[str]:
    """Query expressions for metric names relative to ``/metrics`` (``**`` suffix = subtree)."""
    out = []
    for n in names:
        n = n.strip("/")
        out.append("+ /metrics/**" if n == "**" else f"+ /metrics/{n}")
    return out


class RunLogger:
    """Log a run to ``path`` (.rrd): the static map once, then one :meth:`log_frame` per frame."""

    def __init__(
        self,
        path: Path,
        *,
        map_cloud_world: np.ndarray,  # Nx2 (or Nx3, z dropped) map lane points, world metres
        map_image_bgr: np.ndarray | None,  # aerial image shown under the map cloud, or None
        map_extent: tuple[float, float, float, float],  # (x_min, x_max, y_min, y_max) of the image edges
        application_id: str = "lanebench",
        recording_name: str = "",
        jpeg_quality: int = 80,  # camera and BEV images (the aerial image uses at least 85)
        max_map_points: int = 200_000,  # static map cloud cap (random subset); 0 = no cap
        max_roi_points: int = 5_000,  # per-frame ROI cloud cap, the biggest per-frame item; 0 = no cap
        bev_spec: BevSpec | None = None,  # if given, vehicle/source is drawn on the BEV image
        arrow_length: float | None = None,  # pose arrows in metres; default 3 % of the map diagonal
        trajectory_block: int = 100,  # poses per trajectory history re-log
        metric_groups: Mapping[str, Sequence[str]] | None = None,  # time-series tab -> metric names
        map_image_opacity: float = 0.6,
    ) -> None:
        """Open the file, send the default blueprint and log the static map."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = int(jpeg_quality)
        self.map_extent = tuple(float(v) for v in map_extent)
        x_min, x_max, y_min, y_max = self.map_extent
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f"map_extent must be (x_min, x_max, y_min, y_max) with max > min, got {map_extent}")
        diag = math.hypot(x_max - x_min, y_max - y_min)
        self.arrow_length = float(arrow_length) if arrow_length else 0.03 * diag
        self.bev_spec = bev_spec
        self.metric_groups = dict(DEFAULT_METRIC_GROUPS if metric_groups is None else metric_groups)
        self.max_roi_points = int(max_roi_points)
        self.frames_logged = 0
        self._closed = False
        self._time_is_epoch: bool | None = None
        self._styled: set[str] = set()
        self._trails = {
            "estimate": _Trail("world/trajectory/estimate", max(1, int(trajectory_block))),
            "groundtruth": _Trail("world/trajectory/groundtruth", max(1, int(trajectory_block))),
        }

        self.rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)
        self.rec.save(self.path, default_blueprint=self.blueprint())
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self._log_static(map_cloud_world, map_image_bgr, max_map_points, map_image_opacity)

    # ------------------------------------------------------------------ setup

    def blueprint(self) -> rrb.Blueprint:
        """The default layout: map | (camera, BEV) over tabs of time series."""
        x_min, x_max, y_min, y_max = self.map_extent
        pad = 0.03 * max(x_max - x_min, y_max - y_min)
        map_view = rrb.Spatial2DView(
            name="map",
            origin="/",
            contents=["+ /world/**"],
            background=MAP_BACKGROUND,
            # View coordinates are after the y mirror on /world, hence -y.
            visual_bounds=rrb.VisualBounds2D(x_range=[x_min - pad, x_max + pad], y_range=[-y_max - pad, -y_min + pad]),
        )
        camera_view = rrb.Spatial2DView(name="camera", origin="/camera")
        if self.bev_spec is not None:
            bev_part: rrb.Container | rrb.View = rrb.Spatial2DView(
                name="BEV", origin="/", contents=["+ /bev/**", "+ /vehicle/**"]
            )
        else:
            bev_part = rrb.Tabs(
                rrb.Spatial2DView(name="BEV", origin="/bev"),
                rrb.Spatial2DView(name="vehicle", origin="/", contents=["+ /vehicle/**"]),
            )
        series = [
            rrb.TimeSeriesView(name=tab, origin="/metrics", contents=_view_filter(names))
            for tab, names in self.metric_groups.items()
        ]
        series.append(rrb.TimeSeriesView(name="flags", origin="/flags"))
        return rrb.Blueprint(
            rrb.Horizontal(
                map_view,
                rrb.Vertical(
                    rrb.Horizontal(camera_view, bev_part),
                    rrb.Tabs(*series),
                    row_shares=[1, 1],
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="frame"),
        )

    def _log_static(self, cloud: np.ndarray, image_bgr: np.ndarray | None, max_points: int, image_opacity: float) -> None:
        """Log the frame conventions, the map cloud (downsampled), the aerial image and the styles."""
        rec = self.rec
        rec.log("world", rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
        pts = _subsample(_xy(cloud), max_points)
        rec.log(
            "world/map/cloud",
            rr.Points2D(pts, colors=[MAP_CLOUD_COLOR], radii=rr.Radius.ui_points(1.0), draw_order=10.0),
            static=True,
        )
        if image_bgr is not None:
            x_min, x_max, y_min, y_max = self.map_extent
            h, w = image_bgr.shape[:2]
            sx, sy = (x_max - x_min) / w, (y_max - y_min) / h
            # Rerun pixel (u, v) corner -> world (x_min + u sx, y_max - v sy).
            rec.log(
                "world/map/image",
                rr.Transform3D(translation=[x_min, y_max, 0.0], mat3x3=np.diag([sx, -sy, 1.0])),
                static=True,
            )
            img = _jpeg(image_bgr, max(self.jpeg_quality, 85), opacity=image_opacity, draw_order=-30.0)
            rec.log("world/map/image", img, static=True)

        bev = self.bev_spec
        if bev is not None:
            r = bev.resolution  # vehicle metres -> BEV pixel corners (col, row)
            m = np.array([[0.0, -1.0 / r, 0.0], [-1.0 / r, 0.0, 0.0], [0.0, 0.0, 1.0]])
            rec.log("vehicle", rr.Transform3D(translation=[bev.y_max / r, bev.x_max / r, 0.0], mat3x3=m), static=True)
        else:  # forward up, left left, metres
            m = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            rec.log("vehicle", rr.Transform3D(mat3x3=m), static=True)
        rec.log(
            "vehicle/heading",
            rr.Arrows2D(
                origins=[[0.0, 0.0]],
                vectors=[[self.arrow_length, 0.0]],
                colors=[ESTIMATE_COLOR],
                radii=rr.Radius.ui_points(2.0),
                draw_order=40.0,
            ),
            static=True,
        )
        rec.log(
            "bev",
            rr.AnnotationContext(
                [
                    rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
                    rr.AnnotationInfo(id=1, label="lane", color=LANE_CLASS_COLOR),
                ]
            ),
            static=True,
        )

    # --------------------------------------------------------------- per frame

    def _set_time(self, frame: int, timestamp: float) -> None:
        """Set the ``frame`` and ``time`` timelines."""
        self.rec.set_time("frame", sequence=int(frame))
        t = float(timestamp)
        if not math.isfinite(t):
            return
        if self._time_is_epoch is None:
            self._time_is_epoch = t > EPOCH_THRESHOLD_S
        if self._time_is_epoch:
            self.rec.set_time("time", timestamp=t)
        else:
            self.rec.set_time("time", duration=t)

    def _pose_arrows(self, poses: np.ndarray, color: tuple[int, int, int], width_pt: float) -> rr.Arrows2D:
        """Arrows of length ``arrow_length`` at poses (x, y, yaw)."""
        vec = self.arrow_length * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        return rr.Arrows2D(
            origins=poses[:, :2].astype(np.float32),
            vectors=vec.astype(np.float32),
            colors=[color],
            radii=rr.Radius.ui_points(width_pt),
            draw_order=40.0,
        )

    def _scalar(self, prefix: str, name: str, value: float, *, step: bool = False) -> None:
        """Log one scalar, styling its series the first time it appears."""
        path = _entity(prefix, name)
        if path not in self._styled:
            self._styled.add(path)
            style = rr.SeriesLines(names=name, interpolation_mode="StepAfter" if step else None)
            self.rec.log(path, style, static=True)
        self.rec.log(path, rr.Scalars(value))

    def log_frame(self, f: FrameLog) -> None:
        """Log one frame's images, clouds, poses, scalars and flags at its frame index and timestamp."""
        if self._closed:
            raise RuntimeError(f"RunLogger for {self.path} is closed")
        rec = self.rec
        self._set_time(f.frame, f.timestamp)

        if f.image_bgr is not None:
            rec.log("camera/image", _jpeg(f.image_bgr, self.jpeg_quality))
        if f.bev_bgr is not None:
            rec.log("bev/image", _jpeg(f.bev_bgr, self.jpeg_quality))
        if f.lane_mask is not None:
            classes = (np.asarray(f.lane_mask) > 0).astype(np.uint8)
            rec.log("bev/mask", rr.SegmentationImage(classes, opacity=0.55, draw_order=-10.0))

        rec.log(
            "vehicle/source",
            rr.Points2D(_xy(f.source_vehicle), colors=[SOURCE_COLOR], radii=rr.Radius.ui_points(1.5), draw_order=30.0),
        )
        rec.log(
            "world/roi/cloud",
            rr.Points2D(
                _subsample(_xy(f.roi_world), self.max_roi_points, seed=f.frame),
                colors=[ROI_CLOUD_COLOR],
                radii=rr.Radius.ui_points(1.5),
                draw_order=15.0,
            ),
        )
        poly = _xy(f.roi_polygon)
        if len(poly):
            poly = np.vstack([poly, poly[:1]])
        rec.log(
            "world/roi/box",
            rr.LineStrips2D([poly], colors=[ROI_BOX_COLOR], radii=rr.Radius.ui_points(1.5), draw_order=20.0),
        )
        rec.log(
            "world/aligned",
            rr.Points2D(_xy(f.aligned_world), colors=[ALIGNED_COLOR], radii=rr.Radius.ui_points(2.0), draw_order=30.0),
        )
        rec.log("world/initial_guesses", self._pose_arrows(_poses(f.initial_guesses), GUESS_COLOR, 1.5))

        est = _poses(f.estimate)
        if len(est):
            rec.log("world/estimate", self._pose_arrows(est[:1], ESTIMATE_COLOR, 3.0))
            self._trails["estimate"].append(rec, float(est[0, 0]), float(est[0, 1]), ESTIMATE_COLOR)
        else:
            rec.log("world/estimate", rr.Clear(recursive=False))
        gt = _poses(f.groundtruth)
        if len(gt):
            rec.log("world/groundtruth", self._pose_arrows(gt[:1], GROUNDTRUTH_COLOR, 3.0))
            self._trails["groundtruth"].append(rec, float(gt[0, 0]), float(gt[0, 1]), GROUNDTRUTH_COLOR)
        else:
            rec.log("world/groundtruth", rr.Clear(recursive=False))

        for name, value in f.scalars.items():
            if value is None:
                continue
            v = float(value)
            if math.isfinite(v):
                self._scalar("metrics", name, v)
        for name, flag in f.flags.items():
            if flag is not None:
                self._scalar("flags", name, 1.0 if flag else 0.0, step=True)
        self.frames_logged += 1

    # ------------------------------------------------------------------ close

    def close(self) -> None:
        """Flush everything to the file and close it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> RunLogger:
        """Use as a context manager; the file is closed on exit."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        """Close the file."""
        self.close()
