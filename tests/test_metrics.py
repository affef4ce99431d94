"""Metrics: frame errors in the ground-truth frame, lane flips, and ATE / RPE equal to evo's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lanebench.metrics import SuccessCriteria, ate, frame_errors, rpe, summarize
from lanebench.recording import Trajectory, write_tum


def trajectories(n: int = 80, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n)
    gt = np.column_stack([2 * np.cos(t), np.sin(t), t + np.pi / 2])
    est = gt + np.column_stack([rng.normal(0, 0.02, n), rng.normal(0, 0.02, n), rng.normal(0, 0.01, n)])
    return est, gt


def test_lateral_and_longitudinal_in_groundtruth_frame() -> None:
    gt = np.array([[0.0, 0.0, np.pi / 2]])  # facing +y: left is -x
    est = np.array([[-0.1, 0.05, np.pi / 2 + np.radians(2)]])
    df = frame_errors(est, gt, 0.3, SuccessCriteria())
    assert df.lateral_error_m[0] == pytest.approx(0.1)
    assert df.longitudinal_error_m[0] == pytest.approx(0.05)
    assert df.heading_error_deg[0] == pytest.approx(2.0)
    assert df.position_error_m[0] == pytest.approx(np.hypot(0.1, 0.05))
    assert not df.success[0]  # 0.11 m > 0.10 m


def test_lane_flip_is_a_one_lane_lateral_shift() -> None:
    gt = np.zeros((3, 3))
    est = np.array([[0.0, 0.31, 0.0], [0.0, -0.28, 0.0], [0.0, 0.05, 0.0]])
    df = frame_errors(est, gt, 0.3, SuccessCriteria())
    assert df.lane_flip.tolist() == [True, True, False]


def test_ate_and_rpe_equal_evo(tmp_path: Path) -> None:
    evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo is not installed (pip install evo)")
    from evo.tools import file_interface

    est, gt = trajectories()
    stamps = np.arange(len(est)) * 0.1
    write_tum(tmp_path / "est.tum", Trajectory.from_poses(np.arange(len(est)), stamps, est))
    write_tum(tmp_path / "gt.tum", Trajectory.from_poses(np.arange(len(gt)), stamps, gt))
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))

    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    assert ate(est, gt) == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)

    rel = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, 1, evo_metrics.Unit.frames, all_pairs=False)
    rel.process_data((ref, traj))
    rel_rot = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, 1, evo_metrics.Unit.frames, all_pairs=False)
    rel_rot.process_data((ref, traj))
    trans, rot = rpe(est, gt)
    assert trans == pytest.approx(rel.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)
    assert rot == pytest.approx(rel_rot.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-4)


def test_summary_counts_success_and_flags() -> None:
    est, gt = trajectories(n=10)
    est[3, 1] += 0.3  # one flipped frame
    table = frame_errors(est, gt, 0.3, SuccessCriteria())
    table["status"] = ["ok"] * 9 + ["bad_fit"]
    table["nn_rmse_m"] = 0.01
    table["nn_rmse_px"] = 2.0
    s = summarize(pd.DataFrame(table), est, gt, wall_time_s=2.0)
    assert s["n_frames"] == 10 and s["frames_flagged"] == 1 and s["fps"] == pytest.approx(5.0)
    assert s["success_rate"] == pytest.approx(table.success.mean()) and s["success_rate"] < 1.0
    assert s["lane_flips"] >= 1
