"""Onboard camera images by ray casting: each pixel's ray hits the floor, a box or a wall of the room.

Rays come from `Camera.pixel_rays` on the full pixel grid (so lens distortion is honoured) and are
cached per camera; a per-frame mount wobble rotates the cached rays instead of recomputing them.
The floor is sampled from the world's true ground texture with a mip level chosen per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lanebench.camera import Camera, Mount
from lanebench.world.clutter import Box
from lanebench.world.photometric import Exposure, OnboardStyle, apply_optics_and_sensor
from lanebench.world.scene import World

_FLOOR, _WALL, _BOX = 0, 1, 2
_LIGHT = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])  # ceiling lights, mostly overhead


@dataclass(frozen=True, eq=False)
class RayGrid:
    """Per-pixel unit rays of a camera in the vehicle frame, plus the ground footprint used to pick mip levels."""

    camera: Camera
    rays: np.ndarray  # (H*W, 3) float32, vehicle frame, nominal mount
    footprint: np.ndarray  # (H, W) float32 metres of floor covered by one pixel (nominal mount)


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
    return RayGrid(camera, rays, fp)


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


def cast_rays(world: World, camera: Camera, pose: np.ndarray, mount: Mount | None = None) -> Hits:
    """Cast all pixel rays of `camera` (optionally with the actual, wobbled mount) from the vehicle pose."""
    grid = ray_grid(camera)
    m = mount or camera.mount
    rot = _mount_rotation_delta(camera.mount, m) if mount is not None else np.eye(3)
    cy, sy = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ rot
    d = grid.rays @ rot.T.astype(np.float32)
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
    for i, b in enumerate(world.clutter.boxes):
        idx, tb, shade = _box_hits(b, o, d, t, reach)
        if len(idx):
            t[idx] = tb
            reach[idx] = tb * np.hypot(d[idx, 0], d[idx, 1])
            kind[idx] = _BOX
            box_shade[idx] = shade
            box_index[idx] = i
    xyz = o.astype(np.float32)[None, :] + d * t[:, None]
    return Hits(kind, xyz, wall, box_shade, box_index)


@lru_cache(maxsize=16)
def _mip_bands(camera: Camera, resolution: float, n_levels: int) -> list[tuple[int, int, int, np.ndarray]]:
    """Per mip level: (level, first row, end row, (rows, W, 1) blend weights) of the image rows that use it."""
    fp = ray_grid(camera).footprint
    lvl = np.clip(np.log2(np.maximum(fp / resolution, 1e-6)), 0, n_levels - 1)
    bands = []
    for k in range(n_levels):
        w = np.clip(1.0 - np.abs(lvl - k), 0, 1).astype(np.float32)
        rows = np.flatnonzero(w.max(axis=1) > 0)
        if len(rows):
            r0, r1 = int(rows[0]), int(rows[-1]) + 1
            bands.append((k, r0, r1, w[r0:r1, :, None]))
    return bands


def _sample_floor(world: World, camera: Camera, xy: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Trilinear (mip-mapped) floor colour at world points xy; float32 (H, W, 3)."""
    g = world.ground.grid
    u0 = ((xy[:, 0] - g.origin[0]) / g.resolution).astype(np.float32).reshape(shape)  # level-0 texel units (edge-based)
    v0 = (g.height - (xy[:, 1] - g.origin[1]) / g.resolution).astype(np.float32).reshape(shape)
    out = np.zeros((*shape, 3), np.float32)
    for k, r0, r1, w in _mip_bands(camera, g.resolution, len(world.ground.levels)):
        scale = np.float32(1.0 / 2**k)
        img = cv2.remap(
            world.ground.levels[k],
            u0[r0:r1] * scale - 0.5,
            v0[r0:r1] * scale - 0.5,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
        out[r0:r1] += w * img
    return out


def _sample_walls(world: World, hits: Hits, shape: tuple[int, int]) -> np.ndarray:
    """Wall texture colour at the wall hit points; float32 (H, W, 3)."""
    room = world.room
    p = room.perimeter_coordinate(hits.xyz[:, 0], hits.xyz[:, 1], hits.wall)
    mu = (p / room.resolution - 0.5).astype(np.float32).reshape(shape)
    mv = (room.texture.shape[0] - hits.xyz[:, 2] / room.resolution - 0.5).astype(np.float32).reshape(shape)
    return cv2.remap(room.texture, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)


def render_scene(world: World, camera: Camera, pose: np.ndarray, mount: Mount | None = None) -> np.ndarray:
    """Noise-free radiance image (float32 BGR, 0..255) seen by `camera` at `pose` (with an optional actual mount)."""
    k = camera.intrinsics
    shape = (k.height, k.width)
    hits = cast_rays(world, camera, pose, mount)
    img = _sample_floor(world, camera, hits.xyz[:, :2], shape)
    kind = hits.kind.reshape(shape)
    wall = kind == _WALL
    if np.any(wall):
        img[wall] = _sample_walls(world, hits, shape)[wall]
    box = kind == _BOX
    if np.any(box):
        colours = np.array([b.bgr for b in world.clutter.boxes], np.float32)
        idx = hits.box_index.reshape(shape)[box]
        img[box] = colours[idx] * hits.box_shade.reshape(shape)[box][:, None]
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
) -> np.ndarray:
    """A camera frame (BGR uint8): scene radiance, then blur, vignetting, exposure and sensor noise (if rng given)."""
    scene = render_scene(world, camera, pose, mount)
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
