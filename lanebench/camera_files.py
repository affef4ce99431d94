"""Camera files as users have them: ROS camera_info YAML (camera_calibration's output) plus a
`mount:` block, `--mount key=value,...` options, and writing camera_info YAML back.

`recording.load_camera` calls `camera_fields` first, so both layouts of camera.yaml reach the
same validation; the bag importer reuses `intrinsics_fields` on CameraInfo messages.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lanebench.camera import Intrinsics, Mount
from lanebench.errors import LanebenchError, RecordingError

MOUNT_KEYS = ("x", "y", "z", "pitch_deg", "yaw_deg", "roll_deg")
# ROS distortion models that OpenCV's standard model evaluates (coefficient counts lanebench accepts)
OPENCV_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}


def is_camera_info(data: dict[str, Any]) -> bool:
    """True for a ROS camera_info YAML (camera_calibration / camera_info_manager layout)."""
    return "camera_matrix" in data or "image_width" in data


def intrinsics_fields(source: str | Path, width: Any, height: Any, k: Any, d: Any, model: Any) -> dict[str, Any]:
    """lanebench camera.yaml keys from ROS camera_info parts (K row-major 3x3, D, distortion_model)."""
    k_arr = np.asarray(k, dtype=np.float64).ravel() if k is not None else np.zeros(0)
    if k_arr.size != 9 or not np.all(np.isfinite(k_arr)):
        raise RecordingError(source, "camera_matrix must hold 9 finite numbers (row-major 3x3)")
    if k_arr[0] <= 0 or k_arr[4] <= 0:
        raise RecordingError(source, f"camera_matrix has fx={k_arr[0]}, fy={k_arr[4]}: the camera is not calibrated")
    if abs(k_arr[1]) > 1e-9 * k_arr[0]:
        raise RecordingError(source, f"camera_matrix has skew {k_arr[1]}; lanebench's pinhole model has none")
    dist = [float(v) for v in np.asarray(d if d is not None else [], dtype=np.float64).ravel()]
    model = str(model or "plumb_bob")
    if any(dist) and model not in OPENCV_MODELS:
        raise RecordingError(
            source,
            f"distortion_model '{model}' is not supported (use plumb_bob or rational_polynomial, or rectify the images)",
        )
    if any(dist) and len(dist) not in OPENCV_MODELS[model]:
        raise RecordingError(source, f"{model} needs {' or '.join(map(str, OPENCV_MODELS[model]))} coefficients, got {len(dist)}")
    return {
        "width": width,
        "height": height,
        "fx": float(k_arr[0]),
        "fy": float(k_arr[4]),
        "cx": float(k_arr[2]),
        "cy": float(k_arr[5]),
        "distortion": dist if any(dist) else [0.0] * 5,
    }


def _matrix_data(path: Path, data: dict[str, Any], key: str) -> Any:
    block = data.get(key)
    if not isinstance(block, dict) or not isinstance(block.get("data"), list):
        raise RecordingError(path, f"camera_info '{key}' must be a mapping with a 'data' list")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in block["data"]):
        raise RecordingError(path, f"camera_info '{key}.data' must hold numbers")
    return block["data"]


def camera_fields(path: Path, data: dict[str, Any], mount: dict[str, float] | None = None) -> dict[str, Any]:
    """camera.yaml contents in lanebench's layout: ROS camera_info converted, `mount` merged over the file's."""
    if is_camera_info(data):
        for key in ("image_width", "image_height"):
            if key not in data:
                raise RecordingError(path, f"camera_info YAML lacks '{key}'")
        dist = _matrix_data(path, data, "distortion_coefficients") if "distortion_coefficients" in data else []
        fields = intrinsics_fields(
            path,
            data["image_width"],
            data["image_height"],
            _matrix_data(path, data, "camera_matrix"),
            dist,
            data.get("distortion_model"),
        )
        data = {**fields, "mount": data.get("mount")}
    if mount:
        base = data.get("mount") if isinstance(data.get("mount"), dict) else {}
        data = {**data, "mount": {**base, **mount}}
    block = data.get("mount")
    if isinstance(block, dict):
        unfilled = [k for k in MOUNT_KEYS if k in block and block[k] is None]
        if unfilled:
            raise RecordingError(
                path,
                f"mount {', '.join(unfilled)} not filled in: measure the camera's position (m) and angles (deg) on the "
                "vehicle and write them in, or pass --mount",
            )
    return data


def parse_mount(text: str, option: str = "--mount") -> dict[str, float]:
    """`z=0.2,pitch_deg=20` -> {'z': 0.2, 'pitch_deg': 20.0}; bad keys or values are one-line errors."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in MOUNT_KEYS:
            raise LanebenchError(f"{option} {text!r}: expected key=value pairs with keys {', '.join(MOUNT_KEYS)}")
        try:
            number = float(value)
        except ValueError:
            raise LanebenchError(f"{option} {text!r}: {key} must be a number, got {value!r}") from None
        if not math.isfinite(number):
            raise LanebenchError(f"{option} {text!r}: {key} must be finite")
        out[key] = number
    return out


def camera_info_yaml(intr: Intrinsics, mount: Mount | dict[str, Any], camera_name: str = "camera", comment: str = "") -> str:
    """ROS camera_info YAML (readable by camera_info_manager) with lanebench's `mount:` block appended."""
    k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    p = [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    dist = [float(v) for v in intr.distortion]
    m = mount if isinstance(mount, dict) else {key: getattr(mount, key) for key in MOUNT_KEYS}
    data = {
        "image_width": intr.width,
        "image_height": intr.height,
        "camera_name": camera_name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k]},
        "distortion_model": "rational_polynomial" if len(dist) == 8 else "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": len(dist), "data": dist},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in p]},
    }
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    mount_doc = (
        "# mount: the camera's optical centre in the vehicle frame (x forward, y left, z up; metres) and its\n"
        "# angles (pitch_deg > 0 tilts down, yaw_deg > 0 turns left, roll_deg > 0 clockwise from behind)\n"
    )
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)  # matrices inline, as ROS writes them
    return head + body + mount_doc + yaml.safe_dump({"mount": m}, sort_keys=False)
