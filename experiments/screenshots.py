"""Screenshots of Rerun's web viewer on lanebench runs, as users see them (for README.md and results/README.md).

Each shot runs lanebench, serves the run's run.rrd with `rerun --serve-web`, opens it in headless Chromium
(software WebGL, no network; lanebench.web_viewer) and keeps the settled picture, the viewer at the run's
last frame. `viewer_default` is the default configuration on the first 340 frames of the default recording
(a shortened default run): the lap's first failure, a longitudinal slip along the straight from frame 297
on, is under way at the last frame. `viewer_robust` is the robust tracker with constant velocity (no
odometry) on the first 120 frames of the rectangle at 10 fps, through the bend where it is lost.
Writes results/<shot>.png (256-colour PNG, at most 300 KB) and prints the recording size per 100 frames.
Needs Chromium (`apt-get install chromium`) and the `dev` extra (playwright).

    python experiments/screenshots.py                            # ~2 min here, most of it the browser
    python experiments/screenshots.py --smoke --out /tmp/smoke   # a 30-frame recording
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from common import SMOKE_WORLD, command, parser, runs_dir
from PIL import Image

from lanebench.app import run
from lanebench.config import completed_summary, compose, config_fingerprint
from lanebench.web_viewer import screenshots

# shot name -> (overrides, frames); the coming localizers add theirs here.
SHOTS: dict[str, tuple[tuple[str, ...], int]] = {
    "viewer_default": ((), 340),
    # the robust tracker without odometry where it loses the rectangle's second bend (status colours, ellipse)
    "viewer_robust": (
        ("dataset.world.track=rectangle", "dataset.world.fps=10", "localizer=robust", "localizer.motion=constant_velocity"),
        120,
    ),
}
MAX_PNG_BYTES = 300_000
VIEWPORT = (1600, 900)


def save_png(img: np.ndarray, path: Path, max_bytes: int = MAX_PNG_BYTES) -> tuple[int, int]:
    """Write a BGR screenshot as a 256-colour PNG (octree palette: the UI's few saturated colours survive) of at
    most max_bytes, shrinking it in 10 % steps if needed; returns its (width, height)."""
    rgb = Image.fromarray(np.ascontiguousarray(img[:, :, ::-1]))
    scale = 1.0
    while True:
        size = (round(rgb.width * scale), round(rgb.height * scale))
        out = rgb if scale == 1.0 else rgb.resize(size, Image.Resampling.LANCZOS)
        buf = io.BytesIO()
        out.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(buf, "PNG", optimize=True)
        if buf.tell() <= max_bytes or scale < 0.3:
            path.write_bytes(buf.getvalue())
            return out.size
        scale *= 0.9


def main(argv: Sequence[str] | None = None) -> None:
    args = parser(__doc__, "outputs/experiments/screenshots").parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = runs_dir(args, "screenshots")
    rrds = []
    for name, (overrides, frames) in SHOTS.items():
        extra = [*SMOKE_WORLD] if args.smoke else [f"dataset.max_frames={frames}"]
        cfg = compose([*overrides, *extra, "logging.progress=false"])
        fingerprint, rrd = config_fingerprint(cfg), runs / name / "run.rrd"
        summary = completed_summary(runs / name, fingerprint) if rrd.is_file() else None  # reuse a finished run
        if summary is None:
            summary = run(cfg, runs / name, fingerprint=fingerprint).summary
        n = int(summary["n_frames"])
        size_mb = rrd.stat().st_size / 1e6
        print(f"{name}: {rrd} {size_mb:.1f} MB for {n} frames = {100 * size_mb / n:.1f} MB per 100 frames")
        rrds.append(rrd)
    for name, shot in zip(SHOTS, screenshots(rrds, size=VIEWPORT, timeout_s=600), strict=True):
        w, h = save_png(shot.image, out / f"{name}.png")
        print(f"{out / name}.png: {w}x{h}, viewer settled after {shot.seconds:.0f} s")
    print(f"regenerate: {command('screenshots.py', args)}")


if __name__ == "__main__":
    main()
