"""Any road scale: knobs derived from the recording, yellow markings as their own class, the world presets."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from lanebench.app import run
from lanebench.config import compose
from lanebench.datasets import synthetic_config
from lanebench.features.segment import WhiteSegmentation, marking_masks
from lanebench.geometry import transform_points
from lanebench.lanemap import Colour, LineClass, with_colour
from lanebench.pipeline import Pipeline, build_pipeline, marking_colours
from lanebench.scale import KNOBS, TAPE, TAPE_LANE_WIDTH, RoadScale, resolve
from lanebench.world.generate import SyntheticConfig, config_hash
from lanebench.world.markings import MarkingKind

FPS = ("dataset.world.fps=10",)


def test_derived_knobs_grow_with_the_lane_width() -> None:
    road = RoadScale(3.5, None, 0.1, 10 * TAPE.camera_height, "test", "-")  # map and camera never bind here
    tape_cfg, tape = resolve(compose(["localizer=paper"]), TAPE)
    road_cfg, derived = resolve(compose(["localizer=paper"]), road)
    assert set(derived) == set(tape) and "backend.max_correspondence_distance" in derived
    for knob in KNOBS:
        if knob.key not in derived or knob.bound:
            continue
        assert derived[knob.key] == pytest.approx(tape[knob.key] * (3.5 / TAPE_LANE_WIDTH) ** knob.power, rel=1e-9)
    assert road_cfg.backend.max_correspondence_distance == pytest.approx(0.05 * 3.5 / 0.3, rel=1e-9)
    assert 9 < derived["localizer.roi_length"] / tape["localizer.roi_length"] < 12  # ~10x the tape value
    assert tape_cfg.bev.x_max == 1.5 and tape_cfg.localizer.spread_xy == 0.05  # the tape scale gives the tape numbers exactly


def test_the_other_scales_bound_their_knobs() -> None:
    coarse_map = RoadScale(3.5, 0.15, 0.1, 1.4, "test", "given")
    cfg, derived = resolve(compose(["localizer=robust"]), coarse_map)
    assert derived["bev.resolution"] == pytest.approx(0.005 * 3.5 / 0.3)  # lane/60 is finer than the 0.1 m map pixel
    assert cfg.bev.x_max == pytest.approx(1.5 * 1.4 / 0.18)  # no farther than 8.3 camera heights
    wide = RoadScale(0.3, 0.08, 0.005, 0.18, "test", "given")
    _, derived = resolve(compose(), wide)
    assert derived["extractor.aerial.segmentation.max_line_width"] == pytest.approx(1.5 * 0.08)  # wider paint than lane/5


def test_explicit_values_win() -> None:
    cfg = compose(["backend.max_correspondence_distance=0.07", "bev.x_max=2.0", "localizer=paper"])
    out, derived = resolve(cfg, RoadScale(3.5, None, 0.1, 1.4, "test", "-"))
    assert out.backend.max_correspondence_distance == 0.07 and out.bev.x_max == 2.0
    assert "backend.max_correspondence_distance" not in derived and "bev.x_max" not in derived
    assert "bev.x_min" in derived


def test_the_tape_preset_is_the_generator_of_version_3() -> None:
    # the default config resolves to the dataclass defaults, so the default recordings keep their cache keys and bytes
    assert config_hash(synthetic_config(compose().dataset.world)) == config_hash(SyntheticConfig())
    assert "track_scale" not in SyntheticConfig().to_dict()


@pytest.fixture(scope="module")
def duckietown() -> Pipeline:
    return build_pipeline(compose(["dataset.world.preset=duckietown", *FPS, "dataset.max_frames=40", "localizer=robust"]))


def test_presets_generate_at_their_scale(duckietown: Pipeline) -> None:
    road = build_pipeline(compose(["dataset.world.preset=road", *FPS, "dataset.max_frames=2", "localizer=robust"]))
    assert road.recording.lane_width == 3.5 and road.recording.map_info.resolution == 0.1
    assert road.lanemap.stats.dash_length == pytest.approx(3.0, rel=0.25)  # 3 m dashes seen in a 10 cm/px map
    assert road.lanemap.stats.dash_period == pytest.approx(12.0, rel=0.25)
    assert road.derived["bev.x_max"] > 10 * duckietown.derived["bev.x_max"]
    assert duckietown.recording.lane_width == pytest.approx(0.2685)
    assert duckietown.lanemap.stats.marking_width == pytest.approx(0.048, rel=0.25)  # the white tape
    assert duckietown.lanemap.stats.yellow_width == pytest.approx(0.024, rel=0.3)  # the yellow centre tape


def _truth_labels(pipe: Pipeline) -> np.ndarray:
    return cv2.imread(str(pipe.recording.root / "truth" / "map_labels.png"), cv2.IMREAD_GRAYSCALE)


def test_yellow_is_its_own_class_in_the_map(duckietown: Pipeline) -> None:
    labels = cv2.dilate(_truth_labels(duckietown), np.ones((3, 3), np.uint8))  # paint edges blur by a pixel
    yellow = duckietown.aerial.yellow > 0
    white = (duckietown.aerial.mask > 0) & ~yellow
    assert yellow.sum() > 1000
    assert (labels[yellow] == MarkingKind.DASHED).mean() > 0.95  # the centre dashes are the yellow paint
    assert (labels[white & (labels > 0)] == MarkingKind.SOLID).mean() > 0.95
    paint = cv2.imread(str(duckietown.recording.root / "truth" / "map_labels.png"), cv2.IMREAD_GRAYSCALE) == MarkingKind.DASHED
    assert yellow[paint].mean() > 0.5


def test_yellow_is_its_own_class_onboard(duckietown: Pipeline) -> None:
    labels = cv2.dilate(_truth_labels(duckietown), np.ones((5, 5), np.uint8))
    info = duckietown.recording.map_info
    hits = []
    for frame in (0, 5, 10, 30, 35):
        feats = duckietown.extractor.extract(duckietown.recording.image(frame))
        assert feats.colours is not None and len(feats.colours) == len(feats.points)
        world = transform_points(duckietown.truth(frame), feats.points)
        uv = np.floor(info.world_to_pixel(world) + 0.5).astype(int)
        lab = labels[np.clip(uv[:, 1], 0, info.height - 1), np.clip(uv[:, 0], 0, info.width - 1)]
        yellow = feats.colours == Colour.YELLOW
        if yellow.sum() > 50:  # of the points that land on paint (the camera's unknown wobble moves the rest off it)
            hits.append(
                ((lab[yellow & (lab > 0)] == MarkingKind.DASHED).mean(), (lab[~yellow & (lab > 0)] == MarkingKind.SOLID).mean())
            )
    # yellow points are yellow paint; a few white ones are the blurred, desaturated rims of the yellow dashes
    assert len(hits) >= 2 and all(y > 0.95 and w > 0.8 for y, w in hits), hits
    white_only = build_pipeline(
        compose(["dataset.world.preset=duckietown", *FPS, "dataset.max_frames=40", "extractor.classes=[white]"])
    )
    assert white_only.aerial.yellow is None and white_only.extractor.extract(white_only.recording.image(5)).colours is None


def test_a_short_robust_run_on_duckietown(tmp_path: Path) -> None:
    strict = ("metrics.success.position_m=0.05", "metrics.success.heading_deg=2.0")
    overrides = ["dataset.world.preset=duckietown", *FPS, "dataset.max_frames=40", "localizer=robust", *strict]
    run(compose([*overrides, "logging.rerun=false", "logging.progress=false"]), tmp_path)
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["success_rate"] >= 0.9
    assert summary["road_scale"]["derived"]["bev.x_max"] == pytest.approx(1.5 * 0.108 / 0.18)


def test_white_and_yellow_strokes_are_told_apart() -> None:
    img = np.full((120, 200, 3), 50, np.uint8)  # dark floor
    img[:, 40:48] = (230, 232, 235)  # white stripe (BGR)
    img[:, 120:126] = (40, 190, 225)  # yellow stripe
    white, yellow, _ = marking_masks(
        img, np.ones(img.shape[:2], bool), 0.005, WhiteSegmentation(max_line_width=0.06), yellow=True
    )
    assert white[:, 40:48].all() and not white[:, 120:126].any()
    assert yellow is not None and yellow[:, 120:126].all() and not yellow[:, 40:48].any()
    assert not (white[:, :30].any() or yellow[:, :30].any())


def test_the_colours_follow_the_localizer_unless_given() -> None:
    assert marking_colours(compose(["localizer=paper"])) == ("white",)
    assert marking_colours(compose(["localizer=robust"])) == ("white", "yellow")
    assert marking_colours(compose(["localizer=robust", "extractor.classes=[white]"])) == ("white",)


def test_a_line_class_a_colour_lacks_matches_every_marking_of_that_colour(duckietown: Pipeline) -> None:
    lanemap = duckietown.lanemap
    yellow = np.argwhere(lanemap.yellow)[:50]
    pts = lanemap.info.pixel_to_world(yellow[:, 1], yellow[:, 0])
    solid = with_colour(np.full(len(pts), LineClass.SOLID, np.int8), np.full(len(pts), Colour.YELLOW, np.int8))
    q, _, inside = lanemap.nearest(pts, solid)  # Duckietown's yellow is only dashed: "yellow solid" reads all yellow
    assert inside.all() and np.max(np.linalg.norm(q - pts, axis=1)) < 2 * lanemap.stats.yellow_width
