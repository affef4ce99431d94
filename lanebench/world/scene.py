"""The synthetic world: track, markings, clutter, room and the true high-resolution floor texture."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from lanebench.world.clutter import Clutter, ClutterSpec, place_clutter
from lanebench.world.floor import FloorStyle, contact_shadows, paint_cables, paint_floor, paint_tape, tape_layer
from lanebench.world.markings import Marking, RoadSpec, road_markings
from lanebench.world.noise import rng_for
from lanebench.world.raster import Grid
from lanebench.world.room import Room, make_room
from lanebench.world.track import Centreline, make_track

MIP_LEVELS = 5  # floor texture pyramid depth (each level halves the resolution)
ROOM_HEIGHT = 2.6  # metres of wall around a 1:10 layout, and its texel; both grow with the layout's scale
WALL_TEXEL = 0.005


@dataclass(frozen=True)
class WorldSpec:
    """Everything that defines the physical world (not the camera, the drive or the aerial capture)."""

    track: str = "oval"
    road: RoadSpec = field(default_factory=RoadSpec)
    floor: FloorStyle = field(default_factory=FloorStyle)
    clutter: ClutterSpec = field(default_factory=ClutterSpec)
    ground_resolution: float = 0.0025  # metres per texel of the true floor texture
    room_margin: float = 1.4  # metres from the outer paint edge to the walls
    seed: int = 0
    track_scale: float = 1.0  # the layout enlarged this many times (make_track)


@dataclass(frozen=True, eq=False)
class GroundTexture:
    """The true floor over the room: a mip pyramid of BGR uint8 images and the exact marking labels at level 0."""

    grid: Grid
    levels: list[np.ndarray]
    labels: np.ndarray  # uint8, 0 none / 1 solid / 2 dashed, on `grid`

    @property
    def image(self) -> np.ndarray:
        """Full-resolution floor image (mip level 0)."""
        return self.levels[0]


@dataclass(frozen=True, eq=False)
class World:
    """A complete synthetic scene; renderers only read it."""

    spec: WorldSpec
    track: Centreline
    markings: list[Marking]
    clutter: Clutter
    room: Room
    ground: GroundTexture

    @property
    def road(self) -> RoadSpec:
        """The road cross-section of this world."""
        return self.spec.road


def _mip_pyramid(img: np.ndarray, n: int) -> list[np.ndarray]:
    """Box-filtered halvings; level k texel (i, j) covers level-0 texels 2^k i .. 2^k (i + 1) - 1."""
    levels = [img]
    for _ in range(1, n):
        prev = levels[-1]
        levels.append(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return levels


def _wall_dirt(grid: Grid, room_bounds: tuple[float, float, float, float], img: np.ndarray) -> None:
    """Darken the floor near the walls (dust and less light), in place."""
    x0, x1, y0, y1 = room_bounds
    xs = grid.pixel_to_world(np.arange(grid.width), np.zeros(grid.width))[:, 0]
    ys = grid.pixel_to_world(np.zeros(grid.height), np.arange(grid.height))[:, 1]
    d = np.minimum(np.minimum(xs - x0, x1 - xs)[None, :], np.minimum(ys - y0, y1 - ys)[:, None])
    img *= (1.0 - 0.25 * np.exp(-np.clip(d, 0, None) / 0.25)).astype(np.float32)[..., None]


def build_world(spec: WorldSpec) -> World:
    """Build the whole scene deterministically from spec.seed (each component from its own random stream).

    The walls and the tape do not depend on the floor under them: a second thread makes them meanwhile.
    """
    track = make_track(spec.track, scale=spec.track_scale)
    markings = road_markings(track, spec.road, rng_for(spec.seed, "dash_drop"))
    clutter = place_clutter(track, spec.road, spec.clutter, rng_for(spec.seed, "clutter"))
    room_bounds = track.bounds(spec.road.half_width + spec.room_margin)
    grid = Grid.covering(room_bounds, spec.ground_resolution, multiple=2 ** (MIP_LEVELS - 1))
    with ThreadPoolExecutor(1, thread_name_prefix="lanebench-world") as pool:
        room = pool.submit(
            make_room, room_bounds, rng_for(spec.seed, "walls"), ROOM_HEIGHT * spec.track_scale, WALL_TEXEL * spec.track_scale
        )
        tape = pool.submit(tape_layer, grid, markings, spec.floor, rng_for(spec.seed, "tape"))
        floor = paint_floor(grid, spec.floor, rng_for(spec.seed, "floor"))
        _wall_dirt(grid, room_bounds, floor)
        contact_shadows(grid, clutter, floor)
        paint_cables(grid, clutter, floor)
        paint_tape(tape.result(), floor)
        image = np.clip(floor, 0, 255).astype(np.uint8)
        ground = GroundTexture(grid, _mip_pyramid(image, MIP_LEVELS), tape.result().labels)
        return World(spec, track, markings, clutter, room.result(), ground)
