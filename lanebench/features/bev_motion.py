"""Ground motion between two consecutive BEV images, from the floor's own texture.

Lane markings repeat (dashes every period), so a lane cloud alone cannot tell a car that moved 5 cm
from one that moved a dash period more. The floor texture does not repeat: phase correlation of the
high-passed, softly masked BEVs gives the translation once the heading change (which the lane lines
do give) has been rotated out. Used to seed constant-velocity prediction before any motion is known.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from lanebench.camera import BevSpec


@dataclass
class BevMotion:
    """Measures the vehicle's planar step between two BEV images of the same camera."""

    spec: BevSpec
    roi: np.ndarray  # bool, the BEV ground the extractor uses
    texture_px: float = 4.0  # high-pass scale (BEV pixels): keeps texture, drops shading
    _weight: np.ndarray = field(init=False, repr=False)
    _window: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k = int(4 * self.texture_px) | 1
        inner = cv2.erode(self.roi.astype(np.float32), np.ones((k, k), np.uint8))
        self._weight = cv2.GaussianBlur(inner, (0, 0), self.texture_px)  # soft edges leave no static pattern
        self._window = cv2.createHanningWindow(self.roi.shape[::-1], cv2.CV_32F)

    def _texture(self, bev_bgr: np.ndarray) -> np.ndarray:
        g = cv2.cvtColor(bev_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
        return (g - cv2.GaussianBlur(g, (0, 0), self.texture_px)) * self._weight

    def step(self, previous_bev: np.ndarray, bev: np.ndarray, dyaw: float) -> tuple[np.ndarray, float]:
        """((dx, dy, dyaw) of the vehicle in the previous frame, correlation peak 0..1)."""
        centre = self.spec.vehicle_to_pixel(np.zeros((1, 2)))[0]  # the vehicle origin, in BEV (col, row)
        # the ground seen now is the old ground moved by the inverse step: rotate the heading change back out
        rot = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(np.degrees(dyaw)), 1.0)
        now = cv2.warpAffine(self._texture(bev), rot, bev.shape[1::-1], flags=cv2.INTER_LINEAR)
        (sc, sr), peak = cv2.phaseCorrelate(self._texture(previous_bev), now, self._window)
        res = self.spec.resolution
        return np.array([sr * res, sc * res, dyaw]), float(peak)
