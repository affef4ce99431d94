"""Aggregate a Hydra multirun: every job's metrics.json (or error.json) into pandas tables.

`on_multirun_end` runs once in the launching process (whatever the launcher), so the table is
built by reading each job's result files back from the sweep directory. Failed jobs appear as
failed with their error; jobs without results appear as incomplete; either makes the sweep's exit
status 1. Each row also shows its health (frames flagged, success rate), not only whether it ran.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

REPEAT_KEYS = ("seed", "dataset.world.seed")  # varied to repeat a run: aggregated over, not grouped by

SUMMARY_METRICS = (
    "n_frames",
    "frames_flagged",
    "nn_rmse_px_median",
    "ate_m",
    "lateral_error_m_median",
    "heading_error_deg_median",
    "success_rate",
    "fps",
)


def _parse_value(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def read_job(job_dir: Path) -> dict[str, Any]:
    """One row: the job's overrides, its status and its metrics."""
    overrides = yaml.safe_load((job_dir / ".hydra" / "overrides.yaml").read_text()) or []
    row: dict[str, Any] = {"job": job_dir.name}
    for item in overrides:
        key, _, value = str(item).lstrip("+~").partition("=")
        if not key.startswith("hydra.") and key != "sweep":
            row[key] = _parse_value(value)
    metrics, error = job_dir / "metrics.json", job_dir / "error.json"
    if metrics.is_file():
        row.update(status="ok", error="")
        row.update(json.loads(metrics.read_text()))
    elif error.is_file():
        row.update(status="failed", error=json.loads(error.read_text()).get("error", ""))
    else:
        row.update(status="incomplete", error="no metrics.json (killed or still running)")
    return row


def collect(sweep_dir: Path) -> tuple[pd.DataFrame, list[str]]:
    """(one row per job, the parameters that vary across jobs; seeds count as repeats)."""
    jobs = sorted((p.parent.parent for p in sweep_dir.glob("**/.hydra/overrides.yaml")), key=lambda p: (len(p.name), p.name))
    runs = pd.DataFrame([read_job(j) for j in jobs])
    if runs.empty:
        return runs, []
    keys = _override_keys(jobs)
    overrides = [c for c in runs.columns if c in keys and c not in REPEAT_KEYS]
    swept = [c for c in overrides if runs[c].astype(str).nunique() > 1] or overrides
    return runs, swept


def _override_keys(jobs: list[Path]) -> set[str]:
    keys: set[str] = set()
    for j in jobs:
        for item in yaml.safe_load((j / ".hydra" / "overrides.yaml").read_text()) or []:
            key = str(item).lstrip("+~").partition("=")[0]
            if not key.startswith("hydra.") and key != "sweep":
                keys.add(key)
    return keys


def summarize_runs(runs: pd.DataFrame, swept: list[str]) -> pd.DataFrame:
    """Per combination of swept parameters: run counts and mean / median / p95 of key metrics
    (just the value when every combination has a single run)."""
    if runs.empty:
        return runs
    keys = swept or ["status"]
    table = runs.copy()
    for k in keys:
        table[k] = table[k].astype(str)
    groups = table.groupby(keys, sort=False, dropna=False)
    out = groups.agg(runs=("job", "size"), failed=("status", lambda s: int((s != "ok").sum())))
    single = bool((out["runs"] == 1).all())
    for metric in SUMMARY_METRICS:
        if metric not in table.columns:
            continue
        col = pd.to_numeric(table[metric], errors="coerce")
        by = col.groupby([table[k] for k in keys], sort=False, dropna=False)
        if single:
            out[metric] = by.first()
            continue
        out[f"{metric}_mean"] = by.mean()
        out[f"{metric}_median"] = by.median()
        out[f"{metric}_p95"] = by.quantile(0.95)
    errors = table[table["status"] != "ok"].groupby(keys, sort=False, dropna=False)["error"].first()
    out["error"] = errors.reindex(out.index).fillna("")
    return out.reset_index()


def aggregate_sweep(sweep_dir: Path) -> pd.DataFrame:
    """Write runs.csv, aggregate.csv and aggregate.md into the sweep directory; return the table."""
    runs, swept = collect(sweep_dir)
    table = summarize_runs(runs, swept)
    runs.to_csv(sweep_dir / "runs.csv", index=False)
    table.to_csv(sweep_dir / "aggregate.csv", index=False)
    (sweep_dir / "aggregate.md").write_text(table.to_markdown(index=False, floatfmt=".4g") + "\n")
    return table


class AggregateCallback(Callback):
    """Hydra callback: after a multirun, aggregate all jobs and print the Markdown table."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if not sweep_dir.is_dir():
            return
        table = aggregate_sweep(sweep_dir)
        with pd.option_context("display.width", 200):
            print(f"\nlanebench sweep: {sweep_dir} ({len(table)} rows; aggregate.csv, aggregate.md, runs.csv)")
            print(table.to_markdown(index=False, floatfmt=".4g") if not table.empty else "no runs found")
        failed = int(table["failed"].sum()) if not table.empty else 0
        if failed:
            total = int(table["runs"].sum())
            print(f"lanebench sweep: {failed} of {total} jobs failed (their errors are in runs.csv)", file=sys.stderr)
            sys.exit(1)
