"""Sweeps at scale: the joblib launcher and a local Ray instance (loopback only) run jobs whose
results the aggregation reads back from disk; re-running a sweep skips finished jobs."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest


def sweep(recording: Path, sweep_dir: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    args = ["-m", "dataset=folder", f"dataset.path={recording}", "localizer.n_initial=1,5", f"hydra.sweep.dir={sweep_dir}"]
    return subprocess.run(
        [sys.executable, "-m", "lanebench", *args, "logging.progress=false", "logging.rerun=false", *extra],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=sweep_dir.parent,
    )


def test_joblib_sweep_aggregates_and_resumes(handmade_recording: Path, tmp_path: Path) -> None:
    """...and its jobs share one cache of the decoded frames (dataset.frame_cache=auto is on in a sweep)."""
    sweep_dir = tmp_path / "sweep"
    cache = f"dataset.cache_dir={tmp_path / 'cache'}"
    out = sweep(handmade_recording, sweep_dir, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", cache)
    assert out.returncode == 0, out.stderr[-2000:]
    stored = [p for p in (tmp_path / "cache" / "frames").iterdir() if not p.name.endswith(".bad.npy")]
    assert len(stored) == 1 and np.load(stored[0], mmap_mode="r").shape == (12, 240, 320, 3)
    runs = pd.read_csv(sweep_dir / "runs.csv")
    assert sorted(runs["localizer.n_initial"]) == [1, 5] and (runs.status == "ok").all()
    assert (sweep_dir / "aggregate.md").read_text().count("\n") == 4  # header, rule, two rows
    again = sweep(handmade_recording, sweep_dir, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", cache)
    assert again.returncode == 0 and again.stdout.count("already complete for this config, skipped") == 2


def test_killed_run_is_redone_not_counted(handmade_recording: Path, tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    assert sweep(handmade_recording, sweep_dir).returncode == 0
    victim = next(p for p in sweep_dir.iterdir() if "n_initial=5" in p.name)
    (victim / "metrics.json").unlink()  # as if killed before the end: metrics.json is written last
    (victim / "per_frame.csv").write_text("frame\n0\n")
    again = sweep(handmade_recording, sweep_dir)
    assert again.stdout.count("skipped") == 1
    assert (victim / "metrics.json").is_file() and len(pd.read_csv(victim / "per_frame.csv")) == 12


def _listeners_of(pids: set[str]) -> set[str]:
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout
    addrs = set()
    for line in out.splitlines():
        if any(f"pid={p}," in line for p in pids):
            addrs.add(line.split()[3].rsplit(":", 1)[0])
    return addrs


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None, reason="pip install -e '.[cluster]'")
def test_local_ray_sweep_stays_on_loopback(handmade_recording: Path, tmp_path: Path) -> None:
    if subprocess.run(["which", "ss"], capture_output=True).returncode != 0:
        pytest.skip("needs `ss` (iproute2) to list the listening sockets")
    sweep_dir = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "lanebench", "-m", "dataset=folder", f"dataset.path={handmade_recording}"]
    cmd += ["localizer.n_initial=1,5", f"hydra.sweep.dir={sweep_dir}", "logging.progress=false", "logging.rerun=false"]
    cmd += ["hydra/launcher=ray_local"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=os.environ.copy())
    seen: set[str] = set()
    deadline = time.time() + 240
    while proc.poll() is None and time.time() < deadline:
        ray_pids = set(
            re.findall(
                r"^\s*(\d+)",
                subprocess.run(["pgrep", "-f", "raylet|gcs_server|ray::"], capture_output=True, text=True).stdout,
                re.M,
            )
        )
        seen |= _listeners_of(ray_pids)
        time.sleep(0.5)
    output = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, output[-3000:]
    assert seen, "no Ray listener was observed"
    assert seen <= {"127.0.0.1", "[::1]", "[::ffff:127.0.0.1]", "localhost"}, seen  # loopback only
    runs = pd.read_csv(sweep_dir / "runs.csv")
    assert (runs.status == "ok").all() and len(runs) == 2
    time.sleep(1)
    left = subprocess.run(["pgrep", "-f", "raylet|gcs_server"], capture_output=True, text=True).stdout.strip()
    assert not left, f"Ray processes left running: {left}"
