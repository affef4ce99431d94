"""GeoTIFF orthomosaics as maps: small GeoTIFFs written with tifffile (geo tags, tiles / strips,
compression, alpha, nodata) read back by window, placed by their geotransform, and localized on."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
import yaml

from lanebench.app import run
from lanebench.config import compose
from lanebench.errors import RecordingError
from lanebench.features.aerial import AerialSettings, extract_aerial
from lanebench.geotiff import georeference, read_map, read_window
from lanebench.recording import load_map_info, load_recording

UTM = (448_262.5, 5_411_907.25)  # upper-left corner easting, northing (metres, UTM 32N)
UTM_GEOKEYS = (1, 1, 0, 4, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32632, 3076, 0, 1, 9001)


def write_geotiff(
    path: Path,
    rgba: np.ndarray,
    resolution: float,
    upper_left: tuple[float, float] = UTM,
    *,
    geokeys: tuple[int, ...] | None = UTM_GEOKEYS,
    georeferenced: bool = True,
    nodata: str | None = None,
    **layout: object,
) -> Path:
    """A north-up GeoTIFF as OpenDroneMap writes one (ModelPixelScale + ModelTiepoint + GeoKeys)."""
    tags: list[tuple[int, str, int, object, bool]] = []
    if georeferenced:
        tags += [(33550, "d", 3, (resolution, resolution, 0.0), True), (33922, "d", 6, (0, 0, 0, *upper_left, 0), True)]
    if geokeys is not None:
        tags.append((34735, "H", len(geokeys), geokeys, True))
    if nodata is not None:
        tags.append((42113, "s", 0, nodata, True))
    extras = ["unassalpha"] if rgba.ndim == 3 and rgba.shape[2] == 4 else None
    photometric = "rgb" if rgba.ndim == 3 else "minisblack"
    data = np.moveaxis(rgba, 2, 0) if layout.get("planarconfig") == "separate" else rgba  # tifffile wants planes first
    tifffile.imwrite(path, data, photometric=photometric, extrasamples=extras, extratags=tags, **layout)
    return path


@pytest.fixture(scope="module")
def pixels() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (150, 230, 4), dtype=np.uint8)


LAYOUTS = {
    "tiled-deflate-predictor": {"tile": (64, 48), "compression": "zlib", "predictor": "horizontal"},
    "strips-lzw": {"rowsperstrip": 16, "compression": "lzw"},
    "planar-separate": {"planarconfig": "separate", "tile": (32, 32), "compression": "zlib"},
    "tiled-zstd": {"tile": (64, 64), "compression": "zstd"},
    "uncompressed": {},
}


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_windows_read_back_exactly(tmp_path: Path, pixels: np.ndarray, name: str) -> None:
    path = write_geotiff(tmp_path / "ortho.tif", pixels, 0.05, **LAYOUTS[name])
    np.testing.assert_array_equal(read_window(path, 0, 0, 150, 230), pixels)
    for row, col, rows, cols in [(10, 20, 70, 90), (63, 47, 2, 2), (140, 200, 30, 60), (0, 100, 150, 1)]:
        expect = pixels[row : row + rows, col : col + cols]
        np.testing.assert_array_equal(read_window(path, row, col, rows, cols), expect)


def test_jpeg_tiles_read_as_tifffile_decodes_them(tmp_path: Path, pixels: np.ndarray) -> None:
    path = write_geotiff(tmp_path / "ortho.tif", np.ascontiguousarray(pixels[..., :3]), 0.05, tile=(64, 64), compression="jpeg")
    whole = tifffile.imread(path)
    np.testing.assert_array_equal(read_window(path, 30, 50, 100, 100), whole[30:130, 50:150])


def test_a_window_decodes_only_the_tiles_it_touches(tmp_path: Path, pixels: np.ndarray) -> None:
    path = write_geotiff(tmp_path / "ortho.tif", pixels, 0.05, tile=(32, 32), compression="zlib")
    with tifffile.TiffFile(path) as tf:
        offset, count = tf.pages[0].dataoffsets[-1], tf.pages[0].databytecounts[-1]
    with path.open("r+b") as fh:  # break the last (bottom-right) tile
        fh.seek(offset)
        fh.write(b"\xff" * count)
    np.testing.assert_array_equal(read_window(path, 0, 0, 64, 64), pixels[:64, :64])
    with pytest.raises(RecordingError, match="cannot decode map TIFF"):
        read_window(path, 140, 220, 10, 10)


def test_georeference_from_tags(tmp_path: Path, pixels: np.ndarray) -> None:
    geo = georeference(write_geotiff(tmp_path / "a.tif", pixels, 0.05))
    assert geo.crs == "EPSG:32632" and geo.resolution == 0.05 and (geo.width, geo.height) == (230, 150)
    assert geo.lower_left == pytest.approx((UTM[0], UTM[1] - 150 * 0.05), abs=1e-9)
    point = (1, 1, 0, 2, 1024, 0, 1, 1, 1025, 0, 1, 2)  # PixelIsPoint: the tiepoint is a pixel centre
    geo = georeference(write_geotiff(tmp_path / "b.tif", pixels, 0.05, geokeys=point))
    assert geo.lower_left == pytest.approx((UTM[0] - 0.025, UTM[1] + 0.025 - 150 * 0.05), abs=1e-9)
    assert georeference(write_geotiff(tmp_path / "c.tif", pixels, 0.05, georeferenced=False, geokeys=None)) is None


def test_alpha_and_nodata_become_invalid(tmp_path: Path, pixels: np.ndarray) -> None:
    rgba = pixels.copy()
    rgba[:, :40, 3] = 0
    rgba[:, 40:, 3] = 255
    bgr, valid = read_map(write_geotiff(tmp_path / "alpha.tif", rgba, 0.05, tile=(32, 32)))
    assert not valid[:, :40].any() and valid[:, 40:].all()
    np.testing.assert_array_equal(bgr, cv2.cvtColor(pixels[..., :3], cv2.COLOR_RGB2BGR))
    rgb = pixels[..., :3].copy()
    rgb[100:, 200:] = 0
    _, valid = read_map(write_geotiff(tmp_path / "nodata.tif", rgb, 0.05, nodata="0"))
    assert not valid[100:, 200:].any() and valid[:100].all()


def map_yaml(tmp_path: Path, tif: Path, **keys: object) -> Path:
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump({"image": tif.name, **keys}))
    return path


def test_map_yaml_on_a_geotiff_takes_placement_from_the_geotransform(tmp_path: Path, pixels: np.ndarray) -> None:
    tif = write_geotiff(tmp_path / "odm_orthophoto.tif", pixels, 0.05, tile=(64, 64), compression="zlib")
    lower_left = (UTM[0], UTM[1] - 150 * 0.05)
    info = load_map_info(map_yaml(tmp_path, tif))
    assert (info.resolution, info.height, info.width) == (0.05, 150, 230) and info.origin == (0.0, 0.0)
    info = load_map_info(map_yaml(tmp_path, tif, crs_offset=[448_000.0, 5_411_000.0]))
    assert info.origin == pytest.approx((lower_left[0] - 448_000.0, lower_left[1] - 5_411_000.0), abs=1e-9)
    same = load_map_info(
        map_yaml(tmp_path, tif, resolution=0.05, origin=[262.5, 899.75, 0.0], crs_offset=[448_000.0, 5_411_000.0])
    )
    assert same.origin == pytest.approx(info.origin)
    assert load_map_info(map_yaml(tmp_path, tif, origin=[1.0, 2.0, 0.0])).origin == (
        1.0,
        2.0,
    )  # origin alone sets the world frame


@pytest.mark.parametrize(
    ("keys", "says"),
    [
        ({"resolution": 0.1}, "resolution 0.1 disagrees with odm_orthophoto.tif's geotransform (0.05 m/px)"),
        ({"origin": [0.0, 0.0, 0.0], "crs_offset": [448_000.0, 5_411_000.0]}, "origin [0.0, 0.0] disagrees with"),
        ({"crs_offset": "448000"}, "'crs_offset' must be [easting, northing]"),
        ({"resolution": "five"}, "'resolution' must be a finite number"),
    ],
)
def test_disagreeing_map_yaml_is_one_line(tmp_path: Path, pixels: np.ndarray, keys: dict, says: str) -> None:
    tif = write_geotiff(tmp_path / "odm_orthophoto.tif", pixels, 0.05)
    with pytest.raises(RecordingError, match=None) as err:
        load_map_info(map_yaml(tmp_path, tif, **keys))
    assert says in str(err.value) and "map.yaml" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"georeferenced": False, "geokeys": None}, "TIFF has no georeference"),
        ({"geokeys": (1, 1, 0, 1, 1024, 0, 1, 2)}, "geographic CRS (degrees)"),
        ({"geokeys": (1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, 9003)}, "not metres"),
    ],
)
def test_unusable_geotiffs_are_one_line(tmp_path: Path, pixels: np.ndarray, kwargs: dict, says: str) -> None:
    tif = write_geotiff(tmp_path / "ortho.tif", pixels, 0.05, **kwargs)
    with pytest.raises(RecordingError) as err:
        load_map_info(map_yaml(tmp_path, tif))
    assert says in str(err.value) and str(tif) in str(err.value) and "\n" not in str(err.value)
    if not kwargs.get("georeferenced", True):  # a plain TIFF is fine when map.yaml places it
        assert load_map_info(map_yaml(tmp_path, tif, resolution=0.05, origin=[0.0, 0.0, 0.0])).width == 230


def as_geotiff_recording(src: Path, dst: Path, alpha_cols: int = 0) -> Path:
    """A copy of a recording whose map is a tiled GeoTIFF in UTM, placed to the same world frame by crs_offset."""
    shutil.copytree(src, dst)
    info = load_map_info(src / "map.yaml")
    bgr = cv2.imread(str(info.image))
    rgba = np.dstack([cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.full(bgr.shape[:2], 255, np.uint8)])
    rgba[:, :alpha_cols, 3] = 0
    upper_left = (UTM[0], UTM[1])
    write_geotiff(
        dst / "ortho.tif", rgba, info.resolution, upper_left, tile=(256, 256), compression="zlib", predictor="horizontal"
    )
    lower_left_world = info.origin
    offset = [UTM[0] - lower_left_world[0], UTM[1] - info.height * info.resolution - lower_left_world[1]]
    (dst / "map.png").unlink()
    (dst / "map.yaml").write_text(yaml.safe_dump({"image": "ortho.tif", "crs_offset": offset}))
    return dst


def test_localizing_on_the_geotiff_gives_the_png_maps_metrics(handmade_recording: Path, tmp_path: Path) -> None:
    geo = as_geotiff_recording(handmade_recording, tmp_path / "geo")
    a, b = load_recording(handmade_recording), load_recording(geo)
    assert b.map_info.resolution == a.map_info.resolution and b.map_info.origin == pytest.approx(a.map_info.origin, abs=1e-9)
    quiet = ["logging.rerun=false", "logging.progress=false", "dataset=folder", "dataset.max_frames=4"]
    ra = run(compose([*quiet, f"dataset.path={handmade_recording}"]), tmp_path / "run-png")
    rb = run(compose([*quiet, f"dataset.path={geo}"]), tmp_path / "run-geotiff")
    for key in ("success_rate", "ate_m", "nn_rmse_m_mean", "n_map_points"):
        assert rb.summary[key] == pytest.approx(ra.summary[key], abs=1e-9), key
    np.testing.assert_allclose(rb.table[["x", "y", "yaw"]].to_numpy(), ra.table[["x", "y", "yaw"]].to_numpy(), atol=1e-9)


def test_transparent_map_area_is_unknown_to_the_aerial_extractor(handmade_recording: Path, tmp_path: Path) -> None:
    geo = load_recording(as_geotiff_recording(handmade_recording, tmp_path / "geo", alpha_cols=300))
    bgr, valid = geo.map_layers()
    assert valid is not None and not valid[:, :300].any() and valid[:, 300:].all()
    feats = extract_aerial(bgr, geo.map_info, AerialSettings(), valid)
    cut_x = geo.map_info.pixel_to_world(np.array([300]), np.array([0]))[0, 0]
    assert len(feats.points) > 0 and feats.points[:, 0].min() > cut_x  # no markings (nor an edge) in the hole
    probe = np.array([[cut_x - 0.5, 0.0], [cut_x + 1.0, 0.15]])
    assert feats.unknown.covers(probe).tolist() == [True, False]
    full = extract_aerial(bgr, geo.map_info, AerialSettings())
    assert (full.points[:, 0] < cut_x).any()  # without the mask the (black) hole's markings would be used
