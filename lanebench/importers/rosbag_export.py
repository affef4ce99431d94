"""Write a recording folder as a ROS 1 bag or a ROS 2 bag (sqlite3 / MCAP) with rosbags' writers:
the other direction of `lanebench-import`, for round-trip tests and for replaying a built-in
recording in ROS. Every message is stamped with its frame's timestamp.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from lanebench.recording import Recording

STORAGES = ("rosbag1", "sqlite3", "mcap")
POSE_MSGTYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseStamped",
    "transform": "geometry_msgs/msg/TransformStamped",
    "tf": "tf2_msgs/msg/TFMessage",
}


@dataclass(frozen=True)
class BagTopics:
    """Topic names the export writes (and an import reads back)."""

    image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    odometry: str = "/odom"
    groundtruth: str = "/groundtruth"
    world_frame: str = "map"
    vehicle_frame: str = "base_link"


class _Messages:
    """Builds messages of one typestore (ROS 1 and ROS 2 differ in Header and CameraInfo fields)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # ROS 1 keeps it outside the core message set
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.t = self.store.types

    def header(self, ns: int, frame: str, seq: int) -> Any:
        stamp = self.t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def serialize(self, msg: Any) -> bytes:
        fn = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        return bytes(fn(msg, msg.__msgtype__))

    def image(self, header: Any, bgr: np.ndarray) -> Any:
        h, w = bgr.shape[:2]
        return self.t["sensor_msgs/msg/Image"](
            header=header, height=h, width=w, encoding="bgr8", is_bigendian=0, step=w * 3, data=np.ascontiguousarray(bgr).ravel()
        )

    def compressed(self, header: Any, path: Path) -> Any:
        fmt = "png" if path.suffix.lower() == ".png" else "jpeg"
        return self.t["sensor_msgs/msg/CompressedImage"](header=header, format=fmt, data=np.fromfile(path, np.uint8))

    def camera_info(self, header: Any, rec: Recording) -> Any:
        k = rec.camera.intrinsics
        dist = np.array(k.distortion, np.float64)
        fields = {
            "D": dist,
            "K": k.K.ravel(),
            "R": np.eye(3).ravel(),
            "P": np.column_stack([k.K, np.zeros(3)]).ravel(),
        }
        if not self.ros1:
            fields = {key.lower(): v for key, v in fields.items()}
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        model = "rational_polynomial" if len(dist) == 8 else "plumb_bob"
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=header, height=k.height, width=k.width, distortion_model=model, binning_x=0, binning_y=0, roi=roi, **fields
        )

    def _pose(self, pose: np.ndarray) -> Any:
        point = self.t["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0)
        q = self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(pose[2] / 2), w=math.cos(pose[2] / 2))
        return self.t["geometry_msgs/msg/Pose"](position=point, orientation=q)

    def _transform(self, header: Any, child: str, pose: np.ndarray) -> Any:
        p = self._pose(pose)
        tr = self.t["geometry_msgs/msg/Vector3"](x=p.position.x, y=p.position.y, z=0.0)
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=header,
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](translation=tr, rotation=p.orientation),
        )

    def pose(self, kind: str, header: Any, child: str, pose: np.ndarray) -> Any:
        """A planar pose as Odometry, PoseStamped, TransformStamped or a one-transform TFMessage."""
        if kind == "pose":
            return self.t["geometry_msgs/msg/PoseStamped"](header=header, pose=self._pose(pose))
        if kind == "transform":
            return self._transform(header, child, pose)
        if kind == "tf":
            return self.t["tf2_msgs/msg/TFMessage"](transforms=[self._transform(header, child, pose)])
        zero = self.t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return self.t["nav_msgs/msg/Odometry"](
            header=header,
            child_frame_id=child,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(pose), covariance=np.zeros(36)),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
            ),
        )


def write_bag(
    rec: Recording,
    path: Path,
    storage: str,
    *,
    compressed: bool = False,
    groundtruth_as: str = "pose",
    topics: BagTopics = BagTopics(),
) -> Path:
    """Write `rec` as a bag at `path` (a .bag file for rosbag1, else a bag folder) and return it."""
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    if groundtruth_as not in POSE_MSGTYPES:
        raise ValueError(f"groundtruth_as must be one of {tuple(POSE_MSGTYPES)}, got {groundtruth_as!r}")
    m = _Messages(storage == "rosbag1")
    if storage == "rosbag1":
        writer: Any = Ros1Writer(path)
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    image_topic = topics.image + "/compressed" if compressed else topics.image
    with writer:
        conns = {
            "image": writer.add_connection(image_topic, image_type, typestore=m.store),
            "info": writer.add_connection(topics.camera_info, "sensor_msgs/msg/CameraInfo", typestore=m.store),
        }
        if rec.groundtruth is not None:
            conns["gt"] = writer.add_connection(topics.groundtruth, POSE_MSGTYPES[groundtruth_as], typestore=m.store)
        if rec.odometry is not None:
            conns["odom"] = writer.add_connection(topics.odometry, POSE_MSGTYPES["odometry"], typestore=m.store)
        for i in range(len(rec)):
            ns = round(float(rec.timestamps[i]) * 1e9)
            write: Callable[[str, Any], None] = lambda key, msg, ns=ns: writer.write(conns[key], ns, m.serialize(msg))  # noqa: E731
            cam = m.header(ns, "camera", i)
            write("image", m.compressed(cam, rec.frame_paths[i]) if compressed else m.image(cam, rec.image(i)))
            write("info", m.camera_info(cam, rec))
            if rec.groundtruth is not None:
                write(
                    "gt",
                    m.pose(groundtruth_as, m.header(ns, topics.world_frame, i), topics.vehicle_frame, rec.groundtruth.pose(i)),
                )
            if rec.odometry is not None:
                write("odom", m.pose("odometry", m.header(ns, "odom", i), topics.vehicle_frame, rec.odometry.pose(i)))
    return path
