"""The particle filter (`localizer=pf`): its resampler and KLD count, determinism from the seed, tracking a
short recording within a success floor, and converging from a uniform start with no first pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lanebench.app import run
from lanebench.config import compose
from lanebench.localizers.pf import kld_count, low_variance_resample, tempered
from lanebench.pipeline import build_pipeline

STRICT = ["metrics.success.position_m=0.05", "metrics.success.heading_deg=2", "logging.rerun=false", "logging.progress=false"]


def test_low_variance_resampling_keeps_the_weights() -> None:
    rng = np.random.default_rng(0)
    w = rng.gamma(0.5, size=200)
    w /= w.sum()
    n = 1000
    counts = np.bincount(low_variance_resample(w, n, rng), minlength=len(w))
    assert counts.sum() == n
    # one random offset: every particle drawn floor(n w) or ceil(n w) times (multinomial draws stray further)
    assert np.all(counts >= np.floor(n * w) - 1e-9) and np.all(counts <= np.ceil(n * w) + 1e-9)
    assert np.array_equal(low_variance_resample(np.eye(1, 5, 3)[0], 7, rng), np.full(7, 3))


def test_kld_count_grows_with_the_occupied_bins() -> None:
    need = kld_count(np.arange(1, 200), 0.05, 2.33)
    assert need[0] == 1.0 and np.all(np.diff(need) > 0)
    # Fox 2003: for many bins the count approaches (k - 1) / (2 error), a little more for the quantile
    assert 999 / (2 * 0.05) < kld_count(1000, 0.05, 2.33) < 1.2 * 999 / (2 * 0.05)


def test_tempering_keeps_half_the_cloud_only_when_asked() -> None:
    loglik = -np.arange(100.0) * 5  # one particle far ahead of the rest
    w_full, beta_full = tempered(np.zeros(100), loglik, 0.0)
    w_half, beta_half = tempered(np.zeros(100), loglik, 0.5)
    assert beta_full == 1.0 and w_full[0] > 0.99
    assert beta_half < 0.1
    ess = (w_half.sum() ** 2) / (w_half**2).sum()
    assert ess >= 0.5 * 100 - 1e-6


def test_pf_tracks_a_short_recording_deterministically(synthetic_recording: Path, tmp_path: Path) -> None:
    common = ["dataset=folder", f"dataset.path={synthetic_recording}", "localizer=pf", *STRICT]
    a = run(compose(common), tmp_path / "a")
    b = run(compose([*common, "resume=false"]), tmp_path / "b")
    assert a.summary["success_rate"] >= 0.95, a.summary["success_rate"]
    assert a.summary["lane_flips"] == 0 and a.summary["false_confidence_rate"] == 0.0
    table = pd.read_csv(tmp_path / "a" / "per_frame.csv")
    assert table[["x", "y", "yaw", "cov_xx", "cov_yy", "cov_yawyaw", "n_particles", "ess"]].notna().all().all()
    assert (table.status == "ok").mean() > 0.9
    assert table.n_particles.max() <= 5000 and table.n_particles.median() < 5000  # KLD shrinks the seeded cloud
    np.testing.assert_array_equal(a.table[["x", "y", "yaw"]].to_numpy(), b.table[["x", "y", "yaw"]].to_numpy())
    c = run(compose([*common, "seed=1", "resume=false"]), tmp_path / "c")  # another seed draws other particles
    assert not np.array_equal(a.table[["pf_x", "pf_y"]].to_numpy(), c.table[["pf_x", "pf_y"]].to_numpy())


@pytest.fixture(scope="module")
def bend_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short kidney recording that starts in a bend (a place the lane cloud pins down)."""
    from lanebench.world.generate import SyntheticConfig, generate_recording

    cfg = SyntheticConfig(track="kidney", n_frames=15, fps=10.0, start_s=6.0, seed=0)
    return generate_recording(cfg, tmp_path_factory.mktemp("bend") / "rec", progress=False)


def test_pf_converges_from_a_uniform_start(bend_recording: Path, tmp_path: Path) -> None:
    cfg = compose(["dataset=folder", f"dataset.path={bend_recording}", "localizer=pf", "localizer.init=global", *STRICT])
    pf = build_pipeline(cfg).make_localizer()
    assert pf.global_count() > 5 * pf.settings.max_particles  # the uniform start covers the whole map
    out = run(cfg, tmp_path / "global")
    t = out.table
    assert t.status.iloc[0] == "searching"  # no pose is claimed from the first frame's cloud
    fixed = t[t.status != "searching"]
    assert len(fixed) and fixed.frame.iloc[0] <= 10, t[["frame", "status", "mode_share"]]
    assert fixed.success.mean() >= 0.9 and out.summary["false_confidence_rate"] == 0.0
    assert out.summary["first_fix_frame"] == fixed.frame.iloc[0]


def test_seed_hook_shares_the_particles_by_hypothesis_weight(synthetic_recording: Path) -> None:
    cfg = compose(["dataset=folder", f"dataset.path={synthetic_recording}", "localizer=pf", *STRICT])
    pf = build_pipeline(cfg).make_localizer()
    a, b = np.array([1.0, 0.5, 0.0]), np.array([-1.0, 0.5, np.pi / 2])
    pf.seed(np.array([[*a, 3.0], [*b, 1.0]]))
    near_a = np.hypot(*(pf.particles[:, :2] - a[:2]).T) < 0.2
    near_b = np.hypot(*(pf.particles[:, :2] - b[:2]).T) < 0.2
    assert near_a.sum() + near_b.sum() == len(pf.particles) == pf.settings.max_particles
    assert abs(near_a.mean() - 0.75) < 0.01  # low-variance shares: 3 : 1
    assert pf._in_mode[near_a].all() and not pf._in_mode[near_b].any()  # the heaviest one is the mode to refine
    with pytest.raises(Exception, match="hypotheses"):
        pf.seed(np.array([[0.0, 0.0, 0.0, -1.0]]))
