"""Per-frame time of the whole paper localizer on the default recording, per backend and K,
split into BEV warp, lane extraction and registration (ROI crop + set_target + K ICP runs),
and of the robust tracker and the particle filter beside it (their extraction keeps every marking
blob; their registration is the whole `update`: motion, classes, likelihood field, pitch / roll, health;
the filter's also its particles).

    python benchmarks/localizer.py --out results/localizer_timing.md      # 120 frames per cell
    python benchmarks/localizer.py --frames 20                            # quick look

Frames are decoded before timing (image I/O is not part of the pipeline); one process,
whatever threads each library uses by default. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from lanebench.app import _odometry_step
from lanebench.config import compose
from lanebench.localizers import FrameInput
from lanebench.pipeline import build_pipeline

BACKENDS = ("custom", "open3d", "kiss_icp", "small_gicp")
KS = (1, 5, 9, 25)


def time_cell(pipe, images: list[np.ndarray], backend: str | None, k: int) -> dict[str, float]:
    """Median milliseconds per frame of each stage, tracking from the true first pose (backend None: the
    pipeline's own localizer, robust tracker or particle filter)."""
    localizer = pipe.localizer(backend, n_initial=k) if backend is not None else pipe.make_localizer()
    localizer.start(pipe.truth(0))
    bev, extract, register = [], [], []
    for i, image in enumerate(images):
        t0 = time.perf_counter()
        warped = pipe.extractor.bev.warp(image)
        t1 = time.perf_counter()
        feats = pipe.extractor.extract(image)  # includes its own warp: subtract it below
        t2 = time.perf_counter()
        localizer.update(FrameInput(i, float(pipe.recording.timestamps[i]), feats, _odometry_step(pipe.recording, i)))
        t3 = time.perf_counter()
        del warped
        bev.append(t1 - t0)
        extract.append(max(t2 - t1 - (t1 - t0), 0.0))
        register.append(t3 - t2)
    ms = {name: 1e3 * float(np.median(v)) for name, v in (("bev", bev), ("extract", extract), ("register", register))}
    total = ms["bev"] + ms["extract"] + ms["register"]
    return {**ms, "total": total, "fps": 1e3 / total}


def table_row(localizer: str, backend: str, k: int, cell: dict[str, float]) -> dict[str, object]:
    """One row of the table: which localizer and backend, K, ms per stage, fps."""
    stages = {f"{n} ms": v for n, v in cell.items() if n != "fps"}
    return {"localizer": localizer, "backend": backend, "K": k, **stages, "fps": cell["fps"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--ks", nargs="+", type=int, default=list(KS))
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    args = parser.parse_args()

    pipe = build_pipeline(compose(["logging.rerun=false", "logging.progress=false"]))
    images = [pipe.recording.image(i) for i in range(min(args.frames, len(pipe.recording)))]
    rows = []
    for backend in args.backends:
        for k in args.ks:
            cell = time_cell(pipe, images, backend, k)
            rows.append(table_row("paper", backend, k, cell))
            print(f"{backend:10s} K={k:<3d} {cell['total']:7.1f} ms/frame  {cell['fps']:6.1f} fps", flush=True)
    for name in ("robust", "pf"):
        pipe_m = build_pipeline(compose([f"localizer={name}", "logging.rerun=false", "logging.progress=false"]))
        cell = time_cell(pipe_m, images, None, 1)
        rows.append(table_row(name, "likelihood field", 1, cell))
        print(f"{name:10s} {cell['total']:7.1f} ms/frame  {cell['fps']:6.1f} fps", flush=True)
    table = pd.DataFrame(rows).to_markdown(index=False, floatfmt=".1f")
    header = (
        f"Regenerate: `python benchmarks/localizer.py --frames {args.frames}"
        + ("" if args.backends == list(BACKENDS) else f" --backends {' '.join(args.backends)}")
        + ("" if args.ks == list(KS) else f" --ks {' '.join(map(str, args.ks))}")
        + (f" --out {args.out}`" if args.out else "`")
        + f"\n\nDefault recording (oval, 640x480), first {len(images)} frames, median ms per frame per stage.\n\n"
    )
    print(table)
    if args.out:
        args.out.write_text(header + table + "\n")


if __name__ == "__main__":
    main()
