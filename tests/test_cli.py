"""The command line as a user meets it: help, a user's own folder, bad values, installs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.interrupt import interruptible

ROOT = Path(__file__).resolve().parent.parent


def lanebench(*args: str, cwd: Path, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "lanebench", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def test_help_lists_config_groups(tmp_path: Path) -> None:
    out = lanebench("--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for group in ("dataset:", "backend:", "localizer:", "extractor:", "bev:", "logging:", "sweep:"):
        assert group in out.stdout, out.stdout
    assert "folder, synthetic" in out.stdout


def test_localizes_a_handmade_folder(handmade_recording: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    out = lanebench(
        "dataset=folder", f"dataset.path={handmade_recording}", f"hydra.run.dir={run_dir}", "logging.progress=false", cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((run_dir / "metrics.json").read_text())
    assert summary["n_frames"] == 12 and summary["frames_flagged"] == 0
    assert summary["success_rate"] >= 0.9, summary
    assert summary["lateral_error_m_median"] < 0.02
    for name in ("per_frame.csv", "trajectory.tum", "groundtruth.tum", "run.rrd"):
        assert (run_dir / name).is_file(), name
    assert len((run_dir / "trajectory.tum").read_text().splitlines()) == 12


@pytest.mark.parametrize(
    ("override", "says"),
    [
        ("localizer.roi_length=-1", "config localizer.roi"),
        ("localizer.n_initial=0", "config localizer.n_initial"),
        ("backend.max_correspondence_distance=0", "config backend.max_correspondence_distance"),
        ("bev.resolution=-0.1", "bev"),
        ("localizer.pattern=spiral", "config localizer.pattern"),
    ],
)
def test_impossible_config_values_are_one_line_errors(handmade_recording: Path, tmp_path: Path, override: str, says: str) -> None:
    out = lanebench("dataset=folder", f"dataset.path={handmade_recording}", override, f"hydra.run.dir={tmp_path}", cwd=tmp_path)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("lanebench: error:")]
    assert len(lines) == 1 and says in lines[0], out.stderr


def test_bad_recording_is_a_one_line_error(handmade_recording: Path, tmp_path: Path) -> None:
    out = lanebench("dataset=folder", f"dataset.path={tmp_path / 'missing'}", f"hydra.run.dir={tmp_path}", cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "recording folder does not exist" in out.stderr
    out = lanebench("dataset=folder", f"hydra.run.dir={tmp_path}", cwd=tmp_path)
    assert out.returncode == 2 and "dataset.path" in out.stderr and "Traceback" not in out.stderr


def test_non_editable_install_ships_the_configs(tmp_path: Path) -> None:
    pytest.importorskip("hatchling", reason="building the wheel needs hatchling (pip install -e '.[dev]')")
    target = tmp_path / "site"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    assert (target / "lanebench" / "conf" / "config.yaml").is_file()
    assert (target / "lanebench" / "conf" / "sweep" / "roi.yaml").is_file()
    probe = subprocess.run(
        [sys.executable, "-c", "import lanebench.config as m; print(m.__file__); print(m.config_dir())"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(target)},
    )
    module_file, conf = probe.stdout.split()
    assert module_file.startswith(str(target)) and conf == str(target / "lanebench" / "conf")
    out = lanebench("--help", cwd=tmp_path, env={"PYTHONPATH": str(target)})
    assert out.returncode == 0 and "sweep:" in out.stdout, out.stderr


def test_scale_auto_estimates_unit_scale_on_a_metric_recording(handmade_recording: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    out = lanebench(
        "dataset=folder",
        f"dataset.path={handmade_recording}",
        "extractor.onboard.scale=auto",
        "logging.rerun=false",
        f"hydra.run.dir={run_dir}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((run_dir / "metrics.json").read_text())
    assert summary["scale"] == pytest.approx(1.0, abs=0.03)  # the BEV is metric already: lane spacing matches
    assert summary["success_rate"] >= 0.9


def test_interrupted_run_keeps_finished_frames(handmade_recording: Path, tmp_path: Path) -> None:
    import signal
    import time

    run_dir = tmp_path / "run"
    slow = ["localizer.n_initial=125", "backend.nearest=kdtree", "logging.rerun=false", "logging.progress=false"]
    cmd = [
        sys.executable,
        "-m",
        "lanebench",
        "dataset=folder",
        f"dataset.path={handmade_recording}",
        f"hydra.run.dir={run_dir}",
        *slow,
    ]
    proc = interruptible(cmd, tmp_path)
    partial = run_dir / "per_frame.partial.csv"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if partial.is_file() and len(partial.read_text().splitlines()) >= 3:  # header + two frames
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the run finished before it could be interrupted")
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "interrupted" in err
    assert len(partial.read_text().splitlines()) >= 3
    assert not (run_dir / "metrics.json").exists()  # an unfinished run never looks finished
