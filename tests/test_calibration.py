"""Camera files as users have them: ROS camera_info YAML + mount in load_camera, and
`lanebench-calibrate` on chessboard photos rendered through a known, distorted camera."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from lanebench.calibration import board_points
from lanebench.commands import calibrate_main
from lanebench.errors import RecordingError
from lanebench.recording import load_camera

K_TRUE = np.array([[520.0, 0, 318.0], [0, 515.0, 243.0], [0, 0, 1]])
D_TRUE = np.array([-0.28, 0.09, 0.001, -0.0005, 0.0])
SIZE = (640, 480)
PATTERN, SQUARE = (9, 6), 0.025

# what camera_calibration's cameracalibrator writes (ost.yaml), plus lanebench's mount block
ROS_YAML = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [520.0, 0.0, 318.0, 0.0, 515.0, 243.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28, 0.09, 0.001, -0.0005, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [450.0, 0.0, 318.0, 0.0, 0.0, 450.0, 243.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""
MOUNT = "mount: {x: 0.1, y: 0.0, z: 0.2, pitch_deg: 20.0, yaw_deg: 0.0, roll_deg: 0.0}\n"


def test_ros_camera_info_yaml_with_mount_loads(tmp_path: Path) -> None:
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_YAML + MOUNT)
    cam = load_camera(path)
    k = cam.intrinsics
    assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 520.0, 515.0, 318.0, 243.0)
    assert k.distortion == tuple(D_TRUE)
    assert cam.mount.z == 0.2 and cam.mount.pitch_deg == 20.0
    assert load_camera(path, {"z": 0.3}).mount.z == 0.3  # --mount keys override the file's


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda t: t, "missing 'mount'"),
        (lambda t: t.replace("plumb_bob", "equidistant") + MOUNT, "distortion_model 'equidistant' is not supported"),
        (lambda t: t.replace("image_height: 480\n", "") + MOUNT, "lacks 'image_height'"),
        (lambda t: t.replace("data: [520.0, 0.0, 318.0", "data: [0.0, 0.0, 318.0") + MOUNT, "the camera is not calibrated"),
        (lambda t: t + "mount: {x: 0.0, z: null, pitch_deg: null}\n", "mount z, pitch_deg not filled in"),
    ],
)
def test_bad_camera_info_yaml_is_one_line(tmp_path: Path, edit, says: str) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "camera.yaml"
    path.write_text(edit(ROS_YAML))
    with pytest.raises(RecordingError, match=says) as err:
        load_camera(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def chessboard_photo(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """A grey photo of the board through K_TRUE, D_TRUE (each pixel looked up through the lens model)."""
    px_per_m, margin = 2000, 1.0  # board texture: 50 px squares, one white square of margin
    cols, rows = PATTERN[0] + 1, PATTERN[1] + 1
    sq = int(SQUARE * px_per_m)
    tex = np.full((int((rows + 2 * margin) * sq), int((cols + 2 * margin) * sq)), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                y, x = int((r + margin) * sq), int((c + margin) * sq)
                tex[y : y + sq, x : x + sq] = 0
    # board metres (origin at the first inner corner) -> texture pixels
    m_to_tex = np.array([[px_per_m, 0, (1 + margin) * sq], [0, px_per_m, (1 + margin) * sq], [0, 0, 1]])
    r, _ = cv2.Rodrigues(rvec)
    h_img = K_TRUE @ np.column_stack([r[:, 0], r[:, 1], tvec])  # board metres -> ideal pixels
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=np.float64), np.arange(SIZE[1], dtype=np.float64))
    ideal = cv2.undistortPoints(np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2), K_TRUE, D_TRUE, P=K_TRUE)
    board = np.linalg.inv(h_img) @ np.column_stack([ideal.reshape(-1, 2), np.ones(u.size)]).T
    tex_px = m_to_tex @ (board / board[2])
    mx = tex_px[0].reshape(SIZE[1], SIZE[0]).astype(np.float32)
    my = tex_px[1].reshape(SIZE[1], SIZE[0]).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT, borderValue=200)


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("chessboards")
    centre = board_points(PATTERN, SQUARE).mean(axis=0)
    for i, (ax, ay, dist, sx) in enumerate(
        [
            (0.0, 0.0, 0.32, 0.0),
            (0.4, 0.0, 0.35, 0.05),
            (-0.4, 0.1, 0.35, -0.05),
            (0.0, 0.45, 0.33, 0.0),
            (0.1, -0.45, 0.34, 0.04),
            (0.3, 0.3, 0.4, -0.06),
            (-0.3, -0.3, 0.38, 0.06),
            (0.2, -0.2, 0.28, 0.0),
        ]
    ):
        rvec = np.array([ax, ay, 0.05 * i])
        r, _ = cv2.Rodrigues(rvec)
        tvec = np.array([sx, 0.01 * (i % 3 - 1), dist]) - r @ centre
        cv2.imwrite(str(folder / f"board{i:02d}.png"), chessboard_photo(rvec, tvec))
    (folder / "blank.png").write_bytes(cv2.imencode(".png", np.full((SIZE[1], SIZE[0]), 128, np.uint8))[1].tobytes())
    return folder


def test_calibrate_recovers_the_camera_and_writes_a_loadable_camera_yaml(
    photos: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camera.yaml"
    calibrate_main([str(photos), "--pattern", "9x6", "--square", str(SQUARE), "--out", str(out)])
    printed = capsys.readouterr().out
    assert "from 8 chessboard photos" in printed and "no chessboard found in 1: blank.png" in printed
    assert "fill in mount z, pitch_deg" in printed
    rms = float(printed.split("reprojection RMS ")[1].split(" px")[0])
    assert rms < 0.3
    data = yaml.safe_load(out.read_text())
    assert data["image_width"] == 640 and data["distortion_model"] == "plumb_bob"
    with pytest.raises(RecordingError, match="mount z, pitch_deg not filled in"):
        load_camera(out)  # the placeholder must be filled in before use
    cam = load_camera(out, {"z": 0.2, "pitch_deg": 15.0})
    k = cam.intrinsics
    assert abs(k.fx - 520) < 2 and abs(k.fy - 515) < 2 and abs(k.cx - 318) < 2 and abs(k.cy - 243) < 2
    assert abs(k.distortion[0] - D_TRUE[0]) < 0.02
    # where the boards were seen, the recovered lens undistorts like the true one (within 1 px)
    grid = np.array([[140.0, 120.0], [500.0, 120.0], [320.0, 240.0], [140.0, 360.0], [500.0, 360.0]]).reshape(-1, 1, 2)
    a = cv2.undistortPoints(grid, K_TRUE, D_TRUE, P=K_TRUE)
    b = cv2.undistortPoints(grid, k.K, np.array(k.distortion), P=K_TRUE)
    assert np.abs(a - b).max() < 1.0


def test_calibrate_with_mount_and_errors(photos: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "camera.yaml"
    boards = sorted(photos.glob("board*.png"))[:4]
    calibrate_main(
        [*map(str, boards), "--pattern", "9x6", "--square", "0.025", "--out", str(out), "--mount", "z=0.25,pitch_deg=18"]
    )
    capsys.readouterr()
    assert load_camera(out).mount.z == 0.25
    for args, says in [
        ([str(photos / "blank.png")] * 3 + ["--pattern", "9x6"], "chessboard was found whole in 0 of 3 photos"),
        ([str(boards[0]), "--pattern", "nine"], "--pattern 'nine': expected inner corners as COLSxROWS"),
        ([str(tmp_path / "none.jpg"), "--pattern", "9x6"], "missing or not an image"),
        ([*map(str, boards), "--pattern", "9x6", "--mount", "height=3"], "expected key=value pairs with keys x, y, z"),
    ]:
        with pytest.raises(SystemExit) as exit_:
            calibrate_main([*args, "--square", "0.025", "--out", str(tmp_path / "x.yaml")])
        err = capsys.readouterr().err.strip()
        assert exit_.value.code == 2 and len(err.splitlines()) == 1 and says in err, err
