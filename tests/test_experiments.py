"""Every experiment runs end to end with --smoke and writes its tables and figures (tiny cached recordings)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pandas as pd
import pytest

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"

EXPECTED = {
    "first_frame": [
        "first_frame.csv",
        "first_frame_summary.csv",
        "first_frame_summary.md",
        "first_frame_selection.csv",
        "first_frame_selection.png",
        "first_frame_distribution.png",
        "first_frame_alignment_oval.csv",
        "first_frame_alignment_oval.png",
    ],
    "tracking": [
        "tracking_oval.csv",
        "tracking_summary.csv",
        "tracking_summary.md",
        "tracking_errors_oval.png",
        "tracking_map_oval.png",
    ],
    "basin": ["basin_starts.csv", "basin.csv", "basin.md", "basin_summary.csv", "basin.png", "paper_axes.csv", "paper_axes.md"],
    "conditions": ["conditions.csv", "conditions.md", "conditions.png"],
    "robust": ["robust.csv", "robust.md", "robust_ablation.csv", "robust_ablation.md", "pf_ablation.md", "robust.png"],
    "measurement": ["measurement.csv", "measurement.md", "measurement.png"],
    "scales": ["scales.csv", "scales.md"],
    "pf_start": ["pf_start.csv", "pf_start.md"],
    "seeds": ["seeds.csv", "seeds.md"],
    "map_classes": ["map_classes.csv", "map_classes.md"],
    "starts": ["starts.csv", "starts.md", "starts_runs.csv"],
}


def experiment(name: str) -> ModuleType:
    """experiments/<name>.py as a module (the scripts import their shared helpers as `common`)."""
    if str(EXPERIMENTS) not in sys.path:
        sys.path.insert(0, str(EXPERIMENTS))
    return importlib.import_module(name)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """Run an experiment with --smoke once per module; returns its output folder."""
    done: dict[str, Path] = {}

    def run(name: str) -> Path:
        if name not in done:
            out = tmp_path_factory.mktemp(name)
            experiment(name).main(["--smoke", "--out", str(out)])
            done[name] = out
        return done[name]

    return run


@pytest.mark.parametrize("name", list(EXPECTED))
def test_smoke_run_writes_its_outputs(name: str, smoke: Callable[[str], Path]) -> None:
    tmp_path = smoke(name)
    for file in EXPECTED[name]:
        path = tmp_path / file
        assert path.is_file() and path.stat().st_size > 0, f"{name}: {file} missing"
        if file.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", file
        if file.endswith(".md"):
            assert path.read_text().startswith(f"Regenerate: `python experiments/{name}.py --smoke"), file
    for file in (f for f in EXPECTED[name] if f.endswith(".csv")):
        assert len(pd.read_csv(tmp_path / file)) > 0, f"{name}: {file} is empty"


def test_smoke_runs_are_deterministic_and_resume(smoke: Callable[[str], Path], tmp_path: Path) -> None:
    """A fresh run gives identical numbers; rerunning into the same folder reuses the finished run."""
    first, tracking = smoke("tracking"), experiment("tracking")
    tracking.main(["--smoke", "--out", str(tmp_path)])
    cols = ["x", "y", "yaw", "position_error_m", "heading_error_deg", "success"]  # not timings
    a, b = pd.read_csv(first / "tracking_oval.csv"), pd.read_csv(tmp_path / "tracking_oval.csv")
    pd.testing.assert_frame_equal(a[cols], b[cols])
    per_frame = first / "runs" / "tracking" / "oval-paper-smoke" / "per_frame.csv"
    stamp = per_frame.stat().st_mtime_ns
    tracking.main(["--smoke", "--out", str(first)])
    assert per_frame.stat().st_mtime_ns == stamp, "a finished run was redone"


def test_first_frame_selection_counts_are_probabilities(smoke: Callable[[str], Path]) -> None:
    tmp_path, ff = smoke("first_frame"), experiment("first_frame")
    sel = pd.read_csv(tmp_path / "first_frame_selection.csv")
    assert sel["P(lowest-RMSE pick succeeds)"].between(0, 1).all()
    assert (sel["P(lowest-RMSE pick succeeds)"] <= sel["P(some start succeeds)"] + 1e-12).all()
    table = pd.read_csv(tmp_path / "first_frame.csv")
    assert len(table) == 27 and set(table["outcome"]) <= set(ff.OUTCOMES)


def test_map_classes_agree_with_the_generator_truth(smoke: Callable[[str], Path]) -> None:
    """The aerial map keeps solid paint solid and dashed paint dashed (two oval worlds, against map_labels.png)."""
    table = pd.read_csv(smoke("map_classes") / "map_classes.csv")
    assert table["solid kept as dashed"].max() < 0.02 and table["dashed kept as solid"].max() < 0.02, table
