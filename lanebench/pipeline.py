"""Build the stages of one run from a config: recording, the knobs derived from its scale, BEV + onboard
extractor (with its scale factor), aerial features, localizer settings and success criteria. `app.run` and the
experiments share it, so a single-frame study sees exactly what a run sees."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
from omegaconf import DictConfig

from lanebench.camera import BevSpec, BirdsEyeView
from lanebench.config import compose, to_dataclass, validate
from lanebench.datasets import load_dataset
from lanebench.errors import ConfigError, LanebenchError, RecordingError, require
from lanebench.features.aerial import (
    AerialFeatures,
    AerialSettings,
    WindowReader,
    blinding_floor,
    estimate_marking_width,
    extract_aerial,
    extract_aerial_windows,
)
from lanebench.features.mount import MountModel
from lanebench.features.onboard import OnboardExtractor, OnboardSettings, lane_spacing
from lanebench.geotiff import is_tiff, read_map
from lanebench.lanemap import LaneMap
from lanebench.localizers import (
    LOCALIZERS,
    SHARED_KEYS,
    Localizer,
    LocalizerSettings,
    PaperLocalizer,
    ParticleFilter,
    PFSettings,
    RobustLocalizer,
    RobustSettings,
)
from lanebench.localizers.mount import MountEstimator, MountFilter
from lanebench.map_cache import cache_directory, cached, map_key
from lanebench.metrics import SuccessCriteria
from lanebench.recording import MapInfo, Recording
from lanebench.registration import make_backend
from lanebench.registration.field import FieldRegistration, map_settings, point_cell, weak_pose_information
from lanebench.scale import AUTO, TAPE, RoadScale, is_auto, resolve, road_scale

S = TypeVar("S")  # a localizer's settings dataclass


@dataclass
class Pipeline:
    """Everything a run needs before its first frame."""

    cfg: DictConfig
    recording: Recording
    extractor: OnboardExtractor
    aerial: AerialFeatures
    settings: LocalizerSettings  # the paper localizer's (the configured one, or its defaults)
    criteria: SuccessCriteria
    road_scale: RoadScale = TAPE  # what the auto knobs were derived from ...
    derived: dict[str, float] = field(default_factory=dict)  # ... and the values they got (cfg holds them too)

    @property
    def map_resolution(self) -> float:
        return float(self.recording.map_info.resolution)

    @property
    def lane_width(self) -> float | None:
        lw = self.recording.lane_width or self.cfg.extractor.lane_width
        return None if lw is None else float(lw)

    @property
    def scale(self) -> float:
        return self.extractor.settings.scale

    def source(self, frame: int) -> np.ndarray:
        """Vehicle-frame lane cloud of one frame."""
        return self.extractor.extract(self.recording.image(frame)).points

    def truth(self, frame: int) -> np.ndarray:
        require(self.recording.groundtruth is not None, "dataset", f"{self.recording.root} has no groundtruth.csv")
        return self.recording.groundtruth.pose(frame)  # type: ignore[union-attr]

    @cached_property
    def map_bgr(self) -> np.ndarray:
        """The aerial image (read again on first use: set-up does not keep a large map's pixels around)."""
        return self.recording.map_layers()[0]

    @cached_property
    def lanemap(self) -> LaneMap:
        """The whole map's cleaned, classified markings and nearest tables (built on first use).

        The tables reach half a lane width from the markings (no point between two lines is farther from
        both; the field's gate is a quarter lane width), so their memory follows the paint, not the map."""
        clean = self.cfg.localizer.get("clean_map", True) is not False
        band = None if self.lane_width is None else 0.5 * self.lane_width
        info = self.recording.map_info
        given = self.cfg.extractor.get("marking_width")
        hint = None if is_auto(given) else float(given)
        aerial_settings = aerial_extraction(self.cfg, marking_colours(self.cfg))
        key = map_key(info, aerial_settings, "lanemap", clean, band, hint, self.aerial.yellow is not None)
        unknown = self.aerial.unseen  # a marking under glare or crossing a light streak is not seen

        def build() -> LaneMap:
            return LaneMap.build(
                self.aerial.mask, info, self.aerial.glare, hint, clean, band=band, unknown=unknown, yellow=self.aerial.yellow
            )

        return cached(cache_directory(self.cfg.dataset.get("cache_dir")), key, build)

    @property
    def mount_choice(self) -> str | None:
        """`extractor.mount`: fixed | estimated, or None for each method's own default (paper fixed, robust estimated)."""
        return self.cfg.extractor.get("mount")  # validated with the config (config.ExtractorSettings)

    def make_localizer(self) -> Localizer:
        """The localizer the config names (`localizer.name`)."""
        name = str(self.cfg.localizer.name)
        if name == "paper":
            return self.localizer(mount=self.mount_estimator() if self.mount_choice == "estimated" else None)
        mount = {"mount": self.mount_choice} if self.mount_choice else {}
        return self.particle_filter(**mount) if name == "pf" else self.robust(**mount)

    def mount_estimator(self) -> MountEstimator:
        """Per-frame pitch / roll from this map for a method that registers the pose on its own."""
        s = RobustSettings()
        lane_width = self.required_lane_width("extractor.mount=estimated")
        model = map_settings(self.lanemap, self.extractor.bev.spec.resolution, lane_width)
        registration = FieldRegistration(self.lanemap, MountModel(self.recording.camera, self.scale), model)
        spread = MountFilter(np.radians(s.mount_sigma_deg), np.radians(s.mount_rate_deg_s))
        return MountEstimator(registration, spread, weak_pose_information(lane_width), point_cell(self.lanemap))

    def method_settings(self, kind: type[S], name: str, **overrides: Any) -> S:
        """Settings of localizer `name`: the configured ones when it is the configured localizer, else its
        defaults, with `overrides` on top."""
        configured = str(self.cfg.localizer.name) == name
        base = to_dataclass(kind, self.cfg.localizer, "localizer", ignore=SHARED_KEYS) if configured else kind()
        return replace(base, **overrides)

    def required_lane_width(self, who: str) -> float:
        """The lane width, or a one-line error naming `who` needs it."""
        lane_width = self.lane_width
        require(lane_width is not None, "extractor.lane_width", f"{who} needs dataset.yaml lane_width or extractor.lane_width")
        return float(lane_width)  # type: ignore[arg-type]

    def robust(self, **settings: Any) -> RobustLocalizer:
        """The robust tracker on this map; `settings` override RobustSettings fields."""
        return RobustLocalizer(
            self.lanemap,
            self.extractor,
            MountModel(self.recording.camera, self.scale),
            self.required_lane_width("the robust tracker"),
            self.method_settings(RobustSettings, "robust", **settings),
            self.lanemap.unknown,
        )

    def particle_filter(self, **settings: Any) -> ParticleFilter:
        """The particle filter on this map, seeded from cfg.seed; `settings` override PFSettings fields."""
        return ParticleFilter(
            self.lanemap,
            self.extractor,
            MountModel(self.recording.camera, self.scale),
            self.required_lane_width("the particle filter"),
            self.method_settings(PFSettings, "pf", **settings),
            self.aerial.unknown,
            seed_value=int(self.cfg.seed),
        )

    def localizer(
        self,
        backend: str | None = None,
        offsets: np.ndarray | None = None,
        mount: MountEstimator | None = None,
        **settings: Any,
    ) -> PaperLocalizer:
        """The paper's localizer on this map with the configured (or another named) backend; `settings`
        override LocalizerSettings fields, `offsets` (Kx3) replaces the initial-pose pattern and `mount`
        re-projects each frame with its estimated pitch / roll."""
        other = backend not in (None, self.cfg.backend.name)
        backend_cfg = resolve(compose([f"backend={backend}"]), self.road_scale)[0].backend if other else self.cfg.backend
        return PaperLocalizer(
            self.aerial.points,
            make_backend(backend_cfg, self.map_resolution),
            replace(self.settings, **settings),
            self.aerial.unknown,
            offsets=offsets,
            mount=mount,
        )


def estimate_scale(rec: Recording, extractor: OnboardExtractor, lane_width: float, frames: int) -> float:
    """Map lane width over the onboard lane spacing measured in the first frames (median)."""
    spec = extractor.bev.spec
    x_probe = spec.x_min + 0.3 * (spec.x_max - spec.x_min)
    spacings = []
    for i in range(min(frames, len(rec))):
        image = rec.try_image(i)  # an unreadable frame is skipped here too (warned; dataset.strict=true raises)
        if image is None:
            continue
        sp = lane_spacing(extractor.extract(image).fits, x_probe)
        if sp is not None and sp > 0:
            spacings.append(sp)
    if not spacings:
        raise ConfigError("extractor.onboard.scale", f"auto: no two lane lines found in the first {frames} frames of {rec.root}")
    return lane_width / float(np.median(spacings))


def no_markings_error(map_bgr: np.ndarray, info: MapInfo, settings: AerialSettings) -> LanebenchError:
    """Why an aerial map gave no markings: a map.yaml resolution off by a power of ten (markings appear at
    another scale), else the extractor settings."""
    for factor in (0.1, 10.0, 0.01, 100.0):
        other = replace(info, resolution=info.resolution * factor)
        if len(extract_aerial(map_bgr, other, settings).points):
            return RecordingError(
                info.source or info.image,
                f"resolution {info.resolution:g} m/px looks wrong: no lane markings at that scale in {info.image.name}, "
                f"but there are at {other.resolution:g} m/px",
            )
    return ConfigError(
        "extractor.aerial", f"no lane markings found in {info.image} at {info.resolution:g} m/px (checked 0.01x to 100x too)"
    )


def marking_colours(cfg: DictConfig) -> tuple[str, ...]:
    """The colours extracted (`extractor.classes`): auto is the paper's white for the paper localizer (faithful)
    and white and yellow for the robust tracker, which matches each colour to its own."""
    classes = cfg.extractor.get("classes", AUTO)
    if is_auto(classes):
        return ("white",) if str(cfg.localizer.get("name", "paper")) == "paper" else ("white", "yellow")
    return tuple(str(c) for c in classes)


def aerial_extraction(cfg: DictConfig, colours: tuple[str, ...]) -> AerialSettings:
    """extractor.aerial's settings for these colours; with `localizer.glare_from_contrast` (an option of the robust
    tracker and the particle filter, off by default) a floor too bright for any paint to pass the contrast test is
    glare too."""
    settings = replace(to_dataclass(AerialSettings, cfg.extractor.aerial, "extractor.aerial"), colours=colours)
    if cfg.localizer.get("glare_from_contrast", False):  # a bool: config.validate checked it
        return replace(settings, glare_level=min(settings.glare_level, blinding_floor(settings)))
    return settings


def map_windows(rec: Recording) -> WindowReader:
    """The map read window by window: a GeoTIFF from its tiles (a large orthomosaic never sits in memory whole),
    any other image decoded on the first read, once for every user of this reader, and sliced."""
    info = rec.map_info
    if is_tiff(info.image):
        return lambda r0, r1, c0, c1: read_map(info.image, (r0, c0, r1 - r0, c1 - c0))
    layers = functools.cache(rec.map_layers)

    def window(r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray | None]:
        bgr, valid = layers()
        return bgr[r0:r1, c0:c1], None if valid is None else valid[r0:r1, c0:c1]

    return window


def build_pipeline(cfg: DictConfig, *, progress: bool = False) -> Pipeline:
    """Validate the config against the recording and build every stage (one-line errors on bad input).

    The knobs left `auto` are derived from the recording's scale first (lanebench.scale)."""
    validate(cfg)
    rec = load_dataset(cfg.dataset, progress=progress)
    colours = marking_colours(cfg)
    windows = map_windows(rec)  # the set-up's stages share one decoded map (a large PNG decodes in seconds)

    def marking_estimate(lane_width: float) -> float:
        first, _ = resolve(cfg, RoadScale(lane_width, None, rec.map_info.resolution, rec.camera.mount.z, "", ""))
        settings = aerial_extraction(first, colours)
        key = map_key(rec.map_info, settings, lane_width, "marking width")
        estimate = lambda: estimate_marking_width(windows, rec.map_info, lane_width, settings)  # noqa: E731
        return cached(cache_directory(cfg.dataset.get("cache_dir")), key, estimate)

    scale = road_scale(cfg, rec.lane_width, rec.map_info.resolution, rec.camera.mount.z, marking_estimate)
    cfg, derived = resolve(cfg, scale)
    validate(cfg)
    bev = BirdsEyeView(rec.camera, to_dataclass(BevSpec, cfg.bev, "bev"))
    require(bev.valid.mean() > 0.01, "bev", f"the BEV area sees almost no ground through {rec.root}/camera.yaml")
    onboard = to_dataclass(OnboardSettings, cfg.extractor.onboard, "extractor.onboard", ignore=("scale",))
    onboard = replace(onboard, colours=colours)
    if cfg.localizer.get("polyfit") is False:  # the robust tracker keeps every marking blob (see conf/localizer/robust.yaml)
        onboard = replace(onboard, polyfit=replace(onboard.polyfit, enabled=False))
    if (k := cfg.localizer.get("floor_smoothing_px")) is not None:  # the robust tracker's and the pf's onboard floor level
        onboard = replace(onboard, segmentation=replace(onboard.segmentation, floor_smoothing_px=int(k)))
    extractor = OnboardExtractor(bev, onboard)
    factor = cfg.extractor.onboard.scale
    if factor == "auto":
        lane_width = rec.lane_width or cfg.extractor.lane_width
        require(
            lane_width is not None, "extractor.lane_width", "scale=auto needs dataset.yaml lane_width or extractor.lane_width"
        )
        factor = estimate_scale(rec, extractor, float(lane_width), int(cfg.extractor.scale_frames))
    require(isinstance(factor, int | float) and factor > 0, "extractor.onboard.scale", f"must be > 0 or 'auto', got {factor!r}")
    extractor.settings = replace(onboard, scale=float(factor))

    aerial_settings = aerial_extraction(cfg, colours)

    def extract() -> AerialFeatures:
        aerial = extract_aerial_windows(windows, rec.map_info, aerial_settings)
        if len(aerial.points) == 0:
            raise no_markings_error(rec.map_layers()[0], rec.map_info, aerial_settings)
        return aerial

    aerial = cached(cache_directory(cfg.dataset.get("cache_dir")), map_key(rec.map_info, aerial_settings), extract)
    name = str(cfg.localizer.get("name", "paper"))
    require(name in LOCALIZERS, "localizer.name", f"unknown localizer {name!r} (available: {', '.join(LOCALIZERS)})")
    paper = name == "paper"
    settings = to_dataclass(LocalizerSettings, cfg.localizer, "localizer", ignore=SHARED_KEYS) if paper else LocalizerSettings()
    criteria = to_dataclass(SuccessCriteria, cfg.metrics.success, "metrics.success")
    criteria.validate()
    pipe = Pipeline(cfg, rec, extractor, aerial, replace(settings, seed=int(cfg.seed)), criteria)
    pipe.road_scale, pipe.derived = scale, derived
    return pipe
