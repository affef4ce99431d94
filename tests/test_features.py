"""Lane features against the generator's truth: precision / recall of marking pixels, and the
BEV of a synthetic frame lying on the aerial map at the true pose."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from lanebench.camera import BevSpec, BirdsEyeView, Camera
from lanebench.features.aerial import AerialSettings, blinding_floor, extract_aerial
from lanebench.features.line_classes import classify_pixels, edge_band
from lanebench.features.onboard import OnboardExtractor, OnboardSettings, PolyFitSettings, lane_spacing
from lanebench.features.segment import (
    WhiteSegmentation,
    disc_filter,
    marking_masks,
    remove_small_clusters,
    voxel_downsample,
    without_small_blobs,
)
from lanebench.geometry import transform_points
from lanebench.recording import MapInfo, load_recording
from lanebench.registration.nearest import KdTree
from lanebench.world.camera_render import render_marking_mask
from lanebench.world.generate import SyntheticConfig
from lanebench.world.scene import build_world
from lanebench.world.schedules import wobbled_mount

FRAMES = (0, 13, 26, 39)
SYNTHETIC = SyntheticConfig(n_frames=40, fps=10.0, seed=3)  # the conftest fixture's world


def true_map_cloud(rec_root: Path) -> np.ndarray:
    rec = load_recording(rec_root)
    truth = cv2.imread(str(rec_root / "truth" / "map_markings.png"), cv2.IMREAD_GRAYSCALE) > 0
    rows, cols = np.nonzero(truth)
    return rec.map_info.pixel_to_world(cols, rows)


def test_aerial_extraction_precision_recall(synthetic_recording: Path) -> None:
    rec = load_recording(synthetic_recording)
    feats = extract_aerial(rec.map_image(), rec.map_info, AerialSettings())
    truth = cv2.imread(str(synthetic_recording / "truth" / "map_markings.png"), cv2.IMREAD_GRAYSCALE) > 0
    found = feats.mask > 0
    # a found pixel counts as right within one pixel of true paint (the map is blurred)
    near_truth = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    precision = (found & near_truth).sum() / found.sum()
    visible = truth & (feats.glare == 0)  # paint under saturated glare is invisible by construction
    recall = (found & visible).sum() / visible.sum()
    # measured on this world: precision ~0.8 (white pipe / cable / box rims remain), recall ~0.95
    assert precision > 0.7, precision
    assert recall > 0.9, recall


def test_onboard_extraction_precision_recall(synthetic_recording: Path) -> None:
    """Segmentation quality alone: the truth is rendered through the same wobbled camera as the
    frame and warped by the same (nominal) BEV, so the geometry error of the wobble cancels."""
    rec = load_recording(synthetic_recording)
    world = build_world(SYNTHETIC.world_spec())
    wobble = np.loadtxt(synthetic_recording / "truth" / "mount_wobble.csv", delimiter=",", skiprows=1)
    extractor = OnboardExtractor(BirdsEyeView(rec.camera, BevSpec()))
    precisions, recalls = [], []
    for i in FRAMES:
        feats = extractor.extract(rec.image(i))
        actual = Camera(rec.camera.intrinsics, wobbled_mount(rec.camera.mount, wobble[i, 1:]))
        truth = (extractor.bev.warp(render_marking_mask(world, actual, rec.groundtruth.pose(i))) > 127) & extractor.bev.valid
        near = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # blur widens tape by a pixel
        found = feats.mask > 0
        precisions.append((found & near).sum() / max(found.sum(), 1))
        recalls.append((found & truth).sum() / max(truth.sum(), 1))
    # measured on this recording: precision 0.99 on three frames, 0.75 where a white box stands
    # beside the road (its edges pass as thin white strokes)
    assert np.median(precisions) > 0.95 and min(precisions) > 0.7, precisions
    assert np.mean(recalls) > 0.8, recalls


def test_bev_overlays_map_at_true_pose(synthetic_recording: Path) -> None:
    rec = load_recording(synthetic_recording)
    target = KdTree(true_map_cloud(synthetic_recording))
    extractor = OnboardExtractor(BirdsEyeView(rec.camera, BevSpec()))
    for i in FRAMES:
        pts = extractor.extract(rec.image(i)).points
        assert len(pts) > 500
        gt = rec.groundtruth.pose(i)
        d, _ = target.query(transform_points(gt, pts))
        on_paint = np.mean(d < 0.01)
        assert np.median(d) < 0.012 and on_paint > 0.5, (i, np.median(d), on_paint)  # the cloud lies on the paint
        left = gt + np.array([-np.sin(gt[2]), np.cos(gt[2]), 0.0]) * 0.08
        shifted, _ = target.query(transform_points(left, pts))
        assert np.mean(shifted < 0.01) < 0.5 * on_paint  # 8 cm to the side, it visibly does not


def test_lane_spacing_and_scale(synthetic_recording: Path) -> None:
    rec = load_recording(synthetic_recording)
    extractor = OnboardExtractor(BirdsEyeView(rec.camera, BevSpec()))
    feats = extractor.extract(rec.image(0))
    assert len(feats.fits) >= 2
    spacing = lane_spacing(feats.fits, 0.5)
    assert spacing == pytest.approx(rec.lane_width, abs=0.02)  # adjacent marking centres are a lane apart


def test_voxel_downsample_keeps_one_mean_per_cell() -> None:
    pts = np.array([[0.001, 0.001], [0.004, 0.003], [0.051, 0.0]])
    out = voxel_downsample(pts, 0.01)
    assert len(out) == 2
    assert np.allclose(sorted(out[:, 0]), [0.0025, 0.051])


def test_a_dark_noisy_floor_is_not_paint_once_its_level_is_taken_on_the_smoothed_brightness() -> None:
    """On a dark floor (58 grey, noise sigma 3.5: Duckietown's foam) the opening's erosion finds a pixel some 3
    sigma below the floor's level within its disc, and 1.25 x that passes a share of the raw noise as paint;
    with the level taken on a 3x3 box average the floor stays floor and the line stays whole."""
    res = 0.005
    h, w = 160, 240
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 0.5)  # a camera's slightly correlated noise
    floor = 58 + 3.5 * noise / noise.std()
    cols = np.mgrid[0:h, 0:w][1]
    line = np.abs(cols - w / 2) < 5
    bgr = np.repeat(np.clip(np.where(line, 200.0, floor), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    valid = np.ones((h, w), bool)
    away = ~cv2.dilate(line.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    raw, _, _ = marking_masks(bgr, valid, res, WhiteSegmentation(max_line_width=0.09), yellow=False)
    smooth, _, _ = marking_masks(bgr, valid, res, WhiteSegmentation(max_line_width=0.09, floor_smoothing_px=3), yellow=False)
    assert (raw[away] > 0).mean() > 0.005  # the raw level lets the noise through
    assert (smooth[away] > 0).mean() < 0.2 * (raw[away] > 0).mean()
    assert (smooth[line] > 0).mean() > 0.99


def test_local_background_ignores_the_unseen_ground_at_the_apex_of_the_view() -> None:
    """A BEV's view is a triangle that narrows to its apex next to the car, narrower there than the background
    disc: measured over the black unseen ground too, the local background at the apex is the black fill and the
    whole noisy dark floor there passes as bright. Measured on the view only, only the white line does."""
    res, cfg = 0.005, WhiteSegmentation(max_line_width=0.09)
    h, w = 200, 300
    rng = np.random.default_rng(0)
    floor = np.clip(60 + 1.5 * rng.standard_normal((h, w)), 0, 255)
    rows, cols = np.mgrid[0:h, 0:w]
    view = np.abs(cols - w / 2) < 10 + 0.7 * (h - rows)  # 20 px wide at the apex (bottom), the disc is 36 px
    line = np.abs(cols - (w / 2 + 0.3 * (h - rows))) < 5
    value = np.where(line, 200.0, floor)
    bgr = np.repeat(np.where(view, value, 0).astype(np.uint8)[..., None], 3, axis=2)
    white, _, _ = marking_masks(bgr, view, res, cfg, yellow=False)
    away = view & ~cv2.dilate(line.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    apex = away & (rows >= h - 20)  # where the view is narrower than the disc
    assert (white[apex] > 0).mean() < 0.01  # the floor is floor, up to the apex
    assert (white[away] > 0).mean() < 0.002
    assert (white[line & view] > 0).mean() > 0.95


def test_a_glow_too_bright_for_paint_to_pass_is_unknown_not_empty() -> None:
    """Under a glow whose floor is above 255 / (1 + contrast) even paint at full scale fails the contrast test:
    the map cannot show a marking there, and says so (unknown) with that floor as its glare level (the option
    `localizer.glare_from_contrast`), though the glow is below the saturated 240. With 240 alone
    the line just ends there, and the onboard points beyond the end pulled the fit (Duckietown)."""
    res, h, w = 0.005, 400, 400
    rows, cols = np.mgrid[0:h, 0:w]
    glow = 175.0 * np.exp(-((rows - 200.0) ** 2 + (cols - 200.0) ** 2) / (2 * 80.0**2))
    floor = 58.0 + glow  # peaks at 233, under the 240 of saturated glare
    line = np.abs(cols - 200) < 5
    value = np.clip(np.where(line, 235.0 + glow, floor), 0, 255)
    bgr = np.repeat(value.astype(np.uint8)[..., None], 3, axis=2)
    info = MapInfo(Path("glow.png"), res, (0.0, 0.0), h, w)
    saturated = AerialSettings(segmentation=WhiteSegmentation(max_line_width=0.09))
    blinding = replace(saturated, glare_level=blinding_floor(saturated))
    feats, before = (extract_aerial(bgr, info, s) for s in (blinding, saturated))
    missed = line & (feats.mask == 0)
    assert missed.any()  # the glow hides part of the line
    assert feats.unknown.mask[missed].all()  # and wherever it does, the map says it cannot tell
    assert not before.unknown.mask[line & (before.mask == 0)].all()  # the saturated level alone left a silent gap
    assert (feats.mask[line & (np.abs(rows - 200) > 170)] > 0).mean() > 0.95  # away from the glow the line is paint


@pytest.mark.parametrize("k", [3, 9, 25, 37])
def test_disc_filter_equals_opencvs_elliptic_kernel(k: int) -> None:
    """The union of rectangles erodes and dilates exactly as OpenCV's k x k ellipse, borders included."""
    rng = np.random.default_rng(k)
    image = cv2.GaussianBlur(rng.integers(0, 256, (61, 83), dtype=np.uint8), (3, 3), 0)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    assert np.array_equal(disc_filter(image, k, dilate=False), cv2.erode(image, disc))
    assert np.array_equal(disc_filter(image, k, dilate=True), cv2.dilate(image, disc))


def test_blobs_of_the_extraction_classify_as_a_fresh_labelling(synthetic_recording: Path) -> None:
    """The extractor's blob labels (kept from dropping small clusters) give the same solid / dashed classes as
    labelling the final mask again (every blob kept, as the robust tracker extracts), and the same mask as
    remove_small_clusters."""
    rec = load_recording(synthetic_recording)
    ex = OnboardExtractor(BirdsEyeView(rec.camera, BevSpec()), OnboardSettings(polyfit=PolyFitSettings(enabled=False)))
    edge = edge_band(ex.roi)
    for i in FRAMES:
        f = ex.extract(rec.image(i))
        assert f.blobs is not None
        fresh = classify_pixels(f.mask, edge, ex.bev.spec.resolution, 0.1)
        assert np.array_equal(classify_pixels(f.mask, edge, ex.bev.spec.resolution, 0.1, f.blobs), fresh)
        assert len(np.unique(fresh)) > 1  # both short and long blobs in view: the test can tell
    noise = (np.random.default_rng(0).random((40, 50)) > 0.6).astype(np.uint8) * 255
    assert np.array_equal(without_small_blobs(noise, 5)[0], remove_small_clusters(noise, 5))


def test_colour_tests_by_table_equal_the_float_definitions() -> None:
    """marking_masks' table look-ups give exactly the float32 tests they stand for: brighter than (1 + contrast)
    times the background, HSV saturation under / over its bounds, hue in the yellow range."""
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 256, (120, 150, 3), dtype=np.uint8)
    bgr[:60, :, 1] = bgr[:60, :, 2]  # a yellowish half
    valid = rng.random((120, 150)) > 0.1
    cfg = WhiteSegmentation(contrast_threshold=0.3, max_saturation=0.3, min_yellow_saturation=0.4, yellow_hue_deg=(30.0, 75.0))
    white, yellow, background = marking_masks(bgr, valid, 0.005, cfg, yellow=True)
    v = bgr.max(axis=2).astype(np.float32)
    chroma = v - bgr.min(axis=2)
    bright = valid & (v > np.float32(1.3) * np.maximum(background, 8).astype(np.float32))
    hue = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[..., 0].astype(np.float32) * 2.0
    assert np.array_equal(white > 0, bright & (chroma < np.float32(0.3) * np.maximum(v, 1.0)))
    assert yellow is not None
    expected = bright & (chroma >= np.float32(0.4) * np.maximum(v, 1.0)) & (hue >= 30.0) & (hue <= 75.0)
    assert np.array_equal(yellow > 0, expected) and expected.any() and (white > 0).any()
