"""Shared fixtures: a hand-built recording folder (not made by lanebench's generator)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.handmade import write_handmade_recording


@pytest.fixture(scope="session")
def handmade_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_handmade_recording(tmp_path_factory.mktemp("handmade") / "rec", n_frames=12)
