"""Errors against ground truth, per frame and per run (the numbers the paper could not report).

Per-frame errors are expressed in the ground-truth vehicle frame (lateral = left, longitudinal
= forward). ATE is the RMSE of position error without alignment (the map frame is known), as
`evo_ape --align` off computes it; RPE uses consecutive frames as `evo_rpe --delta 1` does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from lanebench.errors import require
from lanebench.geometry import wrap_angle


@dataclass(frozen=True)
class SuccessCriteria:
    """A frame succeeds when both its position and heading errors are under these bounds."""

    position_m: float = 0.10
    heading_deg: float = 5.0
    flip_tolerance: float = 0.5  # lateral error within (1 ± this) lane widths counts as a lane flip
    false_confidence_m: float = 0.10  # an `ok` frame farther off than this is false confidence

    def validate(self) -> None:
        require(self.position_m > 0, "metrics.success.position_m", "must be > 0")
        require(self.heading_deg > 0, "metrics.success.heading_deg", "must be > 0")
        require(0 < self.flip_tolerance < 1, "metrics.success.flip_tolerance", "must be in (0, 1)")
        require(self.false_confidence_m > 0, "metrics.success.false_confidence_m", "must be > 0")


def frame_errors(est: np.ndarray, gt: np.ndarray, lane_width: float | None, criteria: SuccessCriteria) -> pd.DataFrame:
    """Per-frame error table of Nx3 estimated poses against Nx3 true poses."""
    d = est[:, :2] - gt[:, :2]
    c, s = np.cos(gt[:, 2]), np.sin(gt[:, 2])
    longitudinal = c * d[:, 0] + s * d[:, 1]
    lateral = -s * d[:, 0] + c * d[:, 1]
    heading = np.degrees(wrap_angle(est[:, 2] - gt[:, 2]))
    position = np.hypot(d[:, 0], d[:, 1])
    df = pd.DataFrame(
        {
            "position_error_m": position,
            "lateral_error_m": lateral,
            "longitudinal_error_m": longitudinal,
            "heading_error_deg": heading,
        }
    )
    df["success"] = (position < criteria.position_m) & (np.abs(heading) < criteria.heading_deg)
    if lane_width:
        df["lane_flip"] = np.abs(np.abs(lateral) - lane_width) < criteria.flip_tolerance * lane_width
    else:
        df["lane_flip"] = False
    return df


def _se2(p: np.ndarray) -> np.ndarray:
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    m = np.zeros((len(p), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
    m[:, 0, 2], m[:, 1, 2], m[:, 2, 2] = p[:, 0], p[:, 1], 1.0
    return m


def ate(est: np.ndarray, gt: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of position error, no alignment (metres)."""
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - gt[:, :2]) ** 2, axis=1))))


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> tuple[float, float]:
    """Relative pose error over `delta` frames: (translation RMSE m, rotation RMSE deg)."""
    if len(est) <= delta:
        return float("nan"), float("nan")
    p, q = _se2(est), _se2(gt)
    rel_p = np.linalg.inv(p[:-delta]) @ p[delta:]
    rel_q = np.linalg.inv(q[:-delta]) @ q[delta:]
    e = np.linalg.inv(rel_q) @ rel_p
    trans = np.hypot(e[:, 0, 2], e[:, 1, 2])
    rot = np.degrees(np.arctan2(e[:, 1, 0], e[:, 0, 0]))
    return float(np.sqrt(np.mean(trans**2))), float(np.sqrt(np.mean(rot**2)))


def _p95(x: pd.Series) -> float:
    return float(np.percentile(np.abs(x), 95)) if len(x) else float("nan")


def nees(est: np.ndarray, gt: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared per frame (x, y, yaw): chi-square with 3 dof when the covariance is honest."""
    e = est - gt
    e[:, 2] = wrap_angle(e[:, 2])
    out = np.full(len(e), np.nan)
    good = np.all(np.isfinite(cov.reshape(len(cov), -1)), axis=1)
    if good.any():
        out[good] = np.einsum("ni,ni->n", e[good], np.linalg.solve(cov[good], e[good][..., None])[..., 0])
    return out


def mount_errors(table: pd.DataFrame, rec: Any) -> dict[str, float]:
    """Median |error| of the estimated camera pitch / roll offsets against the generator's truth, when both exist."""
    truth_files = rec.extra.get("truth")
    path = truth_files.get("mount_wobble") if isinstance(truth_files, dict) else None
    if path is None or "pitch_offset_deg" not in table or not (rec.root / path).is_file():
        return {}
    truth = pd.read_csv(rec.root / path).iloc[: len(table)]
    out = {}
    for axis in ("pitch", "roll"):
        err = table[f"{axis}_offset_deg"].to_numpy() - truth[f"{axis}_offset_deg"].to_numpy()
        out[f"{axis}_error_deg_median"] = float(np.nanmedian(np.abs(err)))
    return out


FIX_STATUSES = ("ok", "degenerate")  # the localizer claims a pose


def first_fix(table: pd.DataFrame) -> dict[str, float | int]:
    """Time to first fix: the first frame whose status claims a pose (frames from the start and seconds;
    -1 / NaN when none does), and, with ground truth, whether that pose was within the success bounds."""
    fixed = table["status"].isin(FIX_STATUSES).to_numpy()
    if not fixed.any():
        return {"first_fix_frame": -1, "first_fix_s": float("nan")}
    i = int(np.argmax(fixed))
    stamps = table["timestamp"] if "timestamp" in table else pd.Series(np.full(len(table), np.nan))
    out: dict[str, float | int] = {"first_fix_frame": i, "first_fix_s": float(stamps.iloc[i] - stamps.iloc[0])}
    if "success" in table:
        out["first_fix_correct"] = int(bool(table["success"].iloc[i]))
    return out


def summarize(
    table: pd.DataFrame, est: np.ndarray, gt: np.ndarray | None, wall_time_s: float, criteria: SuccessCriteria | None = None
) -> dict[str, float | int]:
    """Run summary (metrics.json) from the per-frame table; ground-truth entries only when known."""
    criteria = criteria or SuccessCriteria()
    n = len(table)
    out: dict[str, float | int] = {
        "n_frames": n,
        "frames_ok": int((table["status"] == "ok").sum()),
        "frames_flagged": int((table["status"] != "ok").sum()),
        **{f"frames_{k}": int(v) for k, v in table["status"].value_counts().items() if k != "ok"},
        "nn_rmse_m_mean": float(table["nn_rmse_m"].mean()),
        "nn_rmse_m_median": float(table["nn_rmse_m"].median()),
        "nn_rmse_px_mean": float(table["nn_rmse_px"].mean()),
        "nn_rmse_px_median": float(table["nn_rmse_px"].median()),
        "nn_rmse_px_p95": float(table["nn_rmse_px"].quantile(0.95)),
        "fps": float(n / wall_time_s) if wall_time_s > 0 else float("nan"),
        "wall_time_s": float(wall_time_s),
    }
    out.update(first_fix(table))
    for col in [c for c in table.columns if c.startswith("time_") and c.endswith("_ms")]:
        out[f"{col[:-3]}_ms_mean"] = float(table[col].mean())
    if gt is not None:
        trans, rot = rpe(est, gt)
        out.update(
            {
                "ate_m": ate(est, gt),
                "rpe_trans_m": trans,
                "rpe_rot_deg": rot,
                "success_rate": float(table["success"].mean()),
                "lane_flips": int(table["lane_flip"].sum()),
                "lane_flip_rate": float(table["lane_flip"].mean()),
                "position_error_m_median": float(table["position_error_m"].median()),
                "position_error_m_p95": _p95(table["position_error_m"]),
                "lateral_error_m_median": float(table["lateral_error_m"].abs().median()),
                "lateral_error_m_p95": _p95(table["lateral_error_m"]),
                "longitudinal_error_m_median": float(table["longitudinal_error_m"].abs().median()),
                "heading_error_deg_median": float(table["heading_error_deg"].abs().median()),
                "heading_error_deg_p95": _p95(table["heading_error_deg"]),
                "first_failure_frame": int(np.argmin(table["success"].to_numpy())) if not table["success"].all() else -1,
                "false_confidence_rate": float(
                    ((table["status"] == "ok") & (table["position_error_m"] > criteria.false_confidence_m)).mean()
                ),
            }
        )
        if "cov_xx" in table:
            from lanebench.localizers.base import covariance_from_columns

            e = nees(est, gt, covariance_from_columns(table))
            out.update(
                {
                    "nees_mean": float(np.nanmean(e)) if np.isfinite(e).any() else float("nan"),
                    "nees_median": float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan"),
                }
            )
    return out
