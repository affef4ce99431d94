"""A run's recording as users meet it: served by `rerun --serve-web`, opened in headless Chromium.

One short run (the hand-made recording) and, as the negative control, the same file with every
recorded entity dropped (its blueprint over empty views) are opened side by side. Every view of
the default blueprint must be drawn where the blueprint puts it, empty in the control and showing
content in the run. Skips where Chromium or Playwright is missing, except under CI (CI=true),
where that is a failure: .ci/run installs both.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from lanebench import web_viewer
from lanebench.rerun_log import GROUNDTRUTH_COLOR, STATUS_COLORS, default_blueprint

MIN_CONTENT = 0.01  # fraction of a view's area that must differ from its background (empty views: < 0.005)


def _missing() -> str | None:
    """Why the browser check cannot run here, or None."""
    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed (pip install -e '.[dev]')"
    if web_viewer.chromium_path() is None:
        return "no Chromium binary (apt-get install chromium)"
    if web_viewer.rerun_cli() is None:
        return "rerun CLI not found"
    return None


MISSING = _missing()
if MISSING and os.environ.get("CI", "").lower() in ("1", "true"):
    pytest.fail(f"CI must run the browser check, but {MISSING}", pytrace=False)
pytestmark = pytest.mark.skipif(MISSING is not None, reason=str(MISSING))


@pytest.fixture(scope="module")
def shots(handmade_recording: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, web_viewer.Shot]:
    """Settled screenshots of a short lanebench run and of its empty twin."""
    from lanebench.app import run
    from lanebench.config import compose

    out = tmp_path_factory.mktemp("browser")
    cfg = compose(["dataset=folder", f"dataset.path={handmade_recording}", "logging.progress=false"])
    run(cfg, out / "run")
    rrd = out / "run" / "run.rrd"
    empty = web_viewer.empty_twin(rrd, out / "empty.rrd")
    # Chromium's software rasterizer takes 10-40 s a screenshot on a slow, shared machine until the viewer has
    # settled (a whole 150 s budget ran out there, the viewer settling after about 95 s per page); a fast one is
    # done within a minute, and a viewer that never settles still fails
    run_shot, empty_shot = web_viewer.screenshots([rrd, empty], timeout_s=420)
    for name, shot in (("run", run_shot), ("empty", empty_shot)):
        cv2.imwrite(str(out / f"{name}.png"), shot.image)  # kept in pytest's tmp dir for a look after a failure
    return {"run": run_shot, "empty": empty_shot}


def test_every_view_shows_content(shots: dict[str, web_viewer.Shot]) -> None:
    blueprint = default_blueprint((0.0, 1.0, 0.0, 1.0))  # the layout does not depend on the extent
    empty = web_viewer.view_boxes(blueprint, shots["empty"].image)
    full = web_viewer.view_boxes(blueprint, shots["run"].image)
    assert set(full) == {"map", "frame", "camera", "BEV", "errors [m]"}, sorted(full)
    blank = {name: web_viewer.content_fraction(shots["empty"].image, box) for name, box in empty.items()}
    drawn = {name: web_viewer.content_fraction(shots["run"].image, box) for name, box in full.items()}
    assert all(v < MIN_CONTENT / 2 for v in blank.values()), f"the empty control is not empty: {blank}"
    empty_views = sorted(name for name, v in drawn.items() if v <= MIN_CONTENT)
    assert not empty_views, f"views without content: {empty_views}; content fractions {drawn}, empty control {blank}"


def test_map_shows_estimate_and_groundtruth(shots: dict[str, web_viewer.Shot]) -> None:
    img = shots["run"].image
    box = web_viewer.view_boxes(default_blueprint((0.0, 1.0, 0.0, 1.0)), img)["map"].content()
    area = box.crop(img).reshape(-1, 3).astype(np.int16)
    for name, rgb in (("estimate (status ok)", STATUS_COLORS["ok"]), ("ground truth", GROUNDTRUTH_COLOR)):
        near = np.abs(area - np.array(rgb[::-1])).max(axis=1) <= 12  # screenshots are BGR
        assert near.sum() >= 20, f"the map view shows no {name} colour {rgb}"
