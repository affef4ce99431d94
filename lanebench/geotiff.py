"""GeoTIFF orthomosaics as aerial maps: georeference, windowed reading and the valid (not
nodata / not transparent) area, with tifffile (no GDAL).

The world frame of a GeoTIFF map is its projected CRS shifted by `crs_offset` (map.yaml):
world x = easting - crs_offset[0], world y = northing - crs_offset[1] (docs/dataset-format.md).
Only the tiles or strips that a window touches are read and decoded, so a large orthomosaic
never has to fit in memory to be inspected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import tifffile

from lanebench.errors import RecordingError

if TYPE_CHECKING:
    from lanebench.recording import MapInfo

TIFF_SUFFIXES = (".tif", ".tiff")
_PIXEL_SCALE, _TIEPOINT, _TRANSFORMATION, _GEOKEYS, _GDAL_NODATA = 33550, 33922, 34264, 34735, 42113
_MODEL_TYPE, _RASTER_TYPE, _PROJECTED_CS, _LINEAR_UNITS = 1024, 1025, 3072, 3076
_MODEL_GEOGRAPHIC, _PIXEL_IS_POINT, _METRE = 2, 2, 9001


@dataclass(frozen=True)
class GeoReference:
    """North-up placement of a GeoTIFF in its projected CRS (metres)."""

    resolution: float  # metres per pixel (square)
    lower_left: tuple[float, float]  # CRS easting, northing of the image's lower-left corner
    width: int
    height: int
    crs: str  # e.g. 'EPSG:32632', or 'unknown' when the file names none


@dataclass(frozen=True)
class RasterLayout:
    """How one TIFF page stores its pixels: segment (tile or strip) grid, samples, nodata."""

    height: int
    width: int
    samples: int
    seg_rows: int
    seg_cols: int
    planes: int  # 1 when samples are interleaved, else one segment grid per sample
    alpha: int | None  # sample index of the alpha channel
    nodata: float | None
    rgb: bool


def is_tiff(path: Path | str) -> bool:
    return str(path).lower().endswith(TIFF_SUFFIXES)


def _open(path: Path) -> tifffile.TiffFile:
    if not path.is_file():
        raise RecordingError(path, "map image is missing")
    try:
        return tifffile.TiffFile(path)
    except (tifffile.TiffFileError, OSError, ValueError) as exc:
        raise RecordingError(path, f"cannot read TIFF ({exc})") from None


def _geokeys(page: tifffile.TiffPage) -> dict[int, int]:
    """Short-valued GeoKeys (the only kind the placement needs)."""
    tag = page.tags.get(_GEOKEYS)
    if tag is None:
        return {}
    v = [int(x) for x in tag.value]
    return {v[i]: v[i + 3] for i in range(4, 4 + 4 * v[3], 4) if i + 3 < len(v) and v[i + 1] == 0}


def georeference(path: Path) -> GeoReference | None:
    """Placement from ModelTransformation or ModelPixelScale + ModelTiepoint; None without geo tags."""
    with _open(path) as tf:
        page = tf.pages[0]
        height, width = int(page.imagelength), int(page.imagewidth)
        tags, keys = page.tags, _geokeys(page)
        if keys.get(_MODEL_TYPE) == _MODEL_GEOGRAPHIC:
            raise RecordingError(
                path,
                "GeoTIFF is in a geographic CRS (degrees): reproject it to metres (gdalwarp -t_srs EPSG:326xx)",
            )
        if _LINEAR_UNITS in keys and keys[_LINEAR_UNITS] != _METRE:
            raise RecordingError(path, f"GeoTIFF linear unit is EPSG:{keys[_LINEAR_UNITS]}, not metres: reproject it to metres")
        if _TRANSFORMATION in tags:
            m = [float(v) for v in tags[_TRANSFORMATION].value]
            if abs(m[1]) > 0 or abs(m[4]) > 0:
                raise RecordingError(path, "GeoTIFF is rotated: warp it north-up first (gdalwarp)")
            sx, sy, ul_x, ul_y = m[0], -m[5], m[3], m[7]
        elif _PIXEL_SCALE in tags and _TIEPOINT in tags:
            scale, tie = [float(v) for v in tags[_PIXEL_SCALE].value], [float(v) for v in tags[_TIEPOINT].value]
            if len(tie) > 6:
                raise RecordingError(path, "GeoTIFF is placed by several tiepoints (not north-up): warp it first (gdalwarp)")
            sx, sy = scale[0], scale[1]
            ul_x, ul_y = tie[3] - tie[0] * sx, tie[4] + tie[1] * sy
        else:
            return None
    if not (sx > 0 and sy > 0 and math.isfinite(ul_x) and math.isfinite(ul_y)):
        raise RecordingError(path, f"GeoTIFF pixel size ({sx}, {sy}) is not a north-up metric grid")
    if abs(sx - sy) > 1e-6 * sx:
        raise RecordingError(path, f"GeoTIFF pixels are not square ({sx} x {sy} m): resample it (gdalwarp -tr {sx} {sx})")
    if keys.get(_RASTER_TYPE) == _PIXEL_IS_POINT:  # tiepoint names a pixel centre, not its corner
        ul_x, ul_y = ul_x - sx / 2, ul_y + sy / 2
    crs = f"EPSG:{keys[_PROJECTED_CS]}" if keys.get(_PROJECTED_CS, 32767) not in (0, 32767) else "unknown"
    return GeoReference(float(sx), (float(ul_x), float(ul_y - height * sy)), width, height, crs)


def layout(path: Path) -> RasterLayout:
    """Segment grid and sample roles of the first page; unsupported pixel formats are one-line errors."""
    with _open(path) as tf:
        page = tf.pages[0]
        if page.dtype != np.uint8:
            raise RecordingError(path, f"map pixels are {page.dtype}, not 8-bit: convert it (gdal_translate -ot Byte -scale)")
        photometric = int(page.photometric)
        jpeg_ycbcr = photometric == 6 and int(page.compression) == 7  # JPEG tiles decode to RGB
        if photometric not in (1, 2) and not jpeg_ycbcr:  # MINISBLACK, RGB
            raise RecordingError(path, f"map TIFF photometric {page.photometric.name} is not supported: save it as RGB or grey")
        spp = int(page.samplesperpixel)
        colour = 1 if photometric == 1 else 3
        if spp < colour:
            raise RecordingError(path, f"map TIFF has {spp} samples per pixel for photometric {page.photometric.name}")
        extras = [int(e) for e in page.extrasamples]
        alpha = next((colour + i for i, e in enumerate(extras) if e in (1, 2)), None)
        nodata_tag = page.tags.get(_GDAL_NODATA)
        nodata = None
        if nodata_tag is not None:
            try:
                nodata = float(str(nodata_tag.value).strip("\x00 "))
            except ValueError:
                raise RecordingError(path, f"GDAL_NODATA tag {nodata_tag.value!r} is not a number") from None
        seg_rows = int(page.tilelength) if page.is_tiled else int(min(page.rowsperstrip or page.imagelength, page.imagelength))
        seg_cols = int(page.tilewidth) if page.is_tiled else int(page.imagewidth)
        planes = spp if int(page.planarconfig) == 2 else 1
        return RasterLayout(
            int(page.imagelength), int(page.imagewidth), spp, seg_rows, seg_cols, planes, alpha, nodata, colour == 3
        )


def read_window(path: Path, row: int, col: int, rows: int, cols: int) -> np.ndarray:
    """Pixels [row:row+rows, col:col+cols] of the first page (rows x cols x samples, uint8),
    decoding only the tiles or strips that overlap the window."""
    lay = layout(path)
    r0, c0, r1, c1 = max(row, 0), max(col, 0), min(row + rows, lay.height), min(col + cols, lay.width)
    if r1 <= r0 or c1 <= c0:
        raise RecordingError(
            path, f"window rows {row}..{row + rows}, cols {col}..{col + cols} is outside the {lay.width}x{lay.height} map"
        )
    out = np.zeros((r1 - r0, c1 - c0, lay.samples), np.uint8)
    across = -(-lay.width // lay.seg_cols)
    per_plane = across * -(-lay.height // lay.seg_rows)
    with _open(path) as tf:
        page, fh = tf.pages[0], tf.filehandle
        decode = page.decode
        for plane in range(lay.planes):
            for sr in range(r0 // lay.seg_rows, (r1 - 1) // lay.seg_rows + 1):
                for sc in range(c0 // lay.seg_cols, (c1 - 1) // lay.seg_cols + 1):
                    index = plane * per_plane + sr * across + sc
                    offset, count = page.dataoffsets[index], page.databytecounts[index]
                    if count == 0:
                        continue  # a sparse (never written) segment reads as zeros
                    fh.seek(offset)
                    try:
                        seg, _, _ = decode(fh.read(count), index, jpegtables=page.jpegtables)
                    except (KeyError, ValueError, RuntimeError) as exc:
                        raise RecordingError(path, f"cannot decode map TIFF ({exc}); is imagecodecs installed?") from None
                    seg = np.asarray(seg).reshape(seg.shape[-3], seg.shape[-2], -1)
                    top, left = sr * lay.seg_rows, sc * lay.seg_cols
                    ra, rb = max(r0, top), min(r1, top + seg.shape[0])
                    ca, cb = max(c0, left), min(c1, left + seg.shape[1])
                    block = seg[ra - top : rb - top, ca - left : cb - left]
                    if lay.planes > 1:
                        out[ra - r0 : rb - r0, ca - c0 : cb - c0, plane] = block[..., 0]
                    else:
                        out[ra - r0 : rb - r0, ca - c0 : cb - c0] = block
    return out


def to_bgr_and_valid(pixels: np.ndarray, lay: RasterLayout) -> tuple[np.ndarray, np.ndarray]:
    """(BGR uint8 image, bool valid mask) from raw samples: alpha 0 and nodata pixels are not valid."""
    colour = pixels[..., :3] if lay.rgb else pixels[..., :1]
    valid = np.ones(pixels.shape[:2], bool)
    if lay.alpha is not None:
        valid &= pixels[..., lay.alpha] > 0
    if lay.nodata is not None:
        valid &= ~np.all(colour == lay.nodata, axis=2)
    bgr = cv2.cvtColor(colour, cv2.COLOR_RGB2BGR) if lay.rgb else cv2.cvtColor(colour, cv2.COLOR_GRAY2BGR)
    return bgr, valid


def read_map(path: Path, window: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(BGR image, valid mask) of the whole map or of a (row, col, rows, cols) window."""
    lay = layout(path)
    row, col, rows, cols = window if window is not None else (0, 0, lay.height, lay.width)
    return to_bgr_and_valid(read_window(path, row, col, rows, cols), lay)


def crs_offset_of(info: MapInfo) -> tuple[float, float]:
    """(E, N) with world = CRS - (E, N) for a MapInfo on a GeoTIFF; a map without georeference has none."""
    geo = georeference(info.image) if is_tiff(info.image) else None
    if geo is None:
        raise RecordingError(info.image, "the map is not a georeferenced GeoTIFF, so it has no CRS to convert from")
    return geo.lower_left[0] - info.origin[0], geo.lower_left[1] - info.origin[1]


def map_placement(
    yaml_path: Path, image: Path, resolution: float | None, origin: tuple[float, float] | None, crs_offset: Any
) -> tuple[float, tuple[float, float], int, int]:
    """(resolution, world origin, height, width) of a TIFF map: from its geotransform, checked
    against the resolution / origin map.yaml also gives, and shifted by map.yaml's crs_offset."""
    geo = georeference(image)
    lay = layout(image)
    if geo is None:
        if resolution is None or origin is None:
            raise RecordingError(
                image,
                "TIFF has no georeference (ModelPixelScale + ModelTiepoint or ModelTransformation tags): export it as a "
                "GeoTIFF, or give 'resolution' and 'origin' in map.yaml",
            )
        return resolution, origin, lay.height, lay.width
    if resolution is not None and abs(resolution - geo.resolution) > 1e-6 * geo.resolution:
        raise RecordingError(
            yaml_path, f"resolution {resolution} disagrees with {image.name}'s geotransform ({geo.resolution} m/px)"
        )
    if crs_offset is not None and (
        not isinstance(crs_offset, list) or len(crs_offset) != 2 or not all(isinstance(v, int | float) for v in crs_offset)
    ):
        raise RecordingError(yaml_path, "'crs_offset' must be [easting, northing] in metres")
    if crs_offset is None and origin is not None:  # origin alone fixes the world frame: crs_offset = lower-left - origin
        return geo.resolution, origin, lay.height, lay.width
    e0, n0 = (float(crs_offset[0]), float(crs_offset[1])) if crs_offset is not None else geo.lower_left
    placed = (geo.lower_left[0] - e0, geo.lower_left[1] - n0)
    if origin is not None and max(abs(origin[0] - placed[0]), abs(origin[1] - placed[1])) > 0.01 * geo.resolution:
        raise RecordingError(
            yaml_path,
            f"origin {list(origin)} disagrees with {image.name}'s geotransform, which puts the lower-left corner at "
            f"{[round(v, 6) for v in placed]} with crs_offset {[e0, n0]}",
        )
    return geo.resolution, placed, lay.height, lay.width
