"""Real camera, real road: the pinhole model, lens distortion, BEV and lane extraction on the
Udacity CarND images in ../shared/data (skipped where that folder is absent).

The camera is calibrated from its chessboard photos by `lanebench-calibrate` (camera.yaml, loaded
with load_camera and the mount given as `--mount` would give it); its mount comes from the straight-road
frames (the ego-lane lines' vanishing point gives pitch and yaw, their 3.7 m spacing at the
bottom row gives the height). Then, in the BEV, the two ego-lane lines must come out parallel,
straight and a lane width apart: a check of the geometry on data lanebench did not make."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import cv2
import numpy as np
import pytest

from lanebench.camera import BevSpec, BirdsEyeView, Camera
from lanebench.commands import calibrate_main
from lanebench.features.onboard import OnboardExtractor, OnboardSettings, PolyFitSettings
from lanebench.features.segment import WhiteSegmentation
from lanebench.recording import load_camera

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "udacity-carnd"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real images not found at {DATA}")

LANE = 3.7  # US highway lane (from the data set's write-up)
# ego-lane line points of the straight frames, from the write-up: (585,460)-(203,720), (695,460)-(1127,720)
LEFT, RIGHT = ((203.0, 720.0), (585.0, 460.0)), ((1127.0, 720.0), (695.0, 460.0))


@pytest.fixture(scope="module")
def camera_yaml(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """camera.yaml from `lanebench-calibrate` on the chessboard photos, and what it printed."""
    out = tmp_path_factory.mktemp("udacity") / "camera.yaml"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):  # the square size is unknown; intrinsics do not depend on it
        calibrate_main([str(DATA / "camera_cal"), "--pattern", "9x6", "--square", "0.025", "--out", str(out)])
    return out, buffer.getvalue()


def test_chessboards_calibrate_below_one_pixel(camera_yaml: tuple[Path, str]) -> None:
    printed = camera_yaml[1]
    found = int(printed.split(" chessboard photos")[0].split()[-1])
    assert found >= 10, printed
    assert float(printed.split("reprojection RMS ")[1].split(" px")[0]) < 1.0, printed


@pytest.fixture(scope="module")
def camera(camera_yaml: tuple[Path, str]) -> Camera:
    """The calibrated camera with its mount from the straight-road frames, loaded as `--mount` would give it."""
    k = load_camera(camera_yaml[0], {"z": 1.0, "pitch_deg": 0.0}).intrinsics  # intrinsics only: the mount follows
    fx, fy, cx, cy = k.fx, k.fy, k.cx, k.cy
    vp = np.cross(np.cross([*LEFT[0], 1.0], [*LEFT[1], 1.0]), np.cross([*RIGHT[0], 1.0], [*RIGHT[1], 1.0]))
    vp = vp[:2] / vp[2]
    pitch = np.arctan((cy - vp[1]) / fy)  # positive = tilted down
    yaw = np.arctan((vp[0] - cx) / fx)  # road direction right of centre = camera turned left
    depression = pitch + np.arctan((LEFT[0][1] - cy) / fy)
    depth = fx * LANE / (RIGHT[0][0] - LEFT[0][0])
    height = depth / (np.cos(pitch) / np.tan(depression) + np.sin(pitch))
    mount = {"x": 0.0, "y": 0.0, "z": float(height), "pitch_deg": float(np.degrees(pitch)), "yaw_deg": float(np.degrees(yaw))}
    return load_camera(camera_yaml[0], mount)


def extractor(camera: Camera, max_saturation: float) -> OnboardExtractor:
    """Highway-sized settings: 0.15 m lines, 6-30 m ahead, 5 cm BEV pixels."""
    seg = WhiteSegmentation(max_line_width=0.4, contrast_threshold=0.25, max_saturation=max_saturation, min_cluster_area=0.05)
    fit = PolyFitSettings(window_half_width=0.5, min_separation=1.5, band=0.4)
    return OnboardExtractor(BirdsEyeView(camera, BevSpec(6.0, 30.0, -6.0, 6.0, 0.05)), OnboardSettings(seg, fit))


def test_calibrated_mount_is_plausible(camera: Camera) -> None:
    assert 0.8 < camera.mount.z < 1.8  # a car's roof-line camera
    assert abs(camera.mount.pitch_deg) < 5 and abs(camera.mount.yaw_deg) < 5


@pytest.mark.parametrize("name", ["straight_lines1", "straight_lines2"])
def test_ego_lane_is_straight_parallel_and_a_lane_wide_in_the_bev(camera: Camera, name: str) -> None:
    feats = extractor(camera, max_saturation=1.0).extract(cv2.imread(str(DATA / "test_images" / f"{name}.jpg")))
    at = {x: sorted(np.polyval(f.coeffs, x) for f in feats.fits) for x in (8.0, 25.0)}
    left = [min((y for y in at[x] if y > 0), default=np.nan) for x in at]
    right = [max((y for y in at[x] if y < 0), default=np.nan) for x in at]
    widths = np.array(left) - np.array(right)
    assert np.all(np.abs(widths - LANE) < 0.35), widths  # a lane apart at 8 m and at 25 m ahead ...
    assert abs(widths[0] - widths[1]) < 0.35  # ... so parallel to within about 1 degree over 17 m
    assert abs(left[0] - left[1]) < 0.3 and abs(right[0] - right[1]) < 0.3  # and straight ahead


def test_white_only_segmentation_rejects_the_yellow_line(camera: Camera) -> None:
    image = cv2.imread(str(DATA / "test_images" / "straight_lines1.jpg"))
    white = extractor(camera, max_saturation=0.35).extract(image)
    anyc = extractor(camera, max_saturation=1.0).extract(image)
    left_yellow = lambda pts: int(np.sum((pts[:, 1] > 1.0) & (pts[:, 1] < 2.5)))  # noqa: E731
    assert left_yellow(anyc.points) > 5 * max(left_yellow(white.points), 1)  # the paper extracts white markings only
