"""Fast onboard rendering of the room's planes (floor and walls): homography warps instead of per-pixel ray casts.

Each plane of the room maps to the (undistorted) image by one 3x3 homography per frame. A pixel surely sees a plane
when its ray meets that plane inside the plane's rectangle and misses every box; such pixels are warped, and all
others (boxes and a safety band of `RECAST_MARGIN_PX` around every outline) are left to the exact ray caster.
In a convex room no wall hides another, so the rectangles' images tile the view. Pixel coordinates here are
undistorted pixels (`Camera.ground_homography`); distorted cameras go through their per-camera undistortion grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lanebench.camera import Camera
from lanebench.world.clutter import Box
from lanebench.world.raster import Grid

RECAST_MARGIN_PX = 3.0  # undistorted pixels: covers polygon fill rounding (1 px) and nearest lookup of the grid (0.7 px)
_NEAR_Z = 1e-3  # metres: box parts closer to the image plane than this are clipped (they project outside any view)
_SHIFT = 4  # fixed-point bits of polygon vertices for cv2.fillConvexPoly


@dataclass(frozen=True, eq=False)
class Plane:
    """A rectangle of the room in its own coordinates (a, b): world point = embed @ (a, b, 1); bounds may be inf."""

    embed: np.ndarray  # (4, 3) (a, b, 1) -> homogeneous world (x, y, z, 1)
    lo: tuple[float, float]
    hi: tuple[float, float]


@lru_cache(maxsize=8)
def room_planes(bounds: tuple[float, float, float, float]) -> tuple[Plane, ...]:
    """The floor (a, b = world x, y) then the walls 0 bottom, 1 right, 2 top, 3 left (a = metres along the wall from
    its start corner, counter-clockwise as Room.perimeter_coordinate; b = height), walls unbounded upwards."""
    x0, x1, y0, y1 = bounds
    floor = Plane(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0], [0, 0, 1.0]]), (x0, y0), (x1, y1))
    walls = []
    for (cx, cy), (dx, dy), length in (
        ((x0, y0), (1.0, 0.0), x1 - x0),
        ((x1, y0), (0.0, 1.0), y1 - y0),
        ((x1, y1), (-1.0, 0.0), x1 - x0),
        ((x0, y1), (0.0, -1.0), y1 - y0),
    ):
        embed = np.array([[dx, 0.0, cx], [dy, 0.0, cy], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        walls.append(Plane(embed, (0.0, 0.0), (length, np.inf)))
    return (floor, *walls)


def texel_from_world(grid: Grid) -> np.ndarray:
    """3x3 map of world (x, y, 1) to edge-based level-0 texel units (u0, v0, 1) of grid (texel centres at +0.5)."""
    r = grid.resolution
    return np.array([[1.0 / r, 0.0, -grid.origin[0] / r], [0.0, -1.0 / r, grid.height + grid.origin[1] / r], [0.0, 0.0, 1.0]])


def level_from_edge(level: int) -> np.ndarray:
    """3x3 map of edge-based level-0 texel units to cv2 sampling coordinates of mip level `level` (u0 / 2^k - 0.5)."""
    s = 1.0 / 2**level
    return np.array([[s, 0.0, -0.5], [0.0, s, -0.5], [0.0, 0.0, 1.0]])


def pixel_from_world(camera: Camera, pose: np.ndarray) -> np.ndarray:
    """3x4 projection of homogeneous world points to undistorted pixels for the vehicle at pose (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    vehicle_from_world = np.array(
        [[c, s, 0.0, -c * pose[0] - s * pose[1]], [-s, c, 0.0, s * pose[0] - c * pose[1]], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    )
    cam = np.column_stack([camera.R_cam_from_vehicle, camera.t_cam_from_vehicle])
    return camera.intrinsics.K @ cam @ vehicle_from_world


def plane_from_pixel(projection: np.ndarray, plane: Plane) -> np.ndarray:
    """3x3 homography of undistorted pixels to the plane's homogeneous (a, b, w); w > 0 for points in front."""
    return np.linalg.inv(projection @ plane.embed)


def warp_floor(
    levels: Sequence[np.ndarray],
    bands: Sequence[tuple[int, int, int, np.ndarray]],
    texel_from_pixel: np.ndarray,
    undistorted: np.ndarray | None,
    width: int,
    first_row: int = 0,
) -> np.ndarray:
    """Trilinear floor colour of every pixel, float32 (H, W, 3): per mip band one warp, blended by the band weights.

    texel_from_pixel maps undistorted pixels to edge-based level-0 texels; undistorted is the (H, W, 2) grid of
    undistorted pixel coordinates for a distorted camera (None: pixels are undistorted already). Rows above
    first_row are left 0 (they see no floor).
    """
    height = max(r1 for _, _, r1, _ in bands)
    out = np.zeros((height, width, 3), np.float32)
    edge = None
    if undistorted is not None:
        edge = cv2.perspectiveTransform(undistorted.reshape(-1, 1, 2), texel_from_pixel).reshape(height, width, 2)
    for k, band_r0, r1, band_w in bands:
        r0 = max(band_r0, first_row)
        if r0 >= r1:
            continue
        w = band_w[r0 - band_r0 :]
        if edge is None:
            m = level_from_edge(k) @ texel_from_pixel @ np.array([[1.0, 0.0, 0.0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
            img = cv2.warpPerspective(
                levels[k], m, (width, r1 - r0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT
            )
        else:
            scale = np.float32(1.0 / 2**k)
            img = cv2.remap(
                levels[k], edge[r0:r1, :, 0] * scale - 0.5, edge[r0:r1, :, 1] * scale - 0.5, cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REFLECT,
            )  # fmt: skip
        out[r0:r1] += w * img
    return out


def clip_convex(polygon: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (N, 2) where every line (a, b, c) has a u + b v + c >= 0."""
    poly = polygon
    for a, b, c in lines:
        if len(poly) == 0:
            break
        f = poly @ np.array([a, b]) + c
        nxt, fn = np.roll(poly, -1, axis=0), np.roll(f, -1)
        keep = []
        for p, q, fp, fq in zip(poly, nxt, f, fn, strict=True):
            if fp >= 0:
                keep.append(p)
            if (fp >= 0) != (fq >= 0):
                keep.append(p + (q - p) * (fp / (fp - fq)))
        poly = np.array(keep).reshape(-1, 2)
    return poly


def plane_lines(from_pixel: np.ndarray, plane: Plane, margin: float) -> np.ndarray:
    """(n, 3) lines bounding the pixels whose rays meet the plane inside its rectangle, shrunk by margin pixels.

    With (a, b, w) = from_pixel @ (u, v, 1): in front w > 0, and lo <= a / w <= hi, lo <= b / w <= hi.
    """
    pa, pb, pw = from_pixel
    lines = [pw]
    for row, lo, hi in ((pa, plane.lo[0], plane.hi[0]), (pb, plane.lo[1], plane.hi[1])):
        if np.isfinite(lo):
            lines.append(row - lo * pw)
        if np.isfinite(hi):
            lines.append(hi * pw - row)
    out = np.array(lines)
    out = out / np.maximum(np.linalg.norm(out[:, :2], axis=1, keepdims=True), 1e-12)
    out[:, 2] -= margin
    return out


def _box_corners(box: Box) -> np.ndarray:
    """(8, 3) world corners of a box: the footprint at z = 0, then at z = height."""
    foot = box.footprint()
    return np.vstack([np.column_stack([foot, np.zeros(4)]), np.column_stack([foot, np.full(4, box.height)])])


_BOX_EDGES = [(i, (i + 1) % 4) for i in range(4)] + [(i + 4, (i + 1) % 4 + 4) for i in range(4)] + [(i, i + 4) for i in range(4)]


def box_outline(box: Box, projection: np.ndarray) -> np.ndarray | None:
    """Undistorted pixel points whose convex hull holds the box's whole image (None: the box is behind the camera).

    The box is clipped to the half space in front of the image plane: corners in front plus the edge crossings.
    """
    pc = np.column_stack([_box_corners(box), np.ones(8)]) @ projection.T  # (u z, v z, z) per corner
    z = pc[:, 2]
    pts = [pc[z >= _NEAR_Z]]
    for i, j in _BOX_EDGES:
        if (z[i] >= _NEAR_Z) != (z[j] >= _NEAR_Z):
            t = (_NEAR_Z - z[i]) / (z[j] - z[i])
            pts.append((pc[i] + t * (pc[j] - pc[i]))[None])
    front = np.vstack(pts)
    if len(front) < 3:
        return None
    return front[:, :2] / front[:, 2:]


def _rect(origin: np.ndarray, shape: tuple[int, int], pad: float) -> tuple[np.ndarray, np.ndarray]:
    """(corners (4, 2), lines (4, 3)) of the raster rectangle (pixel centres origin .. origin + shape - 1) grown by pad."""
    (u0, v0), (h, w) = origin, shape
    ua, ub, va, vb = u0 - pad, u0 + w - 1 + pad, v0 - pad, v0 + h - 1 + pad
    corners = np.array([[ua, va], [ub, va], [ub, vb], [ua, vb]])
    return corners, np.array([[1.0, 0.0, -ua], [-1.0, 0.0, ub], [0.0, 1.0, -va], [0.0, -1.0, vb]])


def _fill(raster: np.ndarray, polygon: np.ndarray, origin: np.ndarray, value: int) -> None:
    """Fill a convex polygon of undistorted pixel points into raster (whose pixel (0, 0) is at origin), in place."""
    if len(polygon) >= 3:
        pts = np.round((polygon - origin) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillConvexPoly(raster, pts, value, lineType=cv2.LINE_8, shift=_SHIFT)


def surface_labels(
    projection: np.ndarray, planes: Sequence[Plane], boxes: Sequence[Box], origin: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, list[int]]:
    """(uint8 raster over undistorted pixels (pixel (0, 0) at origin): 1 + i where the ray surely meets planes[i]
    first, 0 where it needs the ray cast (near an outline, or a box may be in the way); indices of the boxes in view)."""
    corners, rect = _rect(origin, shape, 2.0 * RECAST_MARGIN_PX)
    labels = np.zeros(shape, np.uint8)
    for i, plane in enumerate(planes):
        lines = plane_lines(plane_from_pixel(projection, plane), plane, RECAST_MARGIN_PX)
        _fill(labels, clip_convex(corners, lines), origin, i + 1)
    blocked = np.zeros(shape, np.uint8)
    in_view = []
    for i, box in enumerate(boxes):
        outline = box_outline(box, projection)
        if outline is None:
            continue
        hull = clip_convex(cv2.convexHull(outline.astype(np.float32)).reshape(-1, 2).astype(np.float64), rect)
        if len(hull) >= 3:
            _fill(blocked, hull, origin, 1)
            in_view.append(i)
    if in_view:
        r = int(np.ceil(RECAST_MARGIN_PX))
        labels[cv2.dilate(blocked, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0] = 0
    return labels, in_view
