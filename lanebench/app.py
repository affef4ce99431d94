"""Wire the pipeline stages from a Hydra config and run one recording end to end.

recording -> BEV + onboard features -> the configured localizer (paper, robust or pf, one `update` per
frame) -> metrics against ground truth -> per-frame CSV, metrics.json, TUM, .rrd.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig
from tqdm import tqdm

from lanebench.errors import ConfigError, require
from lanebench.frame_cache import LIMIT_MB, FrameCache
from lanebench.geometry import compose, relative, transform_points
from lanebench.localizers import Estimate, FrameInput
from lanebench.metrics import SuccessCriteria, frame_errors, mount_errors, summarize
from lanebench.pipeline import build_pipeline
from lanebench.recording import Recording, Trajectory, write_tum
from lanebench.scale import KNOBS, format_derived


@dataclass
class RunOutputs:
    """Where one run's results went, and its summary."""

    directory: Path
    summary: dict[str, Any]
    table: pd.DataFrame


def atomic_write_text(path: Path, text: str) -> None:
    """Write a file so that readers never see it half-written (temp file, then rename)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class PartialTable:
    """Per-frame rows appended and flushed as they are made (the table of an interrupted run)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = path.open("w", newline="")
        self._writer: csv.DictWriter | None = None

    def append(self, row: dict[str, Any]) -> None:
        if self._writer is None:
            self._writer = csv.DictWriter(self._fh, fieldnames=list(row))
            self._writer.writeheader()
        self._writer.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def initial_pose(rec: Recording, cfg: DictConfig, starts_globally: bool = False) -> np.ndarray | None:
    """First frame's starting pose: explicit, the recording's, or ground truth, then perturbed; None (a
    global start) for `init: global`, or when the recording gives no pose and the localizer can start globally."""
    source = cfg.init
    if source == "global" or (
        starts_globally and cfg.initial_pose is None and rec.initial_pose is None and rec.groundtruth is None
    ):
        require(starts_globally, "localizer.init", "global needs a localizer that can search the map (localizer=robust or pf)")
        return None
    if cfg.initial_pose is not None:
        pose = np.array(list(cfg.initial_pose), dtype=np.float64)
        require(pose.shape == (3,) and bool(np.isfinite(pose).all()), "localizer.initial_pose", "must be [x, y, yaw], finite")
        origin = "localizer.initial_pose"
    elif source == "groundtruth" or (source == "recording" and rec.initial_pose is None and rec.groundtruth is not None):
        require(rec.groundtruth is not None, "localizer.init", f"{rec.root} has no groundtruth.csv to start from")
        pose = rec.groundtruth.pose(0)
        origin = f"{rec.root}/groundtruth.csv frame 0"
    elif source == "recording":
        if rec.initial_pose is None:
            raise ConfigError(
                "localizer.initial_pose",
                f"{rec.root}/dataset.yaml has no initial_pose and no ground truth: pass localizer.initial_pose=[x,y,yaw]",
            )
        pose = rec.initial_pose
        origin = f"{rec.root}/dataset.yaml initial_pose"
    else:
        raise ConfigError("localizer.init", f"must be 'recording' or 'groundtruth', got {source!r}")
    perturbation = np.array(list(cfg.init_perturbation), dtype=np.float64)
    require(
        perturbation.shape == (3,) and bool(np.isfinite(perturbation).all()),
        "localizer.init_perturbation",
        "must be [forward_m, left_m, yaw_deg], finite",
    )
    start = compose(pose, perturbation * np.array([1.0, 1.0, np.pi / 180]))
    x_min, x_max, y_min, y_max = rec.map_info.extent
    require(
        x_min <= start[0] <= x_max and y_min <= start[1] <= y_max,
        "localizer.initial_pose",
        f"the start ({start[0]:.3f}, {start[1]:.3f}) from {origin} lies outside the map "
        f"[{x_min:.3f}, {x_max:.3f}] x [{y_min:.3f}, {y_max:.3f}] m of {rec.map_info.image}",
    )
    return start


def _frame_row(
    est: Estimate, timestamp: float, map_res: float, columns: tuple[str, ...], times: dict[str, float]
) -> dict[str, Any]:
    """One per_frame.csv row: the shared pose fields, the method's own numbers (fixed columns), timings."""
    rmse = est.numbers.get("nn_rmse_m", np.nan)
    return {
        "frame": est.frame,
        "timestamp": timestamp,
        "x": est.pose[0],
        "y": est.pose[1],
        "yaw": est.pose[2],
        "pred_x": est.predicted[0],
        "pred_y": est.predicted[1],
        "pred_yaw": est.predicted[2],
        "status": est.status,
        **{k: est.numbers.get(k, np.nan) for k in columns},
        "nn_rmse_px": rmse / map_res,
        **{f"time_{k}_ms": v * 1e3 for k, v in times.items()},
    }


def _odometry_step(rec: Recording, i: int) -> np.ndarray | None:
    """Odometry increment from frame i - 1 to i in the vehicle frame of i - 1 (None: no odometry, or frame 0)."""
    if rec.odometry is None or i == 0:
        return None
    return relative(rec.odometry.pose(i - 1), rec.odometry.pose(i))


def frame_cache(cfg: DictConfig, rec: Recording, n_frames: int, in_sweep: bool) -> FrameCache | None:
    """The cache of the first `n_frames` decoded frames `dataset.frame_cache` asks for (auto: in a sweep, whose
    jobs share it), or None."""
    wanted, directory = cfg.get("frame_cache", "auto"), cfg.get("cache_dir")
    if not directory or not (wanted is True or (wanted == "auto" and in_sweep)):
        return None
    k = rec.camera.intrinsics
    limit = float(cfg.get("frame_cache_mb", LIMIT_MB))
    return FrameCache.of(Path(str(directory)).expanduser() / "frames", rec.frame_paths[:n_frames], k.height, k.width, limit)


def run(cfg: DictConfig, out_dir: Path, *, fingerprint: str = "", in_sweep: bool = False) -> RunOutputs:
    """Localize the configured recording; write per_frame.csv, metrics.json, TUM files, run.rrd.

    metrics.json is written last and atomically: its presence means the run is complete. `in_sweep`: one job
    of a multirun (`dataset.frame_cache=auto` shares the decoded frames with the other jobs).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    pipe = build_pipeline(cfg, progress=bool(cfg.logging.progress))
    rec, extractor, aerial, criteria, scale = pipe.recording, pipe.extractor, pipe.aerial, pipe.criteria, pipe.scale
    if any(v != k.tape for k in KNOBS if (v := pipe.derived.get(k.key)) is not None):  # only a scale other than the tape's
        print(format_derived(pipe.road_scale, pipe.derived), flush=True)
    n_frames = len(rec) if cfg.dataset.max_frames is None else min(len(rec), int(cfg.dataset.max_frames))
    require(n_frames >= 1, "dataset.max_frames", "must be >= 1")
    localizer = pipe.make_localizer()
    localizer.start(initial_pose(rec, cfg.localizer, getattr(localizer, "starts_globally", False)))

    logger = None
    if cfg.logging.rerun:
        from lanebench.rerun_log import RunLogger

        logger = RunLogger(
            out_dir / "run.rrd",
            map_cloud_world=aerial.points,
            map_image_bgr=pipe.map_bgr if cfg.logging.map_image else None,
            map_extent=rec.map_info.extent,
            recording_name=rec.name,
            jpeg_quality=int(cfg.logging.jpeg_quality),
            image_every=int(cfg.logging.image_every),
            bev_spec=extractor.bev.spec,
        )

    rows: list[dict[str, Any]] = []
    partial = PartialTable(out_dir / "per_frame.partial.csv")  # finished frames survive an interruption
    # fps, everywhere (progress bar, summary, metrics.json): frames / wall-clock seconds of this loop, from before
    # the first frame is read to after the last one is logged; set-up before it and the summary after it excluded.
    # smoothing=0 makes the bar show that same running average, not a recent rate.
    start = time.perf_counter()
    bar = tqdm(
        range(n_frames), desc=f"localizing {rec.name}", unit="frame", disable=not cfg.logging.progress, leave=False, smoothing=0
    )
    # None: unreadable, truncated or wrongly sized (warned; dataset.strict=true raises)
    images = rec.prefetched(n_frames, cache=frame_cache(cfg.dataset, rec, n_frames, in_sweep))
    try:
        for i, image in zip(bar, images, strict=True):
            t0 = time.perf_counter()
            readable = image is not None
            image = image if readable else rec.blank_image()
            feats = extractor.extract(image)
            frame = FrameInput(i, float(rec.timestamps[i]), feats if readable else None, _odometry_step(rec, i))
            est = localizer.update(frame)  # an unreadable frame keeps the prediction, status 'unreadable'
            times = {
                "bev": feats.time_bev_s,
                "extract": feats.time_extract_s,
                "register": est.register_time_s,
                "total": time.perf_counter() - t0,
            }
            row = _frame_row(est, float(rec.timestamps[i]), rec.map_info.resolution, localizer.columns, times)
            partial.append(row)
            rows.append(row)
            if logger is not None:
                _log_frame(logger, rec, i, image, feats, est, row, criteria)
            if np.isfinite(row["nn_rmse_px"]):
                bar.set_postfix(rmse_px=f"{row['nn_rmse_px']:.1f}", status=est.status)
    finally:  # an interrupted run keeps its recording and table up to the last finished frame
        images.close()  # stops the reader thread
        if logger is not None:
            logger.close()
        partial.close()
    wall = time.perf_counter() - start

    table = pd.DataFrame(rows)
    est_poses = table[["x", "y", "yaw"]].to_numpy()
    gt_poses = rec.groundtruth.poses[:n_frames] if rec.groundtruth is not None else None
    if gt_poses is not None:
        lw = rec.lane_width or cfg.extractor.lane_width
        table = pd.concat([table, frame_errors(est_poses, gt_poses, lw, criteria)], axis=1)
    summary = summarize(table, est_poses, gt_poses, wall, criteria)
    summary.update(mount_errors(table, rec))
    summary.update(
        {
            "recording": rec.name,
            "localizer": localizer.name,
            **localizer.summary(),
            "backend": str(cfg.backend.name) if localizer.name == "paper" else "likelihood field",
            "scale": float(scale),
            "road_scale": pipe.road_scale.summary(pipe.derived),
            "n_map_points": len(aerial.points),
            "config_fingerprint": fingerprint,
        }
    )

    frames = np.arange(n_frames)
    stamps = rec.timestamps[:n_frames]
    write_tum(out_dir / "trajectory.tum", Trajectory.from_poses(frames, stamps, est_poses))
    if gt_poses is not None:
        write_tum(out_dir / "groundtruth.tum", Trajectory.from_poses(frames, stamps, gt_poses))
    atomic_write_text(out_dir / "per_frame.csv", table.to_csv(index=False))
    atomic_write_text(out_dir / "metrics.json", json.dumps(summary, indent=2))
    partial.path.unlink(missing_ok=True)
    return RunOutputs(out_dir, summary, table)


VIEWER_NUMBERS = (
    *("fitness", "innovation_nis", "degeneracy", "pitch_offset_deg", "roll_offset_deg", "n_candidates"),
    *("n_particles", "ess", "mode_share", "n_hypotheses", "best_probability"),
)


def _log_frame(
    logger: Any,
    rec: Recording,
    i: int,
    image: np.ndarray,
    feats: Any,
    est: Estimate,
    row: dict[str, Any],
    criteria: SuccessCriteria,
) -> None:
    from lanebench.rerun_log import FrameLog

    gt = rec.groundtruth.pose(i) if rec.groundtruth is not None else None
    scalars = {k: float(v) for k, v in row.items() if k.startswith(("nn_rmse", "time_", "fitness")) and v == v}
    flags = {}
    if gt is not None:  # failed = misses the success bounds; lane_flip needs the recording's lane width
        errors = frame_errors(est.pose[None], gt[None], rec.lane_width, criteria).iloc[0]
        scalars.update({k: float(errors[k]) for k in ("position_error_m", "lateral_error_m", "heading_error_deg")})
        flags = {"failed": not bool(errors["success"]), "lane_flip": bool(errors["lane_flip"])}
    src = est.view.source_vehicle
    text = {"localizer status": est.status}
    text.update({k: f"{est.numbers[k]:.3g}" for k in VIEWER_NUMBERS if k in est.numbers and est.numbers[k] == est.numbers[k]})
    logger.log_frame(
        FrameLog(
            frame=i,
            timestamp=float(rec.timestamps[i]),
            image_bgr=image,
            bev_bgr=feats.bev,
            lane_mask=feats.mask,
            source_vehicle=src,
            aligned_world=transform_points(est.pose, src) if len(src) else src,
            roi_world=est.view.roi_world,
            roi_polygon=est.view.roi_polygon,
            initial_guesses=est.view.initial_guesses,
            estimate=est.pose,
            groundtruth=gt,
            scalars=scalars,
            flags=flags,
            status=est.status,  # statuses outside the viewer's palette (the paper's reasons) show as flagged
            covariance=est.covariance,
            particles=est.view.particles,
            hypotheses=est.view.hypotheses,
            hypothesis_weights=est.view.hypothesis_weights,
            text=text,
        )
    )


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable summary lines printed after a run."""
    keys = [
        ("recording", "{}"),
        ("localizer", "{}"),
        ("motion", "{}"),
        ("n_frames", "{}"),
        ("frames_flagged", "{}"),
        ("success_rate", "{:.1%}"),
        ("ate_m", "{:.4f} m"),
        ("rpe_trans_m", "{:.4f} m"),
        ("lateral_error_m_median", "{:.4f} m"),
        ("heading_error_deg_median", "{:.2f} deg"),
        ("lane_flips", "{}"),
        ("first_fix_frame", "{}"),
        ("first_fix_s", "{:.2f} s"),
        ("recoveries", "{}"),
        ("false_confidence_rate", "{:.1%}"),
        ("nees_mean", "{:.2f}"),
        ("pitch_error_deg_median", "{:.3f} deg"),
        ("nn_rmse_px_median", "{:.2f} px"),
        ("particles_median", "{:.0f}"),
        ("injected_particles", "{}"),
        ("fps", "{:.1f}"),
    ]
    return "\n".join(f"  {k:26s} {fmt.format(summary[k])}" for k, fmt in keys if k in summary)
