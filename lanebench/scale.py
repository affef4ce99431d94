"""Every metric knob from the recording's own scale: its lane width, marking width and map resolution.

The defaults were set on the 1:10 tape track (lane 0.30 m between marking centres). A knob left `auto`
(or null) in the config takes that tape value times lane_width / 0.30 m (an area: squared; a rate per
metre driven: divided), so the same config works on a 0.3 m tape lane, a Duckietown lane and a 3.5 m
road. Three knobs also respect the other scales: the BEV pixel is never coarser than the map's pixel, the BEV
reaches no farther (in camera heights) than on the tape car, and the widest stroke still called a marking
is at least 1.5 marking widths (estimated from the
map when `extractor.marking_width` is not given). A number in the config wins. At the tape scale the
ratio is exactly 1, so every derived value is the tape value itself, to the bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

TAPE_LANE_WIDTH = 0.30  # metres: the scale the defaults below were set on
TAPE_CAMERA_HEIGHT = 0.18  # metres: the tape car's camera height
MARKING_MARGIN = 1.5  # the widest stroke still called a marking, in marking widths (blur widens paint by a few px)
AUTO = "auto"


@dataclass(frozen=True)
class RoadScale:
    """What sets a recording's scale, and where each number came from."""

    lane_width: float
    marking_width: float | None  # None: not needed (no knob that uses it is auto), not given, or implausible
    map_resolution: float
    camera_height: float  # camera.yaml's mount z
    lane_source: str  # dataset.yaml | extractor.lane_width | tape (assumed: the recording gives none)
    marking_source: str  # extractor.marking_width | map (estimated) | -

    @property
    def ratio(self) -> float:
        """Lane width over the tape lane's."""
        return self.lane_width / TAPE_LANE_WIDTH

    def summary(self, derived: dict[str, float]) -> dict[str, Any]:
        """For metrics.json: the scale and the values derived from it."""
        return {
            "lane_width_m": self.lane_width,
            "lane_width_from": self.lane_source,
            "marking_width_m": self.marking_width,
            "map_resolution_m": self.map_resolution,
            "camera_height_m": self.camera_height,
            "derived": derived,
        }


@dataclass(frozen=True)
class Knob:
    """One derived knob: its config key, its value at the tape scale and how it grows with the lane width."""

    key: str
    tape: float
    power: int = 1  # 1: a length, 2: an area, -1: per metre driven
    bound: str = ""  # "map": at most the map resolution | "marking": at least MARKING_MARGIN marking widths |
    # "camera": at most the tape value x camera height / 0.18 m (farther ground smears over more than a BEV row)

    def value(self, scale: RoadScale) -> float:
        v = self.tape * scale.ratio**self.power
        if self.bound == "map":
            return min(v, scale.map_resolution)
        if self.bound == "camera":
            return min(v, self.tape * (scale.camera_height / TAPE_CAMERA_HEIGHT))
        if self.bound == "marking" and scale.marking_width is not None:
            return max(v, MARKING_MARGIN * scale.marking_width)
        return v


_SEG = ("max_line_width", "min_cluster_area")
KNOBS: tuple[Knob, ...] = (
    Knob("bev.x_min", 0.15),
    Knob("bev.x_max", 1.5, bound="camera"),
    Knob("bev.y_min", -0.75),
    Knob("bev.y_max", 0.75),
    Knob("bev.resolution", 0.005, bound="map"),
    Knob("extractor.onboard.segmentation.max_line_width", 0.06, bound="marking"),
    Knob("extractor.onboard.segmentation.min_cluster_area", 0.0005, power=2),
    Knob("extractor.onboard.polyfit.window_half_width", 0.06),
    Knob("extractor.onboard.polyfit.min_separation", 0.12),
    Knob("extractor.onboard.polyfit.band", 0.04),
    Knob("extractor.aerial.segmentation.max_line_width", 0.06, bound="marking"),
    Knob("extractor.aerial.segmentation.min_cluster_area", 0.0005, power=2),
    Knob("extractor.aerial.glare_min_area", 0.002, power=2),
    Knob("extractor.aerial.glare_dilate", 0.02),
    Knob("extractor.aerial.unknown_margin", 0.05),
    Knob("backend.max_correspondence_distance", 0.05),
    Knob("backend.robust_scale", 0.02),
    # the paper's localizer
    Knob("localizer.roi_length", 4.0),
    Knob("localizer.roi_width", 4.0),
    Knob("localizer.spread_xy", 0.05),
    Knob("localizer.max_nn_rmse", 0.25),
    # the robust tracker
    Knob("localizer.init_sigma_xy", 0.03),
    Knob("localizer.odometry_noise.trans_per_s", 0.01),
    Knob("localizer.odometry_noise.rot_per_m", 0.02, power=-1),
    Knob("localizer.velocity_noise.trans_per_s", 0.1),
    Knob("localizer.velocity_noise.rot_per_m", 0.05, power=-1),
    Knob("localizer.velocity_noise.start_speed", 1.0),
)
TAPE = RoadScale(TAPE_LANE_WIDTH, None, 0.005, TAPE_CAMERA_HEIGHT, "tape", "-")


def is_auto(value: Any) -> bool:
    return value is None or value == AUTO


def auto_knobs(cfg: DictConfig) -> list[Knob]:
    """The knobs this config leaves to the recording (present in it and `auto` / null)."""
    return [
        k for k in KNOBS if OmegaConf.select(cfg, k.key, default="missing") != "missing" and is_auto(OmegaConf.select(cfg, k.key))
    ]


def needs_marking_width(cfg: DictConfig) -> bool:
    """Whether an auto knob depends on the marking width and the config does not give it."""
    return is_auto(cfg.extractor.get("marking_width")) and any(k.bound == "marking" for k in auto_knobs(cfg))


def resolve(cfg: DictConfig, scale: RoadScale) -> tuple[DictConfig, dict[str, float]]:
    """(a copy of cfg with every auto knob set from `scale`, the values set by key)."""
    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    assert isinstance(out, DictConfig)
    derived = {}
    for knob in auto_knobs(out):
        derived[knob.key] = float(knob.value(scale))
        OmegaConf.update(out, knob.key, derived[knob.key], merge=False)
    return out, derived


def at_tape_scale(node: Any, group: str) -> dict[str, Any]:
    """A config group's mapping with its auto knobs at their tape values, for a stage built from the config
    alone (build_pipeline resolves them from the recording before any stage sees them)."""
    values = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
    assert isinstance(values, dict)
    for knob in KNOBS:
        prefix, _, key = knob.key.rpartition(".")
        if prefix == group and key in values and is_auto(values[key]):
            values[key] = knob.value(TAPE)
    return values


def road_scale(
    cfg: DictConfig,
    lane_width: float | None,
    map_resolution: float,
    camera_height: float,
    marking_estimate: Callable[[float], float],
) -> RoadScale:
    """The recording's scale: its lane width (dataset.yaml, else extractor.lane_width, else the tape lane),
    the marking width (extractor.marking_width, else measured on the map, only when a knob needs it)."""
    given = cfg.extractor.get("lane_width")
    if lane_width is not None:
        lane, source = float(lane_width), "dataset.yaml"
    elif given is not None:
        lane, source = float(given), "extractor.lane_width"
    else:
        lane, source = TAPE_LANE_WIDTH, "tape (assumed: give dataset.yaml lane_width or extractor.lane_width)"
    marking, marking_source = None, "-"
    if not is_auto(cfg.extractor.get("marking_width")):
        marking, marking_source = float(cfg.extractor.marking_width), "extractor.marking_width"
    elif needs_marking_width(cfg):
        marking, marking_source = float(marking_estimate(lane)), "map"
        # under two map pixels the paint is not resolved (area / perimeter cannot measure it), and no paint is a third
        # of a lane wide: either way the estimate is no measurement (a map.yaml resolution off is reported later)
        if not 2 * map_resolution <= marking < lane / 3:
            marking, marking_source = None, "map (implausible, ignored)"
    return RoadScale(lane, marking, float(map_resolution), float(camera_height), source, marking_source)


def format_derived(scale: RoadScale, derived: dict[str, float]) -> str:
    """The short block a run prints: the scale and every value derived from it."""
    if not derived:
        return ""
    head = f"scale: lane {scale.lane_width:g} m ({scale.lane_source}), map {scale.map_resolution:g} m/px"
    head += f", camera {scale.camera_height:g} m high"
    if scale.marking_width is not None:
        head += f", marking {scale.marking_width:.4g} m ({scale.marking_source})"
    items = [f"{k.split('.', 1)[1] if k.startswith('localizer.') else k}={_short(v)}" for k, v in derived.items()]
    lines, line = [], ""
    for item in items:
        if line and len(line) + len(item) > 110:
            lines.append(line)
            line = ""
        line = f"{line}  {item}" if line else item
    lines.append(line)
    return "\n".join([head, *("  " + ln for ln in lines)])


def _short(v: float) -> str:
    return f"{v:.4g}" if np.isfinite(v) else str(v)
