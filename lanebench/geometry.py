"""SE(2) helpers: poses (x, y, yaw) as arrays and 3x3 homogeneous matrices."""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def se2_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """3x3 homogeneous matrix of a pose (maps vehicle points to world)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def matrix_to_pose(m: np.ndarray) -> np.ndarray:
    """Inverse of se2_matrix: (x, y, yaw) of a 3x3 (or 4x4, projected to the plane) matrix."""
    if m.shape == (4, 4):
        return np.array([m[0, 3], m[1, 3], np.arctan2(m[1, 0], m[0, 0])])
    return np.array([m[0, 2], m[1, 2], np.arctan2(m[1, 0], m[0, 0])])


def rms_distance(points: np.ndarray) -> float:
    """RMS distance of (N, 2) points from the origin: a heading change moves them by this many metres per radian."""
    return float(np.sqrt(np.mean(np.sum(points**2, axis=1))))


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply pose (x, y, yaw) to Nx2 points."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = np.empty_like(pts, dtype=np.float64)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose a ∘ b: b expressed in a's frame, returned in a's parent frame."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap_angle(a[2] + b[2]))])


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose of b in a's frame: a^-1 ∘ b."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])
