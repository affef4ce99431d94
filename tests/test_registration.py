"""Custom ICP: recovers known transforms on lane-like clouds, reports honest failures, never NaN."""

from __future__ import annotations

import numpy as np
import pytest

from lanebench.geometry import transform_points
from lanebench.registration import CustomIcp, IcpSettings
from lanebench.registration.nearest import GridLookup, KdTree


def lane_map(res: float = 0.005) -> np.ndarray:
    """A curved two-lane road (solid outer lines, dashed centre) sampled on a map pixel grid."""
    s = np.arange(0.0, 4.0, res)
    centre = np.column_stack([s, 0.25 * np.sin(s / 1.2)])
    tangent = np.gradient(centre, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    dashed = (s % 0.3) < 0.15
    pts = np.concatenate([centre + 0.3 * normal, centre - 0.3 * normal, centre[dashed]])
    return np.round(pts / res) * res + res / 2


def problem(
    true_pose: np.ndarray, seed: int, n: int = 1500, noise: float = 0.004, outliers: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """(target, source in the vehicle frame) with `true_pose` mapping source onto target."""
    rng = np.random.default_rng(seed)
    target = lane_map()
    near = target[(target[:, 0] > 1.0) & (target[:, 0] < 2.4)]
    world = near[rng.choice(len(near), n)] + rng.normal(0.0, noise, (n, 2))
    k = int(outliers * n)
    world[:k] = rng.uniform(world.min(0), world.max(0), (k, 2))
    c, s = np.cos(true_pose[2]), np.sin(true_pose[2])
    source = (world - true_pose[:2]) @ np.array([[c, -s], [s, c]])
    return target, source


@pytest.mark.parametrize("nearest", ["lookup", "kdtree"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_transform(nearest: str, seed: int) -> None:
    true = np.array([1.0, 0.05, 0.05])
    target, source = problem(true, seed)
    icp = CustomIcp(IcpSettings(max_iterations=100), nearest=nearest)
    icp.set_target(target)
    start = true + np.array([0.04, -0.04, np.radians(3.0)])
    result = icp.register(source, start[None])[0]
    assert np.hypot(*(result.pose[:2] - true[:2])) < 0.015  # sliding along gentle curves is slow
    assert abs(result.pose[2] - true[2]) < np.radians(0.5)
    assert result.fitness > 0.9 and result.nn_rmse < 0.02


def test_batched_starts_equal_single_runs() -> None:
    true = np.array([1.0, 0.0, 0.0])
    target, source = problem(true, 5)
    icp = CustomIcp(IcpSettings(max_iterations=40))
    icp.set_target(target)
    starts = np.array([[1.03, 0.02, 0.02], [0.95, -0.03, -0.03], [1.2, 0.3, 0.2]])
    batch = icp.register(source, starts)
    for start, res in zip(starts, batch, strict=True):
        single = icp.register(source, start[None])[0]
        np.testing.assert_allclose(single.pose, res.pose, atol=1e-9)
        assert single.iterations == res.iterations


def test_far_start_fails_honestly() -> None:
    true = np.array([1.0, 0.0, 0.0])
    target, source = problem(true, 3)
    icp = CustomIcp(IcpSettings(max_iterations=30, max_correspondence_distance=0.05))
    icp.set_target(target)
    res = icp.register(source, np.array([[1.0, 3.0, 1.5]]))[0]  # nowhere near any marking
    assert np.all(np.isfinite(res.pose)) and np.isfinite(res.nn_rmse)
    assert not res.converged and res.fitness < 0.1 and res.nn_rmse > 0.2


def test_lookup_matches_kdtree_on_map_grids() -> None:
    target = lane_map()
    rng = np.random.default_rng(0)
    q = rng.uniform(target.min(0) - 0.05, target.max(0) + 0.05, (5000, 2))
    d_lut, _ = GridLookup(target, cell=0.005, margin=0.2).query(q)
    d_kd, _ = KdTree(target).query(q)
    close = d_kd < 0.1  # the reach of a correspondence
    excess = d_lut[close] - d_kd[close]
    assert np.all(d_lut >= d_kd - 1e-12)
    assert excess.max() < 0.005  # never off by more than one cell
    assert np.mean(excess < 1e-12) > 0.85  # and exact for most queries


def test_source_points_placed_by_result_pose() -> None:
    true = np.array([1.2, -0.05, -0.04])
    target, source = problem(true, 7, outliers=0.0)
    icp = CustomIcp(IcpSettings(max_iterations=60))
    icp.set_target(target)
    res = icp.register(source, (true + np.array([0.02, 0.02, 0.02]))[None])[0]
    placed = transform_points(res.pose, source)
    d, _ = KdTree(target).query(placed)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(res.nn_rmse, abs=0.003)


def test_map_window_answers_like_a_table_of_the_crop() -> None:
    """A crop's window of the map-wide table gives the crop's own table's nearest point near the crop, and
    ICP from it the same results as with the crop's own table."""
    cloud = lane_map()
    crop = cloud[(cloud[:, 0] > 0.6) & (cloud[:, 0] < 2.8)]  # the source (x 1.0 .. 2.4) lies well inside, as in a ROI
    own = GridLookup(crop, cell=0.005, margin=0.1)
    window = GridLookup(cloud, cell=0.005, margin=0.105).window(crop, 0.1)
    assert window is not own and window._table.base is not None  # a view into the map's table, not a new one
    rng = np.random.default_rng(1)
    q = rng.uniform(crop.min(0) + np.array([0.3, -0.2]), crop.max(0) + np.array([-0.3, 0.2]), (5000, 2))  # > 0.3 m from the rest
    p = ((q - own.origin) / own.scale).astype(np.float32)
    p = p[:, 0] + 1j * p[:, 1]
    np.testing.assert_array_equal(window.nearest_local(p), own.nearest_local(p))
    np.testing.assert_array_equal(window.query(q)[0], own.query(q)[0])
    true = np.array([1.5, 0.05, 0.05])
    _, source = problem(true, 4)
    starts = true + np.array([[0.03, -0.02, 0.03], [-0.04, 0.03, -0.05]])
    results = []
    for use_map in (False, True):
        icp = CustomIcp(IcpSettings(max_iterations=50, max_correspondence_distance=0.05))
        if use_map:
            icp.set_map(cloud)
        icp.set_target(crop)
        results.append(icp.register(source, starts))
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.iterations == b.iterations


def test_a_map_too_large_for_one_table_keeps_a_table_per_target() -> None:
    """set_map on a map whose raster would exceed the bound builds nothing; registration answers as without it."""
    target, source = problem(np.array([1.0, 0.0, 0.0]), 6)
    far = np.vstack([target, target[-1] + 1000.0])  # a point 1 km away: a raster of 4e10 cells
    results = []
    for cloud in (None, far):
        icp = CustomIcp(IcpSettings(max_iterations=30))
        if cloud is not None:
            icp.set_map(cloud)
            assert icp._cache._map is None
        icp.set_target(target)
        results.append(icp.register(source, np.array([[1.02, 0.01, 0.01]]))[0].pose)
    np.testing.assert_array_equal(*results)


def test_a_large_map_answers_from_pages_like_the_map_wide_table(monkeypatch: pytest.MonkeyPatch) -> None:
    """Beyond MAP_TABLE_MAX_CELLS the map is indexed in overlapping pages: ROI crops along the road register as
    with the map's one table, and only the last PAGES_KEPT pages stay in memory."""
    import lanebench.registration.nearest as nearest

    cloud = lane_map()
    results: dict[bool, list[np.ndarray]] = {}
    for paged in (False, True):
        rng = np.random.default_rng(5)
        if paged:
            monkeypatch.setattr(nearest, "MAP_TABLE_MAX_CELLS", 10_000)
            monkeypatch.setattr(nearest, "PAGE_CELLS", 256)  # pages 1.28 m wide, a crop of 0.5 m (+ margins) fits one
        icp = CustomIcp(IcpSettings(max_iterations=50, max_correspondence_distance=0.05))
        icp.set_map(cloud)
        assert (icp._cache._map is None) == paged
        results[paged] = []
        for x in np.arange(0.6, 3.2, 0.2):  # crops along the road, as the ROI follows the car
            crop = cloud[(cloud[:, 0] > x) & (cloud[:, 0] < x + 0.5)]
            icp.set_target(crop)
            assert not paged or icp._cache._index._table.base is not None  # a window of a page, not a table of its own
            seen = crop[(crop[:, 0] > x + 0.1) & (crop[:, 0] < x + 0.4)]  # the crop's middle, seen from (x, 0, 0.05)
            world = seen + rng.normal(0.0, 0.003, seen.shape)
            c, s = np.cos(0.05), np.sin(0.05)
            source = (world - np.array([x, 0.0])) @ np.array([[c, -s], [s, c]])
            results[paged].append(icp.register(source, np.array([[x + 0.02, 0.01, 0.07]]))[0].pose)
        assert not paged or 1 < len(icp._cache._pages) <= nearest.PAGES_KEPT
    np.testing.assert_array_equal(np.array(results[True]), np.array(results[False]))
