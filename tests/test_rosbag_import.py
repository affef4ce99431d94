"""ROS bags in: small ROS 1 and ROS 2 (sqlite3, MCAP) bags written with rosbags' own writers from a
hand-made recording import back into the same recording, and every input error is one line."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from lanebench.commands import import_main
from lanebench.importers.rosbag import ImportReport, PoseStream, _keep_frames
from lanebench.importers.rosbag_export import BagTopics, write_bag
from lanebench.recording import Recording, Trajectory, load_recording
from tests.handmade import MOUNT
from tests.test_experiments import experiment

TOPICS = BagTopics()
MOUNT_ARG = ",".join(f"{k}={v}" for k, v in MOUNT.items())


def bag_path(tmp: Path, storage: str) -> Path:
    return tmp / ("run.bag" if storage == "rosbag1" else "run")


def run_import(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `lanebench-import args`, in process."""
    code = 0
    try:
        import_main(args)
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def base_args(rec: Recording, bag: Path, out: Path, image_topic: str = TOPICS.image) -> list[str]:
    return [str(bag), str(out), "--image-topic", image_topic, "--map", str(rec.root / "map.yaml")]


@pytest.mark.parametrize(
    ("storage", "compressed", "gt_kind"),
    [("rosbag1", False, "pose"), ("sqlite3", True, "transform"), ("mcap", False, "tf"), ("mcap", True, "odometry")],
)
def test_bag_imports_back_into_the_same_recording(
    handmade_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], storage: str, compressed: bool, gt_kind: str
) -> None:
    rec = load_recording(handmade_recording)
    bag = write_bag(rec, bag_path(tmp_path, storage), storage, compressed=compressed, groundtruth_as=gt_kind)
    out = tmp_path / "imported"
    args = base_args(rec, bag, out, TOPICS.image + ("/compressed" if compressed else ""))
    args += ["--camera-info-topic", TOPICS.camera_info, "--mount", MOUNT_ARG, "--groundtruth-topic", TOPICS.groundtruth]
    args += ["--groundtruth-frame", TOPICS.vehicle_frame] if gt_kind == "tf" else []
    args += ["--lane-width", str(rec.lane_width), "--initial-pose=" + ",".join(map(str, rec.initial_pose))]
    code, stdout, stderr = run_import(args, capsys)
    assert code == 0, stderr
    assert f"{len(rec)} frames from" in stdout and "0 dropped" in stdout
    back = load_recording(out)
    assert len(back) == len(rec)
    for i in range(len(rec)):
        assert np.array_equal(back.image(i), rec.image(i)), i  # lossless: the same pixels as the original files
    np.testing.assert_array_equal(back.timestamps, rec.timestamps)
    np.testing.assert_allclose(back.groundtruth.poses, rec.groundtruth.poses, atol=1e-9)
    assert back.camera == rec.camera
    assert back.lane_width == rec.lane_width and np.allclose(back.initial_pose, rec.initial_pose)
    assert back.map_info.resolution == rec.map_info.resolution and back.map_info.origin == rec.map_info.origin
    assert np.array_equal(back.map_image(), rec.map_image())


def test_camera_yaml_and_odometry_come_through(
    synthetic_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = load_recording(synthetic_recording)
    assert rec.odometry is not None
    bag = write_bag(rec, bag_path(tmp_path, "rosbag1"), "rosbag1", compressed=True)
    out = tmp_path / "imported"
    args = [*base_args(rec, bag, out, TOPICS.image + "/compressed"), "--camera", str(rec.root / "camera.yaml")]
    code, _, stderr = run_import([*args, "--odom-topic", TOPICS.odometry], capsys)
    assert code == 0, stderr
    back = load_recording(out)
    assert back.camera == rec.camera and back.groundtruth is None
    np.testing.assert_allclose(back.odometry.poses, rec.odometry.poses, atol=1e-9)


def test_imported_bags_localize_exactly_like_the_original(tmp_path: Path) -> None:
    """The issue's target, on a few frames: ROS 1 and ROS 2 bags of a built-in recording give the same metrics to 1e-9."""
    table = experiment("rosbag_roundtrip").roundtrip(
        ("dataset.world.n_frames=5", "dataset.world.ground_resolution=0.005"), tmp_path
    )
    assert set(table["bag"]) == {"rosbag1", "sqlite3", "mcap"}
    assert (table["frames"] == 5).all() and (table["metrics_compared"] > 10).all()
    assert (table["max_metric_diff"] <= 1e-9).all(), table
    assert (table["max_pose_diff"] <= 1e-9).all(), table


def test_poses_are_interpolated_at_frame_stamps_and_drops_are_reported() -> None:
    stream = PoseStream("/gt", np.array([1.0, 2.0, 3.0]), np.array([[0, 0, 3.0], [1, 2, -3.0], [1, 2, -3.0]]), "map -> base")
    at = stream.at(np.array([1.0, 1.5, 2.0, 3.04]))
    np.testing.assert_allclose(at[:, :2], [[0, 0], [0.5, 1.0], [1, 2], [1, 2]])
    # yaw takes the short way across +-pi: halfway between 3.0 and -3.0 rad is pi, not 0
    assert abs(abs(at[1, 2]) - np.pi) < 1e-9 and at[0, 2] == 3.0 and at[2, 2] == -3.0
    report = ImportReport(Path("out"))
    keep = _keep_frames(np.array([0.5, 0.96, 1.5, 3.04, 3.5]), [stream], 0.05, report)
    assert keep.tolist() == [False, True, True, True, False]
    assert any("dropped 1 frames before its first and 1 after its last pose" in line for line in report.lines)


def write_empty_ros2_bag(path: Path) -> Path:
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9) as w:
        w.add_connection(TOPICS.image, "sensor_msgs/msg/Image", typestore=store)
    return path


@pytest.mark.parametrize(
    "problem", ["missing_topic", "wrong_type", "empty_bag", "not_a_bag", "no_mount", "tf_without_frame", "no_map"]
)
def test_input_errors_are_one_line_naming_bag_or_topic(
    handmade_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], problem: str
) -> None:
    rec = load_recording(handmade_recording)
    info = ["--camera-info-topic", TOPICS.camera_info, "--mount", MOUNT_ARG]
    if problem == "empty_bag":
        bag = write_empty_ros2_bag(tmp_path / "empty")
        args, says = [*base_args(rec, bag, tmp_path / "o"), *info], "has no messages"
    elif problem == "not_a_bag":
        bag = tmp_path / "nothing.bag"
        args, says = [*base_args(rec, bag, tmp_path / "o"), *info], "no such bag"
    else:
        bag = write_bag(rec, tmp_path / "b.bag", "rosbag1", groundtruth_as="tf")
        args = [*base_args(rec, bag, tmp_path / "o"), *info]
        if problem == "missing_topic":
            args[3], says = (
                "/cam/typo",
                "no topic /cam/typo for --image-topic; the bag has: /camera/camera_info (sensor_msgs/msg/CameraInfo)",
            )
        elif problem == "wrong_type":
            args[3], says = (
                TOPICS.groundtruth,
                "carries tf2_msgs/msg/TFMessage, but --image-topic needs one of sensor_msgs/msg/Image",
            )
        elif problem == "no_map":
            args[5], says = str(tmp_path / "missing.yaml"), "map file not found"
        elif problem == "no_mount":
            args, says = args[:-2], "CameraInfo has no mount: give --mount z=HEIGHT"
        else:
            args, says = [*args, "--groundtruth-topic", TOPICS.groundtruth], "is a tf topic: also give the frame to follow"
    code, _, stderr = run_import(args, capsys)
    assert code == 2
    lines = stderr.strip().splitlines()
    named = str(tmp_path / "missing.yaml") if problem == "no_map" else str(bag)  # the file at fault
    assert len(lines) == 1 and lines[0].startswith("lanebench-import: error:") and named in lines[0], stderr
    assert says in lines[0], lines[0]
    assert "Traceback" not in stderr
    assert not (tmp_path / "o").exists()  # no half-written recording is left behind


def test_a_bare_geotiff_is_a_map_and_crs_ground_truth_is_shifted(
    handmade_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.test_geotiff import as_geotiff_recording

    geo = load_recording(as_geotiff_recording(handmade_recording, tmp_path / "geo"))
    offset = yaml.safe_load((geo.root / "map.yaml").read_text())["crs_offset"]
    rec = load_recording(handmade_recording)
    gt = rec.groundtruth
    in_utm = replace(rec, groundtruth=Trajectory(gt.frame, gt.timestamp, gt.x + offset[0], gt.y + offset[1], gt.yaw))
    bag = write_bag(in_utm, bag_path(tmp_path, "mcap"), "mcap")  # ground truth as an RTK receiver gives it, in UTM
    args = [str(bag), str(tmp_path / "o"), "--image-topic", TOPICS.image, "--camera", str(rec.root / "camera.yaml")]
    args += ["--map", str(geo.map_info.image), "--crs-offset", ",".join(map(repr, offset))]
    code, stdout, stderr = run_import([*args, "--groundtruth-topic", TOPICS.groundtruth, "--groundtruth-in-crs"], capsys)
    assert code == 0, stderr
    assert "shifted from the map's CRS to the world frame" in stdout
    back = load_recording(tmp_path / "o")
    assert back.map_info.image.name == "ortho.tif" and back.map_info.origin == pytest.approx(rec.map_info.origin, abs=1e-9)
    np.testing.assert_allclose(back.groundtruth.poses, rec.groundtruth.poses, atol=2e-6)  # csv keeps micrometres
    assert [p.name for p in back.root.iterdir() if p.name.startswith(".")] == []
