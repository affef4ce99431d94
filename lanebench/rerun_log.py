"""Write one Rerun ``.rrd`` recording per localization run, straight to a file (no viewer is spawned).

Open a run with ``rerun run.rrd``; the file carries a default blueprint that tells the story
without clicking: the map (estimated trajectory coloured by frame status, true trajectory,
ROI, clouds, uncertainty), under it the frame's numbers as text, and camera, BEV and time
series with failures, lane flips and non-ok statuses marked. Timelines: ``frame`` (sequence,
the frame index) and ``time`` (the frame timestamp: a duration in seconds, or a Unix timestamp
when the first one is later than 1973).

Entity paths (stable; everything under ``world`` is in world metres, REP-103, y up):

================================  ==============================================================
``world``                         static ``Transform3D`` mirror diag(1, -1, 1) (see *y* below)
``world/map/cloud``               static ``Points2D``: map lane cloud, dark grey (downsampled)
``world/map/image``               static ``EncodedImage`` (JPEG) aerial map, placed by its extent
``world/roi/cloud``               ``Points2D``: map points inside this frame's ROI, black
``world/roi/box``                 ``LineStrips2D``: closed ROI rectangle, amber
``world/aligned``                 ``Points2D``: source points placed by the estimate, white
``world/initial_guesses``         ``Arrows2D``: initial poses tried this frame, red
``world/estimate``                ``Arrows2D``: estimated pose, in its status colour
``world/estimate/covariance``     ``LineStrips2D``: 2-sigma xy ellipse of the pose covariance
``world/hypotheses``              ``Arrows2D``: global-search candidates, width and alpha by weight
``world/particles``               ``Points2D``: particle positions (subsampled), orange
``world/groundtruth``             ``Arrows2D``: true pose, blue (cleared when unknown)
``world/trajectory/estimate``     children ``history`` + ``recent``: ``LineStrips2D`` coloured by
                                  frame status, plus ``Points2D`` dots at the non-ok frames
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
``events/<name>``                 ``Scalars`` drawn as markers (``SeriesPoints``) at frames where a
                                  flag is true or the status is not ok, placed on the first series
                                  of the first time-series tab that has a value at that frame
``summary``                       ``TextDocument`` (markdown): the frame's status and numbers
================================  ==============================================================

Frame statuses and their colours are :data:`STATUS_COLORS` (an unknown status gets the
``flagged`` colour); event marker styles are :data:`EVENT_STYLES`.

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
GROUNDTRUTH_COLOR = (40, 110, 255)
HYPOTHESIS_COLOR = (0, 215, 235)
PARTICLE_COLOR = (255, 140, 0, 150)
LANE_CLASS_COLOR = (255, 0, 255, 255)
MAP_BACKGROUND = (135, 135, 135)

# Frame status -> colour of the estimate arrow, its trajectory segment and its ellipse (the one palette).
STATUS_COLORS: dict[str, tuple[int, int, int]] = {
    "ok": (40, 210, 60),  # green
    "degenerate": (255, 150, 0),  # orange: constrained in some directions only (e.g. along a straight)
    "searching": (0, 215, 235),  # cyan: global search running
    "lost": (235, 20, 20),  # red: no usable estimate
    "flagged": (225, 40, 225),  # magenta: the localizer distrusts its own estimate (also any unknown status)
    "unreadable": (120, 70, 30),  # brown: the frame could not be read or used
}
ESTIMATE_COLOR = STATUS_COLORS["ok"]


@dataclass(frozen=True)
class EventStyle:
    """How an event is marked on the time series."""

    color: tuple[int, int, int]
    marker: str  # a rerun MarkerShape name
    size: float = 6.0


# Flag or status name -> marker on the time series (statuses not listed use their status colour).
EVENT_STYLES: dict[str, EventStyle] = {
    "failed": EventStyle((235, 20, 20), "Cross", 7.0),
    "lane_flip": EventStyle((150, 60, 230), "Diamond", 7.0),
}
SUMMARY_SCALARS: tuple[tuple[str, str, str], ...] = (  # (scalar name, label, unit) shown in the text panel
    ("position_error_m", "position error", "m"),
    ("lateral_error_m", "lateral", "m"),
    ("heading_error_deg", "heading", "deg"),
    ("nn_rmse_px", "NN RMSE", "px"),
    ("nn_rmse_m", "NN RMSE", "m"),
    ("fitness", "fitness", ""),
    ("time_total_ms", "time", "ms"),
)
ELLIPSE_SIGMA = 2.0  # covariance ellipse drawn at this many standard deviations
ELLIPSE_SEGMENTS = 64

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
    flags: dict[str, bool] = field(default_factory=dict)  # true flags are also marked on the time series
    status: str = "ok"  # ok | degenerate | lost | flagged | searching | unreadable (see STATUS_COLORS)
    covariance: np.ndarray | None = None  # 3x3 pose covariance (x, y, yaw), world frame: 2-sigma xy ellipse
    hypotheses: np.ndarray | None = None  # Hx3 candidate poses of a global search
    hypothesis_weights: np.ndarray | None = None  # (H,) their normalized scores (arrow width and alpha)
    particles: np.ndarray | None = None  # Px3 particle poses (particle filter), drawn subsampled
    text: dict[str, str | float] | None = None  # extra key/values for the text panel


def status_color(status: str) -> tuple[int, int, int]:
    """The colour of a frame status; an unknown status is shown as flagged."""
    return STATUS_COLORS.get(status, STATUS_COLORS["flagged"])


def event_style(name: str) -> EventStyle:
    """Marker style of an event: EVENT_STYLES, else a square in the status colour."""
    return EVENT_STYLES.get(name) or EventStyle(status_color(name), "Square")


@dataclass
class _Trail:
    """A growing polyline logged as a rarely re-logged history plus a short recent tail.

    Each point has a colour (the segment ending there is drawn in it); points whose colour is
    not ``base`` also get a dot, so that a single odd frame stays visible on a long trail.
    """

    path: str
    block: int
    base: tuple[int, int, int]
    points: list[tuple[float, float]] = field(default_factory=list)
    colors: list[tuple[int, int, int]] = field(default_factory=list)
    split: int = 0  # points[:split + 1] is the history, points[split:] the recent tail

    def append(self, rec: rr.RecordingStream, x: float, y: float, color: tuple[int, int, int]) -> None:
        """Add a pose position and log the pieces that changed."""
        self.points.append((x, y))
        self.colors.append(color)
        if len(self.points) - 1 - self.split >= self.block:
            self.split = len(self.points) - 1
            rec.log(f"{self.path}/history", *self._piece(0, self.split + 1))
        rec.log(f"{self.path}/recent", *self._piece(self.split, len(self.points)))

    def _piece(self, start: int, stop: int) -> tuple[rr.LineStrips2D, rr.Points2D]:
        """Points[start:stop] as one strip per run of equal colour, and dots at the off-base points."""
        pts = np.asarray(self.points[start:stop], dtype=np.float32)
        cols = self.colors[start:stop]
        strips, strip_colors = [], []
        i = 1
        while i < len(pts):  # segment k (points k-1 -> k) has colour cols[k]
            j = i
            while j + 1 < len(pts) and cols[j + 1] == cols[i]:
                j += 1
            strips.append(pts[i - 1 : j + 1])
            strip_colors.append(cols[i])
            i = j + 1
        odd = [k for k, c in enumerate(cols) if c != self.base]
        lines = rr.LineStrips2D(strips, colors=strip_colors, radii=rr.Radius.ui_points(1.2), draw_order=25.0)
        dots = rr.Points2D(
            pts[odd].reshape(-1, 2), colors=[cols[k] for k in odd], radii=rr.Radius.ui_points(3.0), draw_order=26.0
        )
        return lines, dots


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


def ellipse(
    mean_xy: np.ndarray, covariance: np.ndarray, sigma: float = ELLIPSE_SIGMA, segments: int = ELLIPSE_SEGMENTS
) -> np.ndarray:
    """Closed (segments + 1)x2 polyline of the sigma-ellipse of the xy block of a 3x3 (x, y, yaw) covariance."""
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f"expected a finite 3x3 pose covariance (x, y, yaw), got shape {c.shape}")
    xy = 0.5 * (c[:2, :2] + c[:2, :2].T)
    vals, vecs = np.linalg.eigh(xy)
    if vals[0] < -1e-9 * max(1.0, abs(vals[1])):
        raise ValueError(f"pose covariance is not positive semi-definite (xy eigenvalues {vals.tolist()})")
    t = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    circle = np.column_stack([np.cos(t), np.sin(t)])
    return np.asarray(mean_xy, dtype=np.float64)[:2] + sigma * (circle * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def _hypotheses(poses: np.ndarray, weights: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Hx3 hypothesis poses (finite rows) and their weights scaled to a maximum of 1 (uniform when not given)."""
    p = np.asarray(poses, dtype=np.float64)
    p = np.atleast_2d(p) if p.size else p.reshape(0, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected Hx3 hypotheses (x, y, yaw), got shape {p.shape}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(p) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"hypothesis_weights must be {len(p)} finite values >= 0, got {w.tolist()[:8]}")
    keep = np.all(np.isfinite(p), axis=1)
    p, w = p[keep], w[keep]
    top = w.max() if len(w) else 0.0
    return p, (w / top if top > 0 else np.ones(len(p)))


def _fmt(value: str | float) -> str:
    """A text-panel value: numbers with 4 significant digits."""
    if isinstance(value, str):
        return value
    v = float(value)
    return "n/a" if not math.isfinite(v) else f"{v:.4g}"


def summary_markdown(f: FrameLog) -> str:
    """The text panel of one frame: status, events, errors, RMSE, then the caller's extra text."""
    head = [f"**frame {f.frame}**", f"t = {f.timestamp:.2f} s" if math.isfinite(f.timestamp) else "", f"status **{f.status}**"]
    head += [f"**{name.replace('_', ' ')}**" for name, on in f.flags.items() if on]
    numbers = []
    for key, label, unit in SUMMARY_SCALARS:
        value = f.scalars.get(key)
        if value is not None and math.isfinite(float(value)):
            numbers.append(f"{label} {_fmt(value)}{' ' + unit if unit else ''}")
    extra = [f"{k}: {_fmt(v)}" for k, v in (f.text or {}).items()]
    return "\n\n".join(" · ".join(p for p in part if p) for part in (head, numbers, extra) if part)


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


def default_blueprint(
    map_extent: tuple[float, float, float, float],
    *,
    bev_with_vehicle: bool = True,  # BEV image and vehicle points in one view (needs a BevSpec), else two tabs
    metric_groups: Mapping[str, Sequence[str]] = DEFAULT_METRIC_GROUPS,
) -> rrb.Blueprint:
    """The default layout: (map over the frame's text) | (camera, BEV) over tabs of time series; side panels folded."""
    x_min, x_max, y_min, y_max = map_extent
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
    if bev_with_vehicle:
        bev_part: rrb.Container | rrb.View = rrb.Spatial2DView(name="BEV", origin="/", contents=["+ /bev/**", "+ /vehicle/**"])
    else:
        bev_part = rrb.Tabs(
            rrb.Spatial2DView(name="BEV", origin="/bev"),
            rrb.Spatial2DView(name="vehicle", origin="/", contents=["+ /vehicle/**"]),
        )
    series = [
        rrb.TimeSeriesView(name=tab, origin="/metrics", contents=_view_filter(names) + (["+ /events/**"] if k == 0 else []))
        for k, (tab, names) in enumerate(metric_groups.items())
    ]
    series.append(rrb.TimeSeriesView(name="flags", origin="/flags"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(map_view, rrb.TextDocumentView(name="frame", origin="/summary"), row_shares=[6, 1]),
            rrb.Vertical(
                rrb.Horizontal(camera_view, bev_part),
                rrb.Tabs(*series),
                row_shares=[1, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"),
    )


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
        image_every: int = 1,  # camera image, BEV and lane mask on every N-th frame only (the bulk of the file)
        max_map_points: int = 200_000,  # static map cloud cap (random subset); 0 = no cap
        max_roi_points: int = 5_000,  # per-frame ROI cloud cap, the biggest per-frame item; 0 = no cap
        bev_spec: BevSpec | None = None,  # if given, vehicle/source is drawn on the BEV image
        arrow_length: float | None = None,  # pose arrows in metres; default 3 % of the map diagonal
        trajectory_block: int = 100,  # poses per trajectory history re-log
        metric_groups: Mapping[str, Sequence[str]] | None = None,  # time-series tab -> metric names (events in the first)
        max_particles: int = 1_000,  # per-frame particle cap (random subset); 0 = no cap
        map_image_opacity: float = 0.6,
    ) -> None:
        """Open the file, send the default blueprint and log the static map."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = int(jpeg_quality)
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.image_every = int(image_every)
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
            "estimate": _Trail("world/trajectory/estimate", max(1, int(trajectory_block)), ESTIMATE_COLOR),
            "groundtruth": _Trail("world/trajectory/groundtruth", max(1, int(trajectory_block)), GROUNDTRUTH_COLOR),
        }
        self.max_particles = int(max_particles)
        self._transient: set[str] = set()  # optional per-frame entities logged so far (cleared when absent)

        self.rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)
        self.rec.save(self.path, default_blueprint=self.blueprint())
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self._log_static(map_cloud_world, map_image_bgr, max_map_points, map_image_opacity)

    # ------------------------------------------------------------------ setup

    def blueprint(self) -> rrb.Blueprint:
        """This run's default layout (see :func:`default_blueprint`)."""
        return default_blueprint(self.map_extent, bev_with_vehicle=self.bev_spec is not None, metric_groups=self.metric_groups)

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

        images = f.frame % self.image_every == 0
        if images and f.image_bgr is not None:
            rec.log("camera/image", _jpeg(f.image_bgr, self.jpeg_quality))
        if images and f.bev_bgr is not None:
            rec.log("bev/image", _jpeg(f.bev_bgr, self.jpeg_quality))
        if images and f.lane_mask is not None:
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

        color = status_color(f.status)
        est = _poses(f.estimate)
        if len(est):
            rec.log("world/estimate", self._pose_arrows(est[:1], color, 3.0))
            self._trails["estimate"].append(rec, float(est[0, 0]), float(est[0, 1]), color)
        else:
            rec.log("world/estimate", rr.Clear(recursive=False))
        self._log_uncertainty(f, est, color)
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
        self._log_events(f)
        rec.log("summary", rr.TextDocument(summary_markdown(f), media_type=rr.MediaType.MARKDOWN))
        self.frames_logged += 1

    def _transient_log(self, path: str, archetype: rr.AsComponents | None) -> None:
        """Log an optional per-frame item, or clear it when this frame has none but an earlier one had."""
        if archetype is not None:
            self._transient.add(path)
            self.rec.log(path, archetype)
        elif path in self._transient:
            self.rec.log(path, rr.Clear(recursive=False))

    def _log_uncertainty(self, f: FrameLog, est: np.ndarray, color: tuple[int, int, int]) -> None:
        """Covariance ellipse at the estimate, global-search hypotheses and particles, when given."""
        strip = None
        if f.covariance is not None and len(est):
            ring = ellipse(est[0, :2], f.covariance).astype(np.float32)
            strip = rr.LineStrips2D([ring], colors=[color], radii=rr.Radius.ui_points(1.5), draw_order=45.0)
        self._transient_log("world/estimate/covariance", strip)

        arrows = None
        if f.hypotheses is not None:
            hyp, w = _hypotheses(f.hypotheses, f.hypothesis_weights)
            rgba = np.column_stack([np.tile(HYPOTHESIS_COLOR, (len(hyp), 1)), np.round(60 + 195 * w)]).astype(np.uint8)
            vec = self.arrow_length * np.column_stack([np.cos(hyp[:, 2]), np.sin(hyp[:, 2])])
            arrows = rr.Arrows2D(
                origins=hyp[:, :2].astype(np.float32),
                vectors=vec.astype(np.float32),
                colors=rgba,
                radii=rr.Radius.ui_points(0.6 + 2.4 * w),
                draw_order=35.0,
            )
        self._transient_log("world/hypotheses", arrows)

        dots = None
        if f.particles is not None:
            pts = _subsample(_poses(f.particles), self.max_particles, seed=f.frame)
            dots = rr.Points2D(
                pts[:, :2].astype(np.float32), colors=[PARTICLE_COLOR], radii=rr.Radius.ui_points(1.2), draw_order=33.0
            )
        self._transient_log("world/particles", dots)

    def _log_events(self, f: FrameLog) -> None:
        """Markers on the first time-series tab at true flags and at a non-ok status."""
        names = [name for name, on in f.flags.items() if on]
        if f.status != "ok" and f.status not in names:
            names.append(f.status)
        if not names:
            return
        anchor_names = next(iter(self.metric_groups.values()), [])
        values = [f.scalars.get(n) for n in anchor_names]
        finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
        y = finite[0] if finite else 0.0
        for name in names:
            path = _entity("events", name)
            if path not in self._styled:
                self._styled.add(path)
                st = event_style(name)
                self.rec.log(
                    path, rr.SeriesPoints(colors=[st.color], markers=[st.marker], names=name, marker_sizes=[st.size]), static=True
                )
            self.rec.log(path, rr.Scalars(y))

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
