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
    _recent: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        k = int(4 * self.texture_px) | 1
        inner = cv2.erode(self.roi.astype(np.float32), np.ones((k, k), np.uint8))
        self._weight = cv2.GaussianBlur(inner, (0, 0), self.texture_px)  # soft edges leave no static pattern
        self._window = cv2.createHanningWindow(self.roi.shape[::-1], cv2.CV_32F)

    def _texture(self, bev_bgr: np.ndarray) -> np.ndarray:
        """The high-passed, masked grey of a BEV; the last two are kept (each frame's is the next one's previous)."""
        for image, texture in self._recent:
            if image is bev_bgr:
                return texture
        g = cv2.cvtColor(bev_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
        texture = (g - cv2.GaussianBlur(g, (0, 0), self.texture_px)) * self._weight
        self._recent = [*self._recent[-1:], (bev_bgr, texture)]
        return texture

    @property
    def reach(self) -> float:
        """Distance from the vehicle origin to the BEV's farthest corner (metres)."""
        return float(np.hypot(self.spec.x_max, max(abs(self.spec.y_min), abs(self.spec.y_max))))

    @property
    def step_covariance(self) -> np.ndarray:
        """(3, 3) covariance of a searched step: two BEV pixels in translation (measured: ~0.7 px on the built-in
        floors), and the heading change that moves the farthest ground by as much."""
        sigma = 2.0 * self.spec.resolution
        return np.diag([sigma**2, sigma**2, (sigma / self.reach) ** 2])

    @property
    def max_turn(self) -> float:
        """The largest heading change two views can share ground over (radians): half the BEV's width seen from
        the vehicle origin at its far edge. A turn beyond it leaves no common texture to correlate."""
        return float(np.arctan2(0.5 * (self.spec.y_max - self.spec.y_min), self.spec.x_max))

    def step(self, previous_bev: np.ndarray, bev: np.ndarray, dyaw: float, radius: float = 0.0) -> tuple[np.ndarray, float]:
        """((dx, dy, dyaw) of the vehicle in the previous frame, correlation peak 0..1). With `radius` > 0 the
        heading change is searched too, within `radius` (at most `max_turn`) of `dyaw`: the texture's correlation
        peaks sharply at the true rotation (0.86 against 0.4 half a degree away), where a single arc leaves the
        lines' heading change free (a constant-velocity start in a trefoil bend took 2 degrees a frame wrong)."""
        previous = self._texture(previous_bev)
        texture = self._texture(bev)
        if radius <= 0.0:
            return self._correlate(previous, texture, dyaw)
        # candidates two BEV pixels apart at the view's far corner (the peak is about four wide), then a parabola
        delta = 2.0 * self.spec.resolution / self.reach
        k = max(1, int(np.ceil(min(radius, self.max_turn) / delta)))
        candidates = dyaw + delta * np.arange(-k, k + 1)
        results = [self._correlate(previous, texture, float(a)) for a in candidates]
        peaks = np.array([p for _, p in results])
        j = int(np.argmax(peaks))
        if 0 < j < len(peaks) - 1:
            den = peaks[j - 1] - 2.0 * peaks[j] + peaks[j + 1]
            if den < 0.0:
                best = float(candidates[j] + 0.5 * delta * (peaks[j - 1] - peaks[j + 1]) / den)
                return self._correlate(previous, texture, best)
        return results[j]

    def _correlate(self, previous: np.ndarray, texture: np.ndarray, dyaw: float) -> tuple[np.ndarray, float]:
        """The step at heading change `dyaw` between two textures (`_texture`), and its correlation peak."""
        centre = self.spec.vehicle_to_pixel(np.zeros((1, 2)))[0]  # the vehicle origin, in BEV (col, row)
        # the ground seen now is the old ground moved by the inverse step: rotate the heading change back out
        rot = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(np.degrees(dyaw)), 1.0)
        now = cv2.warpAffine(texture, rot, texture.shape[1::-1], flags=cv2.INTER_LINEAR)
        (sc, sr), peak = cv2.phaseCorrelate(previous, now, self._window)
        res = self.spec.resolution
        return np.array([sr * res, sc * res, dyaw]), float(peak)
