"""Per-frame smooth random schedules: auto-exposure drift with occasional steps, and camera mount wobble.

Each schedule draws from its own generator, and a prefix of a longer run equals the shorter run.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lanebench.camera import Mount
from lanebench.world.noise import smooth_series
from lanebench.world.photometric import Exposure


def exposure_schedule(n: int, fps: float, strength: float, rng: np.random.Generator) -> list[Exposure]:
    """Auto-exposure per frame: gain and gamma drift over seconds, plus a step every ~8 s that then relaxes."""
    if strength <= 0:
        return [Exposure() for _ in range(n)]
    t = np.arange(n) / fps
    g_rng, y_rng, s_rng, *wb_rngs = rng.spawn(6)  # one stream per series keeps prefixes stable
    log_gain = 0.12 * smooth_series(n, 6.0 * fps, g_rng)
    gamma = 1.0 + 0.06 * smooth_series(n, 10.0 * fps, y_rng)
    wb = 1.0 + 0.02 * np.column_stack([smooth_series(n, 8.0 * fps, r) for r in wb_rngs])
    # steps: Poisson events, each jumps the gain by ±(8..20)% and relaxes back with a 3 s time constant
    steps = np.zeros(n)
    duration = float(t[-1]) if n else 0.0
    at = float(s_rng.exponential(8.0))
    while at < duration:
        size = s_rng.choice([-1.0, 1.0]) * s_rng.uniform(0.08, 0.2)
        after = t >= at
        steps[after] += size * np.exp(-(t[after] - at) / 3.0)
        at += float(s_rng.exponential(8.0))
    gain = np.exp(strength * (log_gain + steps))
    gamma = 1.0 + strength * (gamma - 1.0)
    wb = 1.0 + strength * (wb - 1.0)
    return [
        Exposure(float(g), float(y), (float(b[0]), float(b[1]), float(b[2]))) for g, y, b in zip(gain, gamma, wb, strict=True)
    ]


def wobble_schedule(n: int, fps: float, amplitude_deg: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) pitch and roll offsets in degrees: body sway (~1 s) plus vibration, bounded by ±amplitude_deg."""
    if amplitude_deg <= 0:
        return np.zeros((n, 2))
    out = np.empty((n, 2))
    streams = rng.spawn(4)  # sway and shake for pitch, then for roll
    for j in range(2):
        sway = smooth_series(n, 0.8 * fps, streams[2 * j])
        shake = smooth_series(n, 0.15 * fps, streams[2 * j + 1])
        out[:, j] = amplitude_deg * np.tanh(0.6 * sway + 0.25 * shake)
    return out


def wobbled_mount(mount: Mount, offsets_deg: np.ndarray) -> Mount:
    """The mount perturbed by (pitch, roll) degrees; the recording keeps the nominal mount."""
    return replace(mount, pitch_deg=mount.pitch_deg + float(offsets_deg[0]), roll_deg=mount.roll_deg + float(offsets_deg[1]))
