"""Cross-checks of every ICP backend on identical synthetic problems, plus their config errors.

Tolerances (stated here, asserted below), on 3 m ROIs of a crossing of two curved lane roads, 1000
source points with 4 mm noise and 5 % clutter, starts 4 cm / 3 degrees off, the shipped configs with 100
iterations and a 10 cm max correspondence distance (pinned here, so retuning the defaults keeps the check):
- recovery: every backend ends within 2 cm and 1 degree of the truth, fitness > 0.95, NN RMSE < 5 cm;
- agreement from the same start: the exact point-to-point backends (custom kdtree, Open3D, small_gicp
  ICP and GICP) within 1 mm / 0.05 degrees of each other; custom with the raster lookup within 1 cm /
  0.3 degrees of them; KISS-ICP (robust kernel, voxel map) within 2 cm / 1 degree of them; all NN RMSEs
  within 5 mm of each other (custom's robust / trimmed variants optimise another objective: only
  their recovery is checked);
- outside the basin: never NaN; a start whose result is more than 10 cm off says so (not converged,
  NN RMSE > 10 cm or fitness < 0.8); with no map point in reach: not converged, fitness 0.
A backend whose library fails to import is skipped with the import error as the reason.
"""

from __future__ import annotations

import importlib
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from lanebench.errors import ConfigError
from lanebench.geometry import compose, transform_points
from lanebench.registration import Registration, RegistrationResult, make_backend
from lanebench.registration.nearest import KdTree
from lanebench.registration.problems import Problem, ProblemSpec, make_problem, perturbed_start, pose_error

CONF = Path(__file__).resolve().parent.parent / "conf" / "backend"
RES = 0.005
SPEC = ProblemSpec(n_source=1000, roi=3.0, map_resolution=RES, crossing=True)
SEEDS = (0, 1, 2)

# variant -> (config file, overrides)
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "custom": ("custom", {}),
    "custom_kdtree": ("custom", {"nearest": "kdtree"}),
    "custom_huber": ("custom", {"robust": "huber"}),
    "custom_cauchy": ("custom", {"robust": "cauchy"}),
    "custom_trim": ("custom", {"trim_ratio": 0.9}),
    "open3d": ("open3d", {}),
    "kiss_icp": ("kiss_icp", {}),
    "small_gicp": ("small_gicp", {}),
    "small_gicp_gicp": ("small_gicp", {"registration_type": "GICP"}),
}
EXACT_P2P = ("custom_kdtree", "open3d", "small_gicp", "small_gicp_gicp")
LIBRARY = {"open3d": ("open3d", "open3d"), "kiss_icp": ("kiss_icp", "kiss-icp"), "small_gicp": ("small_gicp", "small_gicp")}


def config(file: str, **overrides: Any) -> dict[str, Any]:
    """conf/backend/<file>.yaml with the cross-check's own settings (100 iterations, 10 cm reach) and overrides."""
    cfg = yaml.safe_load((CONF / f"{file}.yaml").read_text())
    return {**cfg, "max_iterations": 100, "max_correspondence_distance": 0.10, **overrides}


@cache
def import_failure(file: str) -> str | None:
    """Why the library behind a config file does not import (None if it does)."""
    if file not in LIBRARY:
        return None
    try:
        importlib.import_module(LIBRARY[file][0])
    except Exception as err:  # a missing system library surfaces as ImportError or OSError
        return f"{LIBRARY[file][1]} failed to import: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
    return None


@cache
def backend(variant: str) -> Registration:
    """One backend instance per variant for the whole module (KISS-ICP fixes its threads per process)."""
    file, overrides = VARIANTS[variant]
    reason = import_failure(file)
    if reason:
        pytest.skip(reason)
    return make_backend(config(file, **overrides), RES)


@cache
def problem(seed: int) -> Problem:
    return make_problem(SPEC, seed)


@cache
def in_basin(variant: str, seed: int) -> RegistrationResult:
    """The result of `variant` on problem `seed` from its 4 cm / 3 degree start."""
    p = problem(seed)
    b = backend(variant)
    b.set_target(p.target)
    return b.register(p.source, perturbed_start(p, seed, xy=0.04, yaw=np.radians(3.0))[None])[0]


def available(variants: tuple[str, ...] | list[str]) -> list[str]:
    """The variants whose library imports."""
    return [v for v in variants if import_failure(VARIANTS[v][0]) is None]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_recovers_known_transform(variant: str, seed: int) -> None:
    res = in_basin(variant, seed)
    pos, yaw = pose_error(res.pose, problem(seed).true_pose)
    assert np.all(np.isfinite(res.transformation))
    assert pos < 0.02 and yaw < np.radians(1.0), (pos, np.degrees(yaw))
    assert res.fitness > 0.95 and res.nn_rmse < 0.05
    assert res.time_s > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_backends_agree_from_the_same_start(seed: int) -> None:
    exact = available(EXACT_P2P)
    if len(exact) < 2:
        pytest.skip("fewer than two exact point-to-point backends import")
    poses = {v: in_basin(v, seed).pose for v in available(["custom", *EXACT_P2P, "kiss_icp"])}
    rmses = [in_basin(v, seed).nn_rmse for v in poses]

    def apart(a: str, b: str) -> tuple[float, float]:
        return pose_error(poses[a], poses[b])

    for a in exact:
        for b in exact:
            pos, yaw = apart(a, b)
            assert pos < 0.001 and yaw < np.radians(0.05), (a, b, pos, np.degrees(yaw))
    pos, yaw = apart("custom", exact[0])
    assert pos < 0.01 and yaw < np.radians(0.3), (pos, np.degrees(yaw))
    for v in poses:
        pos, yaw = apart(v, exact[0])
        assert pos < 0.02 and yaw < np.radians(1.0), (v, pos, np.degrees(yaw))
    assert max(rmses) - min(rmses) < 0.005


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_far_starts_fail_honestly(variant: str) -> None:
    b = backend(variant)
    for seed in (0, 1):
        p = problem(seed)
        b.set_target(p.target)
        offsets = ([0.0, 0.6, np.radians(60)], [0.3, -0.5, np.radians(-120)])
        starts = np.array([compose(p.true_pose, np.array(o)) for o in offsets])
        nowhere = compose(p.true_pose, np.array([0.0, 3.0, 0.0]))  # no map point within reach
        results = b.register(p.source, np.vstack([starts, nowhere]))
        assert len(results) == 3
        for res in results:
            numbers = [res.nn_rmse, res.inlier_rmse if res.fitness > 0 else 0.0, res.fitness, res.time_s]
            assert np.all(np.isfinite(res.transformation)) and np.all(np.isfinite(numbers))
            if pose_error(res.pose, p.true_pose)[0] > 0.1:
                assert not res.converged or res.nn_rmse > 0.1 or res.fitness < 0.8, res
        assert not results[-1].converged and results[-1].fitness == 0.0


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_scores_match_an_exact_kdtree(variant: str) -> None:
    res = in_basin(variant, 0)
    p = problem(0)
    d, _ = KdTree(p.target).query(transform_points(res.pose, p.source))
    assert res.nn_rmse == pytest.approx(np.sqrt(np.mean(d**2)), abs=0.002)
    assert res.fitness == pytest.approx(np.mean(d < 0.10), abs=0.02)


@pytest.mark.parametrize("variant", ["custom", "open3d", "kiss_icp", "small_gicp"])
def test_batch_of_starts_equals_single_runs(variant: str) -> None:
    b = backend(variant)
    p = problem(1)
    b.set_target(p.target)
    starts = np.array([perturbed_start(p, s, xy=0.04, yaw=np.radians(3.0)) for s in range(3)])
    batch = b.register(p.source, starts)
    for start, res in zip(starts, batch, strict=True):
        single = b.register(p.source, start[None])[0]
        np.testing.assert_allclose(single.pose, res.pose, atol=1e-6)
        assert single.iterations == res.iterations and single.converged == res.converged


def test_custom_reuses_the_lookup_while_the_roi_is_unchanged() -> None:
    b = backend("custom")
    p0, p1 = problem(0), problem(1)
    b.set_target(p0.target)
    index = b.index  # type: ignore[attr-defined]
    b.set_target(p0.target.copy())
    assert b.index is index  # type: ignore[attr-defined]
    b.set_target(p1.target)
    assert b.index is not index  # type: ignore[attr-defined]


@pytest.mark.parametrize("kind", ["PLANE_ICP", "plane_icp"])
def test_point_to_plane_small_gicp_is_a_one_line_config_error(kind: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_backend(config("small_gicp", registration_type=kind), RES)
    assert "\n" not in str(err.value) and "point-to-plane" in str(err.value)
    assert err.value.key == "backend.registration_type"


def test_unknown_backend_is_a_one_line_config_error() -> None:
    with pytest.raises(ConfigError) as err:
        make_backend(config("custom", name="libpointmatcher"), RES)
    assert "\n" not in str(err.value) and "libpointmatcher" in str(err.value) and "small_gicp" in str(err.value)


BAD_CUSTOM = [
    ({"nearest": "octree"}, "backend.nearest"),
    ({"robust": "tukey"}, "backend.robust"),
    ({"trim_ratio": 0}, "backend.trim_ratio"),
]


@pytest.mark.parametrize(("override", "key"), BAD_CUSTOM)
def test_bad_custom_values_are_config_errors(override: dict[str, Any], key: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_backend(config("custom", **override), RES)
    assert err.value.key == key and "\n" not in str(err.value)


@pytest.mark.parametrize("file", ["open3d", "kiss_icp", "small_gicp"])
def test_missing_library_names_the_package(file: str, monkeypatch: pytest.MonkeyPatch) -> None:
    module, package = LIBRARY[file]
    for name in [m for m in sys.modules if m == module or m.startswith(module + ".")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)  # makes `import module` raise ImportError
    with pytest.raises(ConfigError) as err:
        make_backend(config(file), RES)
    assert "\n" not in str(err.value) and f"pip install {package}" in str(err.value)


def test_kiss_icp_refuses_to_switch_threads_in_one_process() -> None:
    backend("kiss_icp")  # the first KISS-ICP use fixes the process's thread count
    from lanebench.registration.kiss_icp_backend import _PROCESS_THREADS

    other = _PROCESS_THREADS[0] + 1
    with pytest.raises(ConfigError) as err:
        make_backend(config("kiss_icp", threads=other), RES)
    assert err.value.key == "backend.threads" and "new process" in str(err.value)


@pytest.mark.parametrize("file", ["custom", "open3d", "kiss_icp", "small_gicp"])
def test_config_files_mirror_the_shared_keys(file: str) -> None:
    cfg = yaml.safe_load((CONF / f"{file}.yaml").read_text())
    shared = {"name", "max_iterations", "max_correspondence_distance", "translation_tolerance", "rotation_tolerance"}
    shared |= {"nearest", "cell"}
    assert shared <= set(cfg) and cfg["name"] == file
    if import_failure(file) is None:
        assert make_backend(cfg, RES).name == file
