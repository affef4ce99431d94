"""The mount filter measures how far and how fast the camera's pitch and roll stray, from the frames' own readings."""

from __future__ import annotations

import numpy as np

from lanebench.localizers.mount import MountFilter
from lanebench.registration.field import FieldFit, ObservableMount

FPS = 10.0
NOISE = np.radians(0.05)  # std of one frame's reading of the mount


def drive(truth_deg: np.ndarray, rng: np.random.Generator) -> MountFilter:
    """Feeds a filter one fit per frame whose data read the true offsets with NOISE (both axes pinned)."""
    f = MountFilter(sigma=np.radians(2.0), rate=np.radians(10.0))
    every = ObservableMount.every(np.zeros((1, 2, 2)))
    for truth in np.radians(truth_deg):
        mean, var = f.prior(1.0 / FPS)
        reading = truth + NOISE * rng.standard_normal(2)
        post_var = 1.0 / (1.0 / var + 1.0 / NOISE**2)  # the fit: prior and reading in information form
        post = post_var * (mean / var + reading / NOISE**2)
        cov = np.zeros((5, 5))
        cov[3:, 3:] = np.diag(post_var)
        fit = FieldFit(np.r_[0.0, 0.0, 0.0, post], np.zeros((5, 5)), cov, 0.0, 1.0, 0.01, 100, 5)
        f.update(mean, var, fit, every, every)
    return f


def test_a_still_camera_ends_with_a_tight_prior() -> None:
    f = drive(np.zeros((300, 2)), np.random.default_rng(0))
    assert np.all(np.degrees(f.spread) < 0.2)  # from the first guess of 2 degrees
    assert np.all(np.degrees(f.walk) < 2.0)  # from 10 degrees per second


def test_the_measured_spread_follows_a_wobble_and_ignores_a_few_biased_frames() -> None:
    rng = np.random.default_rng(1)
    true_std, phi = np.array([1.0, 0.5]), 0.9  # degrees; a smooth Gaussian sway (AR(1) at 10 fps)
    wobble = np.zeros((600, 2))
    for i in range(1, len(wobble)):
        wobble[i] = phi * wobble[i - 1] + np.sqrt(1 - phi**2) * true_std * rng.standard_normal(2)
    window = np.sqrt(np.mean(wobble[-int(10 * FPS) :] ** 2, axis=0))  # what the last 10 s actually strayed
    wobble[::10] += 4.0  # one frame in ten reads 4 degrees off (a bend's slide)
    f = drive(wobble, rng)
    spread = np.degrees(f.spread)
    assert np.all(spread > 0.8 * window) and np.all(spread < 1.45 * window)  # errs wide, by design
    assert np.all(spread < np.sqrt(np.mean(wobble[-int(10 * FPS) :] ** 2, axis=0)))  # the biased frames barely count


def test_frames_that_pin_nothing_leave_the_first_guess() -> None:
    f = MountFilter(sigma=np.radians(2.0), rate=np.radians(10.0))
    for _ in range(50):
        mean, var = f.prior(1.0 / FPS)
        f.update(mean, var, None, None)
    assert np.allclose(f.spread, np.radians(2.0)) and np.allclose(f.walk, np.radians(10.0))


def test_a_minute_of_frames_that_pin_only_the_roll_keeps_the_measured_pitch_spread() -> None:
    """Frames that do not pin an axis say nothing of its wobble: the pitch's readings are kept over its own
    last 10 s of readings, not aged out by frames that read the roll alone (Duckietown's single oblique line,
    where the prior fell back to 2 degrees and the pitch ran 5 degrees off)."""
    rng = np.random.default_rng(2)
    f = drive(0.2 * rng.standard_normal((100, 2)), rng)  # 10 s of a still camera, both axes read
    measured = np.degrees(f.spread[0])
    roll_only = ObservableMount(np.zeros((1, 2, 2)), np.array([[0.0], [1.0]]))
    for _ in range(int(60 * FPS)):
        mean, var = f.prior(1.0 / FPS)
        cov = np.zeros((5, 5))
        cov[3:, 3:] = np.diag([var[0], 1.0 / (1.0 / var[1] + 1.0 / NOISE**2)])
        f.update(
            mean, var, FieldFit(np.r_[0.0, 0.0, 0.0, mean], np.zeros((5, 5)), cov, 0.0, 1.0, 0.01, 100, 5), roll_only, roll_only
        )
    assert measured < 0.5
    assert np.degrees(f.spread[0]) < 1.2 * measured  # not the 2 degree first guess


def test_an_axis_never_read_is_held_and_a_read_one_is_freed() -> None:
    """A registration frees what the frame pins by itself and every axis whose wobble the filter has measured;
    an axis never read stays at the prior (under the first guess's spread a single arc slid the pitch 16 degrees)."""
    f = MountFilter(sigma=np.radians(2.0), rate=np.radians(10.0))
    nothing = ObservableMount(np.zeros((1, 2, 2)), np.zeros((2, 0)))
    assert not f.freed(nothing).any
    roll_only = ObservableMount(np.zeros((1, 2, 2)), np.array([[0.0], [1.0]]))
    assert np.allclose(np.abs(f.freed(roll_only).basis), [[0.0], [1.0]])
    mean, var = f.prior(1.0 / FPS)
    cov = np.zeros((5, 5))
    cov[3:, 3:] = np.diag([var[0], 1.0 / (1.0 / var[1] + 1.0 / NOISE**2)])
    f.update(mean, var, FieldFit(np.r_[0.0, 0.0, 0.0, mean], np.zeros((5, 5)), cov, 0.0, 1.0, 0.01, 100, 5), roll_only, roll_only)
    assert list(f.measured) == [False, True]
    assert np.allclose(np.abs(f.freed(nothing).basis), [[0.0], [1.0]])  # the roll, read once, is free from now on
    assert f.freed(ObservableMount(np.zeros((1, 2, 2)), np.array([[1.0], [0.0]]))).basis.shape == (2, 2)
