"""Built-in synthetic world generator: track layouts, aerial orthomosaic, onboard camera frames and drives.

Typical use: `cached_recording(SyntheticConfig(track="kidney", seed=3), cache_root)` returns a recording
folder in the shared format (plus exact marking truth under truth/), generated on first use.
"""

from lanebench.world.aerial import AerialMap, AerialStyle, render_aerial
from lanebench.world.camera_render import render_frame, render_marking_labels, render_marking_mask
from lanebench.world.drive import DriveSpec, Run, drive
from lanebench.world.generate import (
    GENERATOR_VERSION,
    SyntheticConfig,
    cached_recording,
    config_hash,
    generate_recording,
    recording_key,
)
from lanebench.world.markings import Marking, MarkingKind, RoadSpec, road_markings
from lanebench.world.raster import Grid, rasterise_markings
from lanebench.world.scene import World, WorldSpec, build_world
from lanebench.world.track import TRACK_NAMES, Centreline, make_track

__all__ = [
    "GENERATOR_VERSION",
    "TRACK_NAMES",
    "AerialMap",
    "AerialStyle",
    "Centreline",
    "DriveSpec",
    "Grid",
    "Marking",
    "MarkingKind",
    "RoadSpec",
    "Run",
    "SyntheticConfig",
    "World",
    "WorldSpec",
    "build_world",
    "cached_recording",
    "config_hash",
    "drive",
    "generate_recording",
    "make_track",
    "rasterise_markings",
    "recording_key",
    "render_aerial",
    "render_frame",
    "render_marking_labels",
    "render_marking_mask",
    "road_markings",
]
