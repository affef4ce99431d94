"""Built-in worlds at three scales: `dataset.world.preset=tape|duckietown|road`.

A preset fills every scale-dependent key of the synthetic world that the config leaves null; a value
given in the config wins. `tape` is the 1:10 tape track the benchmark was built on (its values are
the generator's defaults, so its recordings are the ones it always made); `duckietown` follows the
Duckietown appearance specification (0.585 m tiles, 48 mm white outer tape, a yellow centre line of
24 mm tape in 5 cm pieces with 2.5 cm gaps, the Duckiebot's camera about 0.11 m high, pitched down
about 19°, fx about 308 px at 640x480); `road` is a full-size road (3.5 m lanes, 0.15 m lines,
3 m dashes with 9 m gaps, a camera 1.4 m high, a 10 cm/px orthomosaic, 10 m/s).
"""

from __future__ import annotations

from typing import Any

from lanebench.errors import require
from lanebench.world.track import DUCKIETOWN_TILE

_TAPE_LANE = 0.30
_ROAD_LANE = 3.5

PRESETS: dict[str, dict[str, Any]] = {
    "tape": {
        "track": "oval",
        "track_scale": 1.0,
        "lane_width": _TAPE_LANE,
        "line_width": 0.025,
        "centre_width": None,
        "centre_colour": "white",
        "dash_length": 0.15,
        "gap_length": 0.15,
        "ground_resolution": 0.0025,
        "room_margin": 1.4,
        "floor_bgr": [108.0, 118.0, 128.0],
        "joint_spacing": 2.4,
        "floor_grain": 7.0,
        "n_boxes": 4,
        "wall_strip": True,
        "pipe": True,
        "cable": True,
        "map_resolution": 0.005,
        "map_margin": 0.6,
        "fx": 400.0,
        "fy": 400.0,
        "mount_x": 0.10,
        "mount_z": 0.18,
        "mount_pitch_deg": 22.0,
        "speed": 0.5,
        "wander": 0.025,
        "wander_wavelength": 4.0,
    },
    "duckietown": {
        "track": "tiles4x3",
        "track_scale": 1.0,
        "lane_width": 0.2685,  # the yellow centre to the middle of the white tape at the tile edge
        "line_width": 0.048,
        "centre_width": 0.024,
        "centre_colour": "yellow",
        "dash_length": 0.05,
        "gap_length": 0.025,
        "ground_resolution": 0.0025,
        "room_margin": 1.0,
        "floor_bgr": [58.0, 58.0, 62.0],  # black foam tiles, as a camera sees them (dark grey)
        "joint_spacing": DUCKIETOWN_TILE,  # the seams between tiles
        "floor_grain": 3.5,  # the tape floor's grain in proportion to the brightness: smooth foam
        "n_boxes": 4,  # buildings beside the road
        "wall_strip": False,
        "pipe": False,
        "cable": False,
        "map_resolution": 0.005,
        "map_margin": 0.4,
        "fx": 308.0,
        "fy": 308.0,
        "mount_x": 0.06,
        "mount_z": 0.108,
        "mount_pitch_deg": 19.0,
        "speed": 0.3,
        "wander": 0.015,
        "wander_wavelength": 2.0,
    },
    "road": {
        "track": "oval",
        "track_scale": _ROAD_LANE / _TAPE_LANE,  # the 1:10 layouts at full size
        "lane_width": _ROAD_LANE,
        "line_width": 0.15,
        "centre_width": None,
        "centre_colour": "white",
        "dash_length": 3.0,
        "gap_length": 9.0,
        "ground_resolution": 0.025,
        "room_margin": 12.0,  # buildings around the road
        "floor_bgr": [72.0, 74.0, 78.0],  # asphalt
        "joint_spacing": 0.0,
        "floor_grain": 7.0,
        "n_boxes": 0,
        "wall_strip": False,
        "pipe": False,
        "cable": False,
        "map_resolution": 0.10,
        "map_margin": 5.0,
        "fx": 400.0,
        "fy": 400.0,
        "mount_x": 1.5,
        "mount_z": 1.4,
        "mount_pitch_deg": 12.0,
        "speed": 10.0,
        "wander": 0.25,
        "wander_wavelength": 40.0,
    },
}
PRESET_NAMES = tuple(PRESETS)


def apply_preset(values: dict[str, Any]) -> dict[str, Any]:
    """The world mapping with `preset` removed and each of the preset's keys that is missing or null filled in."""
    out = dict(values)
    name = out.pop("preset", "tape")
    require(name in PRESETS, "preset", f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
    for key, value in PRESETS[name].items():
        if out.get(key) is None:
            out[key] = value
    return out
