"""Sweep aggregation: one row per job, failed and unfinished jobs shown as such, grouping by
the swept parameters; and the sweep configs switch Hydra to multirun by themselves."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from lanebench.aggregate import aggregate_sweep
from lanebench.config import config_dir


def job(root: Path, num: int, overrides: list[str], metrics: dict | None = None, error: str | None = None) -> None:
    d = root / str(num)
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if metrics is not None:
        (d / "metrics.json").write_text(json.dumps(metrics))
    if error is not None:
        (d / "error.json").write_text(json.dumps({"status": "failed", "error": error}))


def test_aggregate_groups_and_reports_failures(tmp_path: Path) -> None:
    m = {"ate_m": 0.1, "success_rate": 0.9, "fps": 30.0, "nn_rmse_px_median": 1.0}
    job(tmp_path, 0, ["+sweep=roi", "localizer.roi_length=2.0", "seed=0"], {**m, "ate_m": 0.2})
    job(tmp_path, 1, ["+sweep=roi", "localizer.roi_length=2.0", "seed=1"], {**m, "ate_m": 0.4})
    job(tmp_path, 2, ["+sweep=roi", "localizer.roi_length=4.0", "seed=0"], m)
    job(tmp_path, 3, ["+sweep=roi", "localizer.roi_length=4.0", "seed=1"], error="config localizer.roi: size must be > 0")
    job(tmp_path, 4, ["+sweep=roi", "localizer.roi_length=6.0", "seed=0"])  # killed: no result file
    table = aggregate_sweep(tmp_path)
    assert {"runs.csv", "aggregate.csv", "aggregate.md"} <= {p.name for p in tmp_path.iterdir()}
    by_roi = {r["localizer.roi_length"]: r for r in table.to_dict("records")}
    assert by_roi["2.0"]["runs"] == 2 and by_roi["2.0"]["ate_m_mean"] == pytest.approx(0.3)
    assert by_roi["4.0"]["failed"] == 1 and "roi" in by_roi["4.0"]["error"]
    assert by_roi["6.0"]["failed"] == 1 and "no metrics.json" in by_roi["6.0"]["error"]
    runs = (tmp_path / "runs.csv").read_text()
    assert runs.count(",failed,") == 1 and runs.count(",incomplete,") == 1
    md = (tmp_path / "aggregate.md").read_text()
    assert "localizer.roi_length" in md and "sweep" not in md.split("\n")[0]


def test_aggregate_mean_median_p95_over_repeats(tmp_path: Path) -> None:
    for i, ate in enumerate([0.1, 0.2, 0.3]):
        job(tmp_path, i, ["localizer.n_initial=9", f"seed={i}", "backend=custom"], {"ate_m": ate, "fps": 10.0})
    job(tmp_path, 3, ["localizer.n_initial=1", "seed=0", "backend=custom"], {"ate_m": 1.0, "fps": 20.0})
    table = aggregate_sweep(tmp_path).set_index("localizer.n_initial")
    assert "seed" not in table.columns and "backend" not in table.columns  # seeds are repeats; backend never varied
    assert table.loc["9", "runs"] == 3
    assert table.loc["9", "ate_m_mean"] == pytest.approx(0.2) and table.loc["9", "ate_m_median"] == pytest.approx(0.2)
    assert table.loc["9", "ate_m_p95"] == pytest.approx(0.29)
    assert table.loc["1", "ate_m_mean"] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("sweep", "key"),
    [("roi", "localizer.roi_length"), ("inits", "localizer.n_initial"), ("smoke", "localizer.n_initial"), ("backend", "backend")],
)
def test_sweep_configs_switch_to_multirun(sweep: str, key: str) -> None:
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+sweep={sweep}"], return_hydra_config=True)
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
    assert key in cfg.hydra.sweeper.params
