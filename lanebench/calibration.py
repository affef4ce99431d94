"""Camera intrinsics from chessboard photos (OpenCV), behind `lanebench-calibrate`.

Corners are found on every photo, refined to sub-pixel accuracy in a window that stays inside
one square (derived from the detected corner spacing), then cv2.calibrateCamera fits the
pinhole + plumb_bob model; the RMS reprojection error says how well it fits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lanebench.camera import Intrinsics
from lanebench.errors import LanebenchError, RecordingError

MIN_BOARDS = 3  # fewer views cannot separate focal length, principal point and distortion


@dataclass
class Calibration:
    """Fitted intrinsics, the RMS reprojection error (px) and what happened to each photo."""

    intrinsics: Intrinsics
    rms_px: float
    used: list[Path]
    per_image_rms_px: list[float]
    no_board: list[Path] = field(default_factory=list)
    other_size: list[Path] = field(default_factory=list)

    def report(self) -> str:
        """Multi-line summary for the command line."""
        k = self.intrinsics
        lines = [
            f"calibrated {k.width}x{k.height} from {len(self.used)} chessboard photos: "
            f"reprojection RMS {self.rms_px:.3f} px (worst photo {max(self.per_image_rms_px):.3f} px)",
            f"fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f}  distortion {[round(d, 5) for d in k.distortion]}",
        ]
        if self.no_board:
            lines.append(f"no chessboard found in {len(self.no_board)}: {', '.join(p.name for p in self.no_board)}")
        if self.other_size:
            lines.append(f"skipped {len(self.other_size)} of another size: {', '.join(p.name for p in self.other_size)}")
        return "\n".join(lines)


def parse_pattern(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6): inner corners per row and per column."""
    cols, sep, rows = text.lower().partition("x")
    if not sep or not cols.strip().isdigit() or not rows.strip().isdigit() or min(int(cols), int(rows)) < 2:
        raise LanebenchError(f"--pattern {text!r}: expected inner corners as COLSxROWS, e.g. 9x6")
    return int(cols), int(rows)


def board_points(pattern: tuple[int, int], square: float) -> np.ndarray:
    """Nx3 corner positions of the board in its own plane (metres), in OpenCV's detection order."""
    cols, rows = pattern
    pts = np.zeros((cols * rows, 3), np.float32)
    pts[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return pts


def find_corners(grey: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel chessboard corners (Nx1x2 float32), or None when the board is not found whole."""
    ok, corners = cv2.findChessboardCorners(grey, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    grid = corners.reshape(pattern[1], pattern[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=2).min(), np.linalg.norm(np.diff(grid, axis=0), axis=2).min())
    half = int(np.clip(spacing / 2 - 1, 2, 11))  # the search window must not reach the neighbouring corners
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    return cv2.cornerSubPix(grey, corners, (half, half), (-1, -1), criteria).reshape(-1, 1, 2)


def calibrate(paths: list[Path], pattern: tuple[int, int], square: float) -> Calibration:
    """Calibrate from chessboard photos; photos of another size than most are skipped and reported."""
    if square <= 0:
        raise LanebenchError(f"--square {square}: the square size must be > 0 (metres)")
    if not paths:
        raise LanebenchError("no chessboard photos given")
    greys: dict[Path, np.ndarray] = {}
    for p in paths:
        grey = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p.is_file() else None
        if grey is None:
            raise RecordingError(p, "missing or not an image")
        greys[p] = grey
    sizes = [g.shape for g in greys.values()]
    size = max(set(sizes), key=sizes.count)
    other = [p for p, g in greys.items() if g.shape != size]
    obj, img, used, missing = [], [], [], []
    target = board_points(pattern, square)
    for p, g in greys.items():
        if g.shape != size:
            continue
        corners = find_corners(g, pattern)
        if corners is None:
            missing.append(p)
            continue
        obj.append(target)
        img.append(corners)
        used.append(p)
    if len(used) < MIN_BOARDS:
        where = paths[0].parent
        raise LanebenchError(
            f"{where}: a {pattern[0]}x{pattern[1]} chessboard was found whole in {len(used)} of {len(paths)} photos "
            f"(need {MIN_BOARDS}): check --pattern (inner corners, COLSxROWS) and that the whole board is in view"
        )
    h, w = size
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None)
    per_image = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, k, dist)
        per_image.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    intr = Intrinsics(w, h, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), tuple(float(d) for d in dist.ravel()))
    return Calibration(intr, float(rms), used, per_image, missing, other)
