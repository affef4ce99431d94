"""Ground motion between two consecutive BEV images, from the floor's own texture.

Lane markings repeat (dashes every period), so a lane cloud alone cannot tell a car that moved 5 cm
from one that moved a dash period more. The floor texture does not repeat: phase correlation of the
high-passed, softly masked BEVs gives the translation once the heading change (which the lane lines
do give) has been rotated out. At constant velocity it measures the twist before any motion is known,
and again after each frame whose markings left some direction of the pose to the prior (a single arc).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from lanebench.camera import BevSpec
from lanebench.recent import Recent

VIEWS_KEPT = 32  # earlier frames' BEVs a tracker keeps for the texture step (`BevMotion.baseline` picks one)


@dataclass
class BevMotion:
    """Measures the vehicle's planar step between two BEV images of the same camera."""

    spec: BevSpec
    roi: np.ndarray  # bool, the BEV ground the extractor uses
    texture_px: float = 4.0  # high-pass scale (BEV pixels): keeps texture, drops shading
    _weight: np.ndarray = field(init=False, repr=False)
    _window: np.ndarray = field(init=False, repr=False)
    _coarse_window: np.ndarray = field(init=False, repr=False)
    _recent: Recent[np.ndarray, tuple[np.ndarray, np.ndarray]] = field(default_factory=lambda: Recent(2), init=False, repr=False)

    def __post_init__(self) -> None:
        k = int(4 * self.texture_px) | 1
        inner = cv2.erode(self.roi.astype(np.float32), np.ones((k, k), np.uint8))
        self._weight = cv2.GaussianBlur(inner, (0, 0), self.texture_px)  # soft edges leave no static pattern
        self._window = cv2.createHanningWindow(self.roi.shape[::-1], cv2.CV_32F)
        self._coarse_window = cv2.createHanningWindow(_half(self._weight).shape[::-1], cv2.CV_32F)

    def _texture(self, bev_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The high-passed, masked grey of a BEV, and the same at half resolution (for the heading search); the last
        two are kept (each frame's is the next one's previous)."""
        textures = self._recent.find(lambda image: image is bev_bgr)
        if textures is not None:
            return textures
        g = cv2.cvtColor(bev_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
        texture = (g - cv2.GaussianBlur(g, (0, 0), self.texture_px)) * self._weight
        return self._recent.keep(bev_bgr, (texture, _half(texture)))

    @property
    def reach(self) -> float:
        """Distance from the vehicle origin to the BEV's farthest corner (metres)."""
        return float(np.hypot(self.spec.x_max, max(abs(self.spec.y_min), abs(self.spec.y_max))))

    @cached_property
    def step_covariance(self) -> np.ndarray:
        """(3, 3) covariance of a searched step: two BEV pixels for the view's centre (measured: ~0.7 px on the
        built-in floors), and the search's candidate spacing in heading (measured: 1.0-1.2 of it), about that centre:
        a narrow view ahead tells a turn from a sideways shift of its centre poorly (errors of dy and dyaw correlate
        -0.99 on the rectangle at 10 fps: a turn about a point 0.75 m ahead). Computed once: the view's centre is
        a weighted mean over the whole BEV (2.6 ms)."""
        sigma = 2.0 * self.spec.resolution
        rows, cols = np.nonzero(self._weight > 0)
        w = self._weight[rows, cols]
        cx, cy = (self.spec.pixel_to_vehicle(cols, rows) * w[:, None]).sum(axis=0) / w.sum()
        jac = np.array([[1.0, 0.0, cy], [0.0, 1.0, -cx], [0.0, 0.0, 1.0]])  # (centre shift, turn) -> origin step
        return jac @ np.diag([sigma**2, sigma**2, self.heading_spacing**2]) @ jac.T

    @property
    def heading_spacing(self) -> float:
        """Heading between the full-resolution search's candidates (radians): two BEV pixels at the view's far corner."""
        return 2.0 * self.spec.resolution / self.reach

    def baseline(self, speed: float, turn_rate: float) -> float:
        """Seconds of driving the texture step is measured over at this speed (m/s) and turn rate (rad/s): as long as
        the floor moves at most two of the texture's scale (`texture_px`) and turns at most half of `max_turn`.
        Over a longer interval a wobbling camera's pitch changes more between the two views, which scales one
        against the other (the step's error grows with it: rectangle, 0.7 degree wobble, 30 fps: 1.0, 1.9, 3.4 and
        5.4 mm over 1, 2, 4 and 8 frames; 0.2 mm at any interval without wobble); over a shorter one the same error
        is a larger error of the speed."""
        reach = 2.0 * self.texture_px * self.spec.resolution
        return float(min(reach / speed if speed > 0 else np.inf, 0.5 * self.max_turn / turn_rate if turn_rate > 0 else np.inf))

    @property
    def max_turn(self) -> float:
        """The largest heading change two views can share ground over (radians): half the BEV's width seen from
        the vehicle origin at its far edge. A turn beyond it leaves no common texture to correlate."""
        return float(np.arctan2(0.5 * (self.spec.y_max - self.spec.y_min), self.spec.x_max))

    def step(self, previous_bev: np.ndarray, bev: np.ndarray, dyaw: float, radius: float = 0.0) -> tuple[np.ndarray, float]:
        """((dx, dy, dyaw) of the vehicle in the previous frame, correlation peak 0..1). With `radius` > 0 the
        heading change is searched too, within `radius` (at most `max_turn`) of `dyaw`, where a single arc leaves the
        lines' heading change free (a constant-velocity start in a trefoil bend took 2 degrees a frame wrong). Measured
        from the true poses: 0.34 degrees std per step on the trefoil at 30 fps, 0.42 on the rectangle at 10 fps."""
        (previous, previous_half), (texture, texture_half) = self._texture(previous_bev), self._texture(bev)
        if radius <= 0.0:
            return self._correlate(previous, texture, dyaw)
        # the peak over the heading is a plateau about three degrees wide (a turn trades against a sideways shift of
        # the view's centre): a least-squares parabola through five candidates about the best, first at half
        # resolution over the whole radius (candidates two of its pixels apart at the view's far corner), then at
        # full resolution about that (two pixels apart); a fine floor texture fades at half resolution, so the
        # second stage is needed
        coarse = 2.0 * self.heading_spacing
        k = max(2, int(np.ceil(min(radius, self.max_turn) / coarse)))
        best = self._peak_heading(previous_half, texture_half, dyaw + coarse * np.arange(-k, k + 1), 2)
        best = self._peak_heading(previous, texture, best + self.heading_spacing * np.arange(-2, 3), 1)
        return self._correlate(previous, texture, best)

    def _peak_heading(self, previous: np.ndarray, texture: np.ndarray, candidates: np.ndarray, shrink: int) -> float:
        """The heading of the correlation's peak over `candidates` (evenly spaced; `shrink` as in `_correlate`)."""
        peaks = np.array([self._correlate(previous, texture, float(a), shrink)[1] for a in candidates])
        j = int(np.clip(np.argmax(peaks), 2, len(peaks) - 3))
        return _vertex(candidates[j - 2 : j + 3], peaks[j - 2 : j + 3])

    def _correlate(self, previous: np.ndarray, texture: np.ndarray, dyaw: float, shrink: int = 1) -> tuple[np.ndarray, float]:
        """The step at heading change `dyaw` between two textures (`_texture`; `shrink` 2: the half-resolution
        ones), and its correlation peak."""
        centre = (self.spec.vehicle_to_pixel(np.zeros((1, 2)))[0] + 0.5) / shrink - 0.5  # vehicle origin (col, row)
        # the ground seen now is the old ground moved by the inverse step: rotate the heading change back out
        rot = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(np.degrees(dyaw)), 1.0)
        now = cv2.warpAffine(texture, rot, texture.shape[1::-1], flags=cv2.INTER_LINEAR)
        (sc, sr), peak = cv2.phaseCorrelate(previous, now, self._window if shrink == 1 else self._coarse_window)
        res = self.spec.resolution * shrink
        return np.array([sr * res, sc * res, dyaw]), float(peak)


def _half(image: np.ndarray) -> np.ndarray:
    """`image` at half resolution (the mean of each 2 x 2 block), cropped to even sides: OpenCV's phase correlation
    reports half a pixel of shift between two equal images of odd height."""
    h, w = image.shape[0] // 4 * 4, image.shape[1] // 4 * 4
    return cv2.resize(image[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)


def _vertex(headings: np.ndarray, peaks: np.ndarray) -> float:
    """Heading of the vertex of the least-squares parabola through the peaks (the best candidate's when it does not
    bend down), kept within the candidates."""
    a, b, _ = np.polyfit(headings - headings.mean(), peaks, 2)
    if a >= 0.0:
        return float(headings[np.argmax(peaks)])
    return float(np.clip(headings.mean() - 0.5 * b / a, headings.min(), headings.max()))
