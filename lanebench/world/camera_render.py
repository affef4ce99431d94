"""Onboard camera images: each pixel's ray hits the floor, a box or a wall of the room.

Two renderers give the same picture. `exact` casts every pixel's ray. `fast` (the default) warps the floor by one
homography per mip band (`floor_warp`) and casts only the rays that may not meet the floor first (walls, boxes
and a safety band around their outlines). Rays come from `Camera.pixel_rays` on the full pixel grid (so lens
distortion is honoured) and are cached per camera; a per-frame mount wobble rotates the cached rays instead of
recomputing them. The floor is sampled from the world's true ground texture with a mip level chosen per pixel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lanebench.camera import Camera, Mount
from lanebench.world.clutter import Box
from lanebench.world.photometric import Exposure, OnboardStyle, apply_optics_and_sensor
from lanebench.world.plane_warp import (
    pixel_from_world,
    plane_from_pixel,
    room_planes,
    surface_labels,
    texel_from_world,
    warp_floor,
)
from lanebench.world.scene import World

RENDERERS = ("fast", "exact")
_FLOOR, _WALL, _BOX = 0, 1, 2
_LIGHT = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])  # ceiling lights, mostly overhead


@dataclass(frozen=True, eq=False)
class RayGrid:
    """Per-pixel unit rays of a camera in the vehicle frame, the ground footprint used to pick mip levels, and the
    undistorted pixel coordinates the fast renderer's homographies act on."""

    camera: Camera
    rays: np.ndarray  # (H*W, 3) float32, vehicle frame, nominal mount
    footprint: np.ndarray  # (H, W) float32 metres of floor covered by one pixel (nominal mount)
    undistorted: np.ndarray | None  # (H, W, 2) float32 undistorted pixel coordinates (None: no distortion)
    raster_origin: np.ndarray  # undistorted (u, v) of pixel (0, 0) of the recast raster
    raster_shape: tuple[int, int]  # (rows, cols) of the recast raster covering all undistorted pixels


@lru_cache(maxsize=8)
def ray_grid(camera: Camera) -> RayGrid:
    """All pixel rays of `camera` (pixel centres at integer coordinates), computed once per camera."""
    k = camera.intrinsics
    uu, vv = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    rays = camera.pixel_rays(uv).astype(np.float32)
    ground, hit = camera.pixel_to_ground(uv)
    g = np.where(hit[:, None], ground, np.nan).reshape(k.height, k.width, 2)
    du = np.linalg.norm(np.gradient(g, axis=1), axis=2)
    dv = np.linalg.norm(np.gradient(g, axis=0), axis=2)
    fp = np.sqrt(np.nan_to_num(du, nan=1.0) * np.nan_to_num(dv, nan=1.0)).astype(np.float32)
    if not k.distorted:
        return RayGrid(camera, rays, fp, None, np.zeros(2), (k.height, k.width))
    n = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.K, np.array(k.distortion)).reshape(-1, 2)
    und = (n * [k.fx, k.fy] + [k.cx, k.cy]).reshape(k.height, k.width, 2).astype(np.float32)
    lo, hi = np.floor(und.reshape(-1, 2).min(axis=0)), np.ceil(und.reshape(-1, 2).max(axis=0))
    return RayGrid(camera, rays, fp, und, lo, (int(hi[1] - lo[1]) + 1, int(hi[0] - lo[0]) + 1))


def _mount_rotation_delta(nominal: Mount, actual: Mount) -> np.ndarray:
    """Rotation taking nominal-mount vehicle rays to the actual (wobbled) mount's rays."""
    return actual.rotation() @ nominal.rotation().T


@dataclass(frozen=True, eq=False)
class Hits:
    """Result of casting every pixel ray: what was hit (floor / wall / box), where, and shading data."""

    kind: np.ndarray  # (H*W,) int8
    xyz: np.ndarray  # (H*W, 3) float32 world hit points
    wall: np.ndarray  # (H*W,) int8 which wall (0 bottom, 1 right, 2 top, 3 left)
    box_shade: np.ndarray  # (H*W,) float32 shade factor of box faces
    box_index: np.ndarray  # (H*W,) int16 index of the box hit (-1 none)


def _polygon_distance(poly: np.ndarray, p: np.ndarray) -> float:
    """Distance from point p to the boundary of a closed polygon (p outside it)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


def _box_candidates(box: Box, o: np.ndarray, d: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Indices of rays that can reach the box: inside its horizontal sector and travelling far enough (reach)."""
    poly = box.footprint()
    rel = poly - o[:2]
    mid = np.arctan2(rel[:, 1].mean(), rel[:, 0].mean())
    off = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - mid)))
    a_right, a_left = mid + off.min(), mid + off.max()
    near = _polygon_distance(poly, o[:2])
    cand = np.flatnonzero(reach >= near)
    dc = d[cand]
    inside = (np.cos(a_right) * dc[:, 1] - np.sin(a_right) * dc[:, 0] >= 0) & (
        np.cos(a_left) * dc[:, 1] - np.sin(a_left) * dc[:, 0] <= 0
    )
    return cand[inside]


def _box_hits(
    box: Box, o: np.ndarray, d: np.ndarray, t_best: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab test of rays against one box: (indices of rays hitting it before t_best, their t, their face shade).

    reach = horizontal distance each ray travels before t_best (rays stopping short of the box are skipped).
    """
    cand = _box_candidates(box, o, d, reach)
    empty = (cand[:0], np.zeros(0, np.float32), np.zeros(0, np.float32))
    if len(cand) == 0:
        return empty
    dc = d[cand]
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    lo_o = np.array([c * (o[0] - box.x) + s * (o[1] - box.y), -s * (o[0] - box.x) + c * (o[1] - box.y), o[2]])
    dl = np.column_stack([c * dc[:, 0] + s * dc[:, 1], -s * dc[:, 0] + c * dc[:, 1], dc[:, 2]])
    lo = np.array([-box.length / 2, -box.width / 2, 0.0])
    hi = np.array([box.length / 2, box.width / 2, box.height])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - lo_o) / dl, (hi - lo_o) / dl
    tmins, tmaxs = np.minimum(t1, t2), np.maximum(t1, t2)
    face = np.argmax(tmins, axis=1)  # the slab entered last gives the face
    tmin = np.maximum(np.maximum(tmins[:, 0], tmins[:, 1]), tmins[:, 2])
    tmax = np.minimum(np.minimum(tmaxs[:, 0], tmaxs[:, 1]), tmaxs[:, 2])
    hit = (tmax >= tmin) & (tmin > 1e-4) & (tmin < t_best[cand])
    if not np.any(hit):
        return empty
    face, tmin, dl = face[hit], tmin[hit], dl[hit]
    n_local = np.zeros((len(face), 3))
    n_local[np.arange(len(face)), face] = np.where(face == 2, 1.0, -np.sign(dl[np.arange(len(face)), face]))
    n_world = np.column_stack([c * n_local[:, 0] - s * n_local[:, 1], s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]])
    z_hit = o[2] + tmin * dl[:, 2]
    shade = (0.5 + 0.5 * np.clip(n_world @ _LIGHT, 0, 1)) * (0.8 + 0.2 * np.clip(z_hit / 0.08, 0, 1))
    return cand[hit], tmin.astype(np.float32), shade.astype(np.float32)


def cast_rays(
    world: World,
    camera: Camera,
    pose: np.ndarray,
    mount: Mount | None = None,
    pixels: np.ndarray | None = None,
    boxes: Sequence[int] | None = None,
) -> Hits:
    """Cast the pixel rays of `camera` (optionally with the actual, wobbled mount) from the vehicle pose.

    pixels: flat pixel indices to cast (default all); each ray's result does not depend on which others are cast.
    boxes: indices of the boxes that can be in view (default all; the others are not tested).
    """
    grid = ray_grid(camera)
    rays = grid.rays if pixels is None else grid.rays[pixels]
    m = mount or camera.mount
    rot = _mount_rotation_delta(camera.mount, m) if mount is not None else np.eye(3)
    cy, sy = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ rot
    d = cv2.transform(rays.reshape(-1, 1, 3), rot).reshape(-1, 3)  # per ray, no BLAS threads (they stall under load)
    o = np.array([pose[0] + cy * m.x - sy * m.y, pose[1] + sy * m.x + cy * m.y, m.z])
    x0, x1, y0, y1 = world.room.bounds
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[:, 2] < -1e-9, np.float32(-o[2]) / d[:, 2], np.inf)
        # distances to the wall ahead along x and y (the camera is inside the room, so both are >= 0 or +inf)
        tx = np.where(d[:, 0] >= 0, np.float32(x1 - o[0]), np.float32(o[0] - x0)) / np.abs(d[:, 0])
        ty = np.where(d[:, 1] >= 0, np.float32(y1 - o[1]), np.float32(o[1] - y0)) / np.abs(d[:, 1])
    x_first = tx <= ty
    t_wall = np.where(x_first, tx, ty)
    wall = np.where(x_first, np.where(d[:, 0] > 0, 1, 3), np.where(d[:, 1] > 0, 2, 0)).astype(np.int8)
    floor_first = t_floor <= t_wall
    kind = np.where(floor_first, _FLOOR, _WALL).astype(np.int8)
    t = np.where(floor_first, t_floor, t_wall).astype(np.float32)
    box_shade = np.ones(len(t), np.float32)
    box_index = np.full(len(t), -1, np.int16)
    reach = t * np.hypot(d[:, 0], d[:, 1])
    for i in range(len(world.clutter.boxes)) if boxes is None else boxes:
        idx, tb, shade = _box_hits(world.clutter.boxes[i], o, d, t, reach)
        if len(idx):
            t[idx] = tb
            reach[idx] = tb * np.hypot(d[idx, 0], d[idx, 1])
            kind[idx] = _BOX
            box_shade[idx] = shade
            box_index[idx] = i
    xyz = o.astype(np.float32)[None, :] + d * t[:, None]
    return Hits(kind, xyz, wall, box_shade, box_index)


@lru_cache(maxsize=16)
def _mip_weights(camera: Camera, resolution: float, n_levels: int) -> np.ndarray:
    """(n_levels, H, W) float32 blend weight of each floor mip level per pixel, from the nominal footprint."""
    fp = ray_grid(camera).footprint
    lvl = np.clip(np.log2(np.maximum(fp / resolution, 1e-6)), 0, n_levels - 1)
    return np.stack([np.clip(1.0 - np.abs(lvl - k), 0, 1).astype(np.float32) for k in range(n_levels)])


@lru_cache(maxsize=16)
def _mip_bands(camera: Camera, resolution: float, n_levels: int) -> list[tuple[int, int, int, np.ndarray]]:
    """Per mip level: (level, first row, end row, (rows, W, 1) blend weights) of the image rows that use it."""
    bands = []
    for k, w in enumerate(_mip_weights(camera, resolution, n_levels)):
        rows = np.flatnonzero(w.max(axis=1) > 0)
        if len(rows):
            r0, r1 = int(rows[0]), int(rows[-1]) + 1
            bands.append((k, r0, r1, w[r0:r1, :, None]))
    return bands


def _remap_points(img: np.ndarray, u: np.ndarray, v: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples (N, C) float32 of img at points (u, v), in rows short enough for cv2.remap's 16-bit indices."""
    n, cols = len(u), 1024
    rows = max(1, -(-n // cols))
    mu, mv = np.zeros(rows * cols, np.float32), np.zeros(rows * cols, np.float32)
    mu[:n], mv[:n] = u, v
    out = cv2.remap(img, mu.reshape(rows, cols), mv.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(rows * cols, -1)[:n].astype(np.float32)


def _sample_floor(world: World, camera: Camera, xy: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Trilinear (mip-mapped) floor colour (N, 3) float32 at world points xy seen by the given flat pixels."""
    g = world.ground.grid
    u0 = ((xy[:, 0] - g.origin[0]) / g.resolution).astype(np.float32)  # level-0 texel units (edge-based)
    v0 = (g.height - (xy[:, 1] - g.origin[1]) / g.resolution).astype(np.float32)
    weights = _mip_weights(camera, g.resolution, len(world.ground.levels)).reshape(len(world.ground.levels), -1)
    out = np.zeros((len(xy), 3), np.float32)
    for k, level in enumerate(world.ground.levels):
        w = weights[k, pixels]
        used = np.flatnonzero(w > 0)
        if len(used):
            scale = np.float32(1.0 / 2**k)
            img = _remap_points(level, u0[used] * scale - 0.5, v0[used] * scale - 0.5, cv2.BORDER_REFLECT)
            out[used] += w[used, None] * img
    return out


def _sample_walls(world: World, hits: Hits) -> np.ndarray:
    """Wall texture colour (N, 3) float32 at wall hit points."""
    room = world.room
    p = room.perimeter_coordinate(hits.xyz[:, 0], hits.xyz[:, 1], hits.wall)
    mu = (p / room.resolution - 0.5).astype(np.float32)
    mv = (room.texture.shape[0] - hits.xyz[:, 2] / room.resolution - 0.5).astype(np.float32)
    return _remap_points(room.texture, mu, mv, cv2.BORDER_REPLICATE)


def shade_rays(world: World, camera: Camera, hits: Hits, pixels: np.ndarray) -> np.ndarray:
    """Radiance (N, 3) float32 of cast rays: floor texture, wall texture or shaded box colour."""
    out = np.zeros((len(pixels), 3), np.float32)
    floor = np.flatnonzero(hits.kind == _FLOOR)
    out[floor] = _sample_floor(world, camera, hits.xyz[floor, :2], pixels[floor])
    wall = np.flatnonzero(hits.kind == _WALL)
    if len(wall):
        out[wall] = _sample_walls(world, _select(hits, wall))
    box = np.flatnonzero(hits.kind == _BOX)
    if len(box):
        colours = np.array([b.bgr for b in world.clutter.boxes], np.float32)
        out[box] = colours[hits.box_index[box]] * hits.box_shade[box, None]
    return out


def _select(hits: Hits, idx: np.ndarray) -> Hits:
    """The hits of a subset of the rays."""
    return Hits(hits.kind[idx], hits.xyz[idx], hits.wall[idx], hits.box_shade[idx], hits.box_index[idx])


def sure_surfaces(world: World, camera: Camera, projection: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """((H, W) uint8 per image pixel: 1 + index of the room plane it surely sees (0 floor, 1..4 walls), 0 = ray cast;
    indices of the boxes that may be in view)."""
    grid = ray_grid(camera)
    planes = room_planes(world.room.bounds)
    labels, boxes = surface_labels(projection, planes, world.clutter.boxes, grid.raster_origin, grid.raster_shape)
    if grid.undistorted is None:
        return labels, boxes
    local = grid.undistorted - grid.raster_origin.astype(np.float32)
    labels = cv2.remap(labels, local[..., 0], local[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return labels, boxes


def _undistorted_points(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """(N, 1, 2) float32 undistorted pixel coordinates of flat pixel indices."""
    grid = ray_grid(camera)
    if grid.undistorted is not None:
        return grid.undistorted.reshape(-1, 1, 2)[pixels]
    w = camera.intrinsics.width
    return np.column_stack([pixels % w, pixels // w]).astype(np.float32).reshape(-1, 1, 2)


def _warp_walls(world: World, camera: Camera, projection: np.ndarray, labels: np.ndarray, img: np.ndarray) -> None:
    """Wall colour of the pixels labelled as surely seeing a wall, by each wall's homography (in place)."""
    room, walls = world.room, room_planes(world.room.bounds)[1:]
    starts = np.concatenate([[0.0], np.cumsum([p.hi[0] for p in walls])])  # perimeter coordinate of each wall's start
    r, top = room.resolution, room.texture.shape[0]
    flat = labels.ravel()
    for i, plane in enumerate(walls):
        pixels = np.flatnonzero(flat == i + 2)
        if len(pixels) == 0:
            continue
        texture_from_plane = np.array([[1.0 / r, 0.0, starts[i] / r - 0.5], [0.0, -1.0 / r, top - 0.5], [0.0, 0.0, 1.0]])
        m = texture_from_plane @ plane_from_pixel(projection, plane)
        uv = cv2.perspectiveTransform(_undistorted_points(camera, pixels), m).reshape(-1, 2)
        img.reshape(-1, 3)[pixels] = _remap_points(room.texture, uv[:, 0], uv[:, 1], cv2.BORDER_REPLICATE)


def render_scene(
    world: World, camera: Camera, pose: np.ndarray, mount: Mount | None = None, renderer: str = "fast"
) -> np.ndarray:
    """Noise-free radiance image (float32 BGR, 0..255) seen by `camera` at `pose` (with an optional actual mount)."""
    k = camera.intrinsics
    if renderer == "exact":
        img = np.zeros((k.height, k.width, 3), np.float32)
        pixels, boxes = np.arange(k.height * k.width), None
    elif renderer == "fast":
        g = world.ground.grid
        projection = pixel_from_world(camera if mount is None else Camera(k, mount), pose)
        labels, boxes = sure_surfaces(world, camera, projection)
        floor_rows = np.flatnonzero((labels == 1).any(axis=1))
        texel = texel_from_world(g) @ plane_from_pixel(projection, room_planes(world.room.bounds)[0])
        bands = _mip_bands(camera, g.resolution, len(world.ground.levels))
        first = int(floor_rows[0]) if len(floor_rows) else k.height
        img = warp_floor(world.ground.levels, bands, texel, ray_grid(camera).undistorted, k.width, first)
        _warp_walls(world, camera, projection, labels, img)
        pixels = np.flatnonzero(labels.ravel() == 0)
    else:
        raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
    hits = cast_rays(world, camera, pose, mount, pixels, boxes)
    img.reshape(-1, 3)[pixels] = shade_rays(world, camera, hits, pixels)
    return img


def render_frame(
    world: World,
    camera: Camera,
    pose: np.ndarray,
    *,
    mount: Mount | None = None,
    exposure: Exposure | None = None,
    style: OnboardStyle | None = None,
    rng: np.random.Generator | None = None,
    renderer: str = "fast",
) -> np.ndarray:
    """A camera frame (BGR uint8): scene radiance, then blur, vignetting, exposure and sensor noise (if rng given)."""
    scene = render_scene(world, camera, pose, mount, renderer)
    return apply_optics_and_sensor(scene, exposure or Exposure(), style or OnboardStyle(), rng)


def render_marking_labels(world: World, camera: Camera, pose: np.ndarray) -> np.ndarray:
    """True onboard labels (uint8 0 none / 1 solid / 2 dashed) per pixel at the nominal mount: visible taped floor only."""
    k = camera.intrinsics
    hits = cast_rays(world, camera, pose)
    g = world.ground.grid
    uv = g.world_to_pixel(hits.xyz[:, :2])
    iu, iv = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (hits.kind == _FLOOR) & (iu >= 0) & (iu < g.width) & (iv >= 0) & (iv < g.height)
    out = np.zeros(len(iu), np.uint8)
    out[inside] = world.ground.labels[iv[inside], iu[inside]]
    return out.reshape(k.height, k.width)


def render_marking_mask(world: World, camera: Camera, pose: np.ndarray) -> np.ndarray:
    """True onboard marking mask (uint8 0/255) at the nominal mount, without wobble or noise."""
    return np.where(render_marking_labels(world, camera, pose) > 0, 255, 0).astype(np.uint8)
