"""Shared fixtures: a hand-built recording folder (not made by lanebench's generator)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from tests.handmade import write_handmade_recording

if "LANEBENCH_CACHE" not in os.environ:  # never fill the user's ~/.cache/lanebench from tests (subprocesses inherit this)
    os.environ["LANEBENCH_CACHE"] = tempfile.mkdtemp(prefix="lanebench-test-cache-")
    atexit.register(shutil.rmtree, os.environ["LANEBENCH_CACHE"], True)


@pytest.fixture(scope="session")
def handmade_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_handmade_recording(tmp_path_factory.mktemp("handmade") / "rec", n_frames=12)


@pytest.fixture(scope="session")
def synthetic_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short default-world recording (every effect on), written by the generator."""
    from lanebench.world.generate import SyntheticConfig, generate_recording

    cfg = SyntheticConfig(n_frames=40, fps=10.0, seed=3)  # tests/test_features.py rebuilds this world
    return generate_recording(cfg, tmp_path_factory.mktemp("synthetic") / "rec", progress=False)
