"""Re-projection of onboard ground points under a different camera pitch and roll.

The BEV is built once with camera.yaml's mount. When the camera pitches or rolls on the car, every
marking pixel's true ground point differs from the BEV's: the pixel is the same, the ray is not. A
ground point g (BEV, nominal mount) goes back to its pixel through the nominal ground homography and
down again through the homography of the offset mount; both are 3x3, so re-projecting the few
thousand marking points costs two small matrix products, never a re-warp of the image. Distortion
cancels: both homographies act on undistorted pixels of the same lens.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from lanebench.camera import _BODY_TO_OPTICAL, Camera
from lanebench.recent import Recent

_FD_RAD = 1e-4  # finite-difference step of the Jacobian (radians)
RECENT_OFFSETS = 8  # homographies kept (a few registrations' worth of re-evaluated states)


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), radians (Mount.rotation's convention)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class MountModel:
    """Maps nominal-mount ground points to the ground points of a mount offset by (pitch, roll) radians."""

    camera: Camera
    scale: float = 1.0  # the extractor's vehicle-frame scale (points arrive multiplied by it)

    @cached_property
    def _nominal(self) -> np.ndarray:
        return self.camera.ground_homography()

    @cached_property
    def _recent(self) -> Recent[tuple[float, float], np.ndarray]:
        """`_scaled` of the last few offsets: a registration evaluates its final state several times over (the
        cost, the weakest direction's curvature, the directions the frame pins)."""
        return Recent(RECENT_OFFSETS)

    def homography(self, offset: np.ndarray) -> np.ndarray:
        """3x3 H taking nominal ground (x, y, 1) to the offset mount's ground (x, y, w)."""
        m = self.camera.mount
        yaw, pitch, roll = np.radians([m.yaw_deg, m.pitch_deg, m.roll_deg])
        r = _BODY_TO_OPTICAL @ _rotation(yaw, pitch + float(offset[0]), roll + float(offset[1])).T
        t = -r @ np.array([m.x, m.y, m.z])
        moved = self.camera.intrinsics.K @ np.column_stack([r[:, 0], r[:, 1], t])
        return np.linalg.solve(moved, self._nominal)

    def _scaled(self, offset: np.ndarray) -> np.ndarray:
        """S H S^-1: `homography` for points in and out carrying the extractor's scale (kept, `_recent`)."""
        key = (float(offset[0]), float(offset[1]))
        h = self._recent.find(lambda k: k == key)
        if h is None:
            sc = np.array([self.scale, self.scale, 1.0])
            h = self._recent.keep(key, self.homography(offset) * sc[:, None] / sc[None, :])
        return h

    def apply(self, pts: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Nx2 points (vehicle metres, scaled) re-projected with the mount offset by (pitch, roll) radians."""
        if len(pts) == 0 or not np.any(offset):
            return np.asarray(pts, dtype=np.float64)
        h = self._scaled(offset)
        hom = np.asarray(pts, dtype=np.float64) @ h[:, :2].T + h[:, 2]
        return hom[:, :2] / hom[:, 2:3]

    def jacobian(self, pts: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(points at `offset`, (N, 2, 2) derivative of each point by (pitch, roll) radians)."""
        base = self.apply(pts, offset)
        jac = np.empty((len(pts), 2, 2))
        for k in range(2):
            step = np.array(offset, dtype=np.float64)
            step[k] += _FD_RAD
            jac[:, :, k] = (self.apply(pts, step) - base) / _FD_RAD
        return base, jac
