"""Pinhole camera on a vehicle mount (MATLAB monoCamera conventions) and its bird's-eye view.

Frames follow ../shared/spec/dataset-format.md: vehicle x forward, y left, z up; the optical
axis is vehicle +x at zero angles, image u points to vehicle -y and v to vehicle -z; mount
rotations apply yaw, then pitch (positive down), then roll (positive clockwise from behind).
Image pixels use OpenCV's convention (pixel centres at integer coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from lanebench.errors import require

# Vehicle-body axes (x fwd, y left, z up) -> OpenCV optical axes (x right, y down, z fwd).
_BODY_TO_OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with optional OpenCV distortion (k1 k2 p1 p2 k3)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distorted(self) -> bool:
        return any(abs(d) > 0 for d in self.distortion)


@dataclass(frozen=True)
class Mount:
    """Camera optical centre and orientation in the vehicle frame (metres, degrees)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.2
    pitch_deg: float = 20.0
    yaw_deg: float = 0.0
    roll_deg: float = 0.0

    def rotation(self) -> np.ndarray:
        """Rotation of the camera body in the vehicle frame: Rz(yaw) Ry(pitch) Rx(roll)."""
        y, p, r = np.radians([self.yaw_deg, self.pitch_deg, self.roll_deg])
        rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        return rz @ ry @ rx


@dataclass(frozen=True)
class Camera:
    """A calibrated camera mounted on the vehicle: projects vehicle points to pixels and back."""

    intrinsics: Intrinsics
    mount: Mount

    @cached_property
    def R_cam_from_vehicle(self) -> np.ndarray:
        return _BODY_TO_OPTICAL @ self.mount.rotation().T

    @cached_property
    def t_cam_from_vehicle(self) -> np.ndarray:
        return -self.R_cam_from_vehicle @ np.array([self.mount.x, self.mount.y, self.mount.z])

    def vehicle_to_pixel(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 (or Nx2 ground, z = 0) vehicle points; returns (Nx2 pixels, in-front mask)."""
        pts = np.asarray(pts, dtype=np.float64)
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.zeros(len(pts))])
        pc = pts @ self.R_cam_from_vehicle.T + self.t_cam_from_vehicle
        front = pc[:, 2] > 1e-6
        if self.intrinsics.distorted:
            uv, _ = cv2.projectPoints(
                pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.intrinsics.K, np.array(self.intrinsics.distortion)
            )
            return uv.reshape(-1, 2), front
        z = np.where(front, pc[:, 2], 1.0)
        k = self.intrinsics
        return np.column_stack([k.fx * pc[:, 0] / z + k.cx, k.fy * pc[:, 1] / z + k.cy]), front

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions in the vehicle frame through Nx2 pixels (undistorting first)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        k = self.intrinsics
        if k.distorted:
            n = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.K, np.array(k.distortion)).reshape(-1, 2)
        else:
            n = np.column_stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy])
        d_cam = np.column_stack([n, np.ones(len(n))])
        d = d_cam @ self.R_cam_from_vehicle  # R^T applied to rows
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def pixel_to_ground(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Intersect pixel rays with the ground plane z = 0: (Nx2 vehicle points, hits-ground mask)."""
        d = self.pixel_rays(uv)
        origin = np.array([self.mount.x, self.mount.y, self.mount.z])
        hit = d[:, 2] < -1e-9
        t = np.where(hit, -origin[2] / np.where(hit, d[:, 2], -1.0), 0.0)
        return origin[:2] + d[:, :2] * t[:, None], hit

    def ground_homography(self) -> np.ndarray:
        """3x3 H mapping ground (x, y, 1) in vehicle metres to undistorted pixels (u, v, 1)."""
        r, t = self.R_cam_from_vehicle, self.t_cam_from_vehicle
        return self.intrinsics.K @ np.column_stack([r[:, 0], r[:, 1], t])


@dataclass(frozen=True)
class BevSpec:
    """Output area of the bird's-eye view in vehicle metres and its resolution (like birdsEyeView)."""

    x_min: float = 0.15
    x_max: float = 1.5
    y_min: float = -0.75
    y_max: float = 0.75
    resolution: float = 0.005  # metres per BEV pixel

    def __post_init__(self) -> None:
        require(self.resolution > 0, "bev.resolution", f"must be > 0, got {self.resolution}")
        require(self.x_max > self.x_min >= 0, "bev.x_min", f"need 0 <= x_min < x_max, got {self.x_min}, {self.x_max}")
        require(self.y_max > self.y_min, "bev.y_min", f"need y_min < y_max, got {self.y_min}, {self.y_max}")
        rows, cols = self.shape
        require(rows * cols <= 16_000_000, "bev.resolution", f"a {cols}x{rows} px BEV is too large; use a coarser resolution")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the BEV image: rows run along -x (far at the top), cols along -y."""
        return (
            round((self.x_max - self.x_min) / self.resolution),
            round((self.y_max - self.y_min) / self.resolution),
        )

    def pixel_to_vehicle(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """BEV pixel centres (integer col, row) to Nx2 vehicle ground metres."""
        x = self.x_max - (np.asarray(rows, dtype=np.float64) + 0.5) * self.resolution
        y = self.y_max - (np.asarray(cols, dtype=np.float64) + 0.5) * self.resolution
        return np.column_stack([x, y])

    def vehicle_to_pixel(self, pts: np.ndarray) -> np.ndarray:
        """Nx2 vehicle ground metres to continuous BEV (col, row)."""
        col = (self.y_max - pts[:, 1]) / self.resolution - 0.5
        row = (self.x_max - pts[:, 0]) / self.resolution - 0.5
        return np.column_stack([col, row])


@dataclass
class BirdsEyeView:
    """Inverse perspective mapping of one camera onto a BEV grid; maps are built once."""

    camera: Camera
    spec: BevSpec
    _maps: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)
    valid: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rows, cols = self.spec.shape
        cc, rr = np.meshgrid(np.arange(cols), np.arange(rows))
        ground = self.spec.pixel_to_vehicle(cc.ravel(), rr.ravel())
        uv, front = self.camera.vehicle_to_pixel(ground)
        k = self.camera.intrinsics
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] <= k.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= k.height - 1)
        uv[~inside] = -10.0
        mx = uv[:, 0].reshape(rows, cols).astype(np.float32)
        my = uv[:, 1].reshape(rows, cols).astype(np.float32)
        self._maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.valid = inside.reshape(rows, cols)

    @property
    def homography(self) -> np.ndarray:
        """3x3 H mapping undistorted image pixels to BEV pixels (as MATLAB's birdsEyeView)."""
        s = self.spec
        bev_from_ground = np.array(
            [
                [0.0, -1.0 / s.resolution, s.y_max / s.resolution - 0.5],
                [-1.0 / s.resolution, 0.0, s.x_max / s.resolution - 0.5],
                [0, 0, 1.0],
            ]
        )
        h = bev_from_ground @ np.linalg.inv(self.camera.ground_homography())
        return h / h[2, 2]

    def warp(self, image: np.ndarray) -> np.ndarray:
        """Transform a camera image into the BEV image (pixels outside the view are 0)."""
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
