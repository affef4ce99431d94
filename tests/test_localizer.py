"""The paper's localizer: initial-pose patterns, heading-oriented ROI, flagged frames keep the
prediction (never NaN), selection by lowest NN RMSE, and odometry propagation."""

from __future__ import annotations

import numpy as np
import pytest

from lanebench.errors import ConfigError
from lanebench.geometry import compose, relative, transform_points
from lanebench.localizers import LocalizerSettings, PaperLocalizer, initial_offsets
from lanebench.registration import CustomIcp, IcpSettings
from tests.test_registration import lane_map


def test_lattice_offsets_start_at_the_prediction_and_are_deterministic() -> None:
    off = initial_offsets(9, 0.05, np.radians(5), "lattice", seed=0)
    assert off.shape == (9, 3) and np.all(off[0] == 0)
    assert len({tuple(o) for o in off}) == 9
    np.testing.assert_array_equal(off, initial_offsets(9, 0.05, np.radians(5), "lattice", seed=99))
    assert np.abs(off[:, :2]).max() <= 0.05 + 1e-12 and np.abs(off[:, 2]).max() <= np.radians(5) + 1e-12
    assert len(initial_offsets(30, 0.05, 0.1, "lattice", 0)) == 30  # beyond 27 the lattice gets finer


def test_random_offsets_follow_the_seed() -> None:
    a = initial_offsets(7, 0.1, 0.1, "random", seed=1)
    np.testing.assert_array_equal(a, initial_offsets(7, 0.1, 0.1, "random", seed=1))
    assert not np.array_equal(a, initial_offsets(7, 0.1, 0.1, "random", seed=2))
    assert np.all(a[0] == 0)


def test_roi_is_oriented_by_the_heading() -> None:
    pts = np.array([[1.5, 0.0], [0.0, 1.5], [-1.5, 0.0], [0.0, -1.5]])
    loc = PaperLocalizer(pts, CustomIcp(), LocalizerSettings(roi_length=4.0, roi_width=1.0))
    inside, corners = loc.roi(np.array([0.0, 0.0, 0.0]))
    assert {tuple(p) for p in inside} == {(1.5, 0.0), (-1.5, 0.0)}
    inside, _ = loc.roi(np.array([0.0, 0.0, np.pi / 2]))
    assert {tuple(p) for p in inside} == {(0.0, 1.5), (0.0, -1.5)}
    assert corners.shape == (4, 2)


def test_impossible_settings_are_config_errors() -> None:
    for bad in (LocalizerSettings(n_initial=0), LocalizerSettings(roi_length=-1.0), LocalizerSettings(motion="imu")):
        with pytest.raises(ConfigError):
            PaperLocalizer(lane_map(), CustomIcp(), bad)


def _source(true_pose: np.ndarray, n: int = 1200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    target = lane_map()
    near = target[(target[:, 0] > true_pose[0] + 0.2) & (target[:, 0] < true_pose[0] + 1.4)]
    world = near[rng.choice(len(near), n)] + rng.normal(0, 0.003, (n, 2))
    c, s = np.cos(true_pose[2]), np.sin(true_pose[2])
    return (world - true_pose[:2]) @ np.array([[c, -s], [s, c]])


def test_too_few_points_keep_the_prediction_and_are_flagged() -> None:
    loc = PaperLocalizer(lane_map(), CustomIcp(), LocalizerSettings())
    pred = np.array([1.0, 0.0, 0.1])
    est = loc.step(0, np.zeros((5, 2)), pred)
    assert est.status == "few_source_points" and not est.ok
    np.testing.assert_array_equal(est.pose, pred)
    far = loc.step(1, _source(np.array([1.0, 0.0, 0.0])), np.array([50.0, 50.0, 0.0]))  # ROI holds no map
    assert far.status == "few_map_points" and np.all(np.isfinite(far.pose))


def test_lowest_rmse_candidate_is_kept() -> None:
    true = np.array([1.0, 0.05, 0.02])
    loc = PaperLocalizer(lane_map(), CustomIcp(IcpSettings(max_iterations=60)), LocalizerSettings(n_initial=9))
    est = loc.step(0, _source(true), compose(true, np.array([0.03, -0.03, 0.03])))
    assert est.ok and len(est.candidates) == 9
    assert est.best is min(est.candidates, key=lambda r: r.nn_rmse)
    d = relative(true, est.pose)
    assert np.hypot(d[0], d[1]) < 0.02 and abs(d[2]) < np.radians(1.0)


def test_odometry_propagation_composes_the_step() -> None:
    loc = PaperLocalizer(lane_map(), CustomIcp(), LocalizerSettings(motion="odometry"))
    prev = np.array([1.0, 2.0, np.pi / 2])
    np.testing.assert_allclose(loc.predict(prev, np.array([0.1, 0.0, 0.0])), [1.0, 2.1, np.pi / 2], atol=1e-12)
    paper = PaperLocalizer(lane_map(), CustomIcp(), LocalizerSettings())
    np.testing.assert_array_equal(paper.predict(prev, np.array([0.1, 0.0, 0.0])), prev)  # the paper: no motion model


def test_unknown_map_regions_are_skipped() -> None:
    from lanebench.features.aerial import UnknownRegions
    from lanebench.recording import MapInfo

    info = MapInfo(image=None, resolution=0.01, origin=(-1.0, -1.0), height=300, width=700)  # type: ignore[arg-type]
    mask = np.zeros((300, 700), bool)
    mask[:, 250:] = True  # everything beyond x = 1.5 m is glare
    true = np.array([1.0, 0.0, 0.0])
    src = _source(true)
    loc = PaperLocalizer(lane_map(), CustomIcp(), LocalizerSettings(), UnknownRegions(mask, info))
    est = loc.step(0, src, true)
    beyond = transform_points(true, src)[:, 0] >= 1.5
    assert est.n_skipped == int(beyond.sum()) > 0 and est.n_source == len(src) - est.n_skipped
