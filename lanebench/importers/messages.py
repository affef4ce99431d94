"""ROS message contents as lanebench needs them: image pixels (BGR), planar poses, stamps.

Field names follow rosbags' deserialised classes, which keep ROS 1's upper-case CameraInfo
fields (K, D) and ROS 2's lower-case ones (k, d); both are accepted.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "tf/msg/tfMessage",
)
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

# ROS encodings -> (channels, OpenCV conversion to BGR or None); Bayer names follow cv_bridge's mapping
_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "mono8": (1, cv2.COLOR_GRAY2BGR),
    "8uc1": (1, cv2.COLOR_GRAY2BGR),
    "8uc3": (3, None),
    "bayer_rggb8": (1, cv2.COLOR_BayerBG2BGR),
    "bayer_bggr8": (1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": (1, cv2.COLOR_BayerGR2BGR),
    "bayer_grbg8": (1, cv2.COLOR_BayerGB2BGR),
    "yuv422": (2, cv2.COLOR_YUV2BGR_UYVY),
    "uyvy": (2, cv2.COLOR_YUV2BGR_UYVY),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2BGR_YUY2),
    "yuyv": (2, cv2.COLOR_YUV2BGR_YUY2),
}


def stamp_ns(msg: Any) -> int:
    """Header stamp in nanoseconds (0 when the message has none)."""
    header = getattr(msg, "header", None)
    if header is None:
        return 0
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def image_problem(msg: Any, msgtype: str) -> str | None:
    """Why an image message cannot be read (None when it can)."""
    if msgtype.endswith("CompressedImage"):
        return "compressedDepth images are depth, not camera images" if "compresseddepth" in msg.format.lower() else None
    if msg.encoding.lower() not in _ENCODINGS:
        return f"image encoding '{msg.encoding}' is not supported (8-bit colour, mono, Bayer or YUV 4:2:2)"
    return None


def image_bgr(msg: Any, msgtype: str) -> np.ndarray | None:
    """BGR uint8 pixels of an Image or CompressedImage message; None when they cannot be decoded."""
    data = np.frombuffer(memoryview(msg.data), np.uint8)
    if msgtype.endswith("CompressedImage"):
        return cv2.imdecode(data, cv2.IMREAD_COLOR)
    channels, conversion = _ENCODINGS[msg.encoding.lower()]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if step < w * channels or data.size < step * h:
        return None
    pixels = data[: step * h].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    return pixels.copy() if conversion is None else cv2.cvtColor(pixels, conversion)


def yaw_of(q: Any) -> float:
    """Heading (rotation about z, rad) of a quaternion message."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def planar_poses(msg: Any, msgtype: str, child_frame: str | None) -> list[tuple[int, float, float, float, str, str]]:
    """(stamp ns, x, y, yaw, parent frame, child frame) of each pose a message carries."""
    if msgtype in ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"):
        out = []
        for t in msg.transforms:
            if child_frame is None or t.child_frame_id.lstrip("/") == child_frame.lstrip("/"):
                tr = t.transform
                out.append(
                    (stamp_ns(t), tr.translation.x, tr.translation.y, yaw_of(tr.rotation), t.header.frame_id, t.child_frame_id)
                )
        return out
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tr = msg.transform
        return [(stamp_ns(msg), tr.translation.x, tr.translation.y, yaw_of(tr.rotation), msg.header.frame_id, msg.child_frame_id)]
    pose = msg.pose.pose if msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped") else msg.pose
    child = getattr(msg, "child_frame_id", "")
    return [(stamp_ns(msg), pose.position.x, pose.position.y, yaw_of(pose.orientation), msg.header.frame_id, child)]


def camera_info_parts(msg: Any) -> tuple[int, int, np.ndarray, np.ndarray, str, tuple[int, int, int, int]]:
    """(width, height, K, D, distortion model, (binning_x, binning_y, roi width, roi height)) of a CameraInfo."""
    k = getattr(msg, "k", None)
    k = msg.K if k is None else k
    d = getattr(msg, "d", None)
    d = msg.D if d is None else d
    binning = (int(msg.binning_x), int(msg.binning_y), int(msg.roi.width), int(msg.roi.height))
    return (
        int(msg.width),
        int(msg.height),
        np.asarray(k, np.float64),
        np.asarray(d, np.float64),
        str(msg.distortion_model),
        binning,
    )
