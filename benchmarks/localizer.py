"""Per-frame time of the whole paper localizer, per backend and K, split into BEV warp, lane extraction and
registration (ROI crop + set_target + K ICP runs), and of the robust tracker and the particle filter beside it
(their extraction keeps every marking blob; their registration is the whole `update`: motion, classes, likelihood
field, pitch / roll, health; the filter's also its particles); then the end-to-end frame rate of whole runs.

    python benchmarks/localizer.py --frames 40 --repeats 3 --out results/localizer_timing.md
    python benchmarks/localizer.py --frames 20 --backends custom --ks 9 --repeats 1    # quick look

Two recordings: the default one (dataset=synthetic, the oval) and a `dataset=folder` one (`--folder`: a recording
folder, or the name of a built-in track, which is written to the cache and read back from there as a folder).
The per-stage table decodes the frames before timing (image I/O is not part of the pipeline) and counts CPU time
of the process (all its threads; OpenCV set to one thread: the target is one core), so that other jobs on a shared
machine inflate it far less than wall time; the libraries use whatever threads they use by default (their CPU
time counts). The median over frames, then the median over `--repeats` runs.
Libraries run on the default recording only. The end-to-end rows are `app.run` with `logging.rerun=false` on
`--e2e-frames` frames of each recording: decoding included (on the reader thread), fps as every run reports it
(frames / wall seconds of the frame loop).
"""

from __future__ import annotations

import cProfile
import pstats
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from report import timing_parser

from lanebench.app import _odometry_step, run
from lanebench.config import compose
from lanebench.datasets import synthetic_config
from lanebench.localizers import FrameInput, Localizer
from lanebench.pipeline import Pipeline, build_pipeline
from lanebench.world.generate import cached_recording

BACKENDS = ("custom", "open3d", "kiss_icp", "small_gicp")
KS = (1, 5, 9, 25)
QUIET = ["logging.rerun=false", "logging.progress=false"]


def make_localizer(pipe: Pipeline, backend: str | None, k: int) -> Localizer:
    """The paper localizer with `backend` and K = `k`, or (backend None) the pipeline's own localizer."""
    return pipe.localizer(backend, n_initial=k) if backend is not None else pipe.make_localizer()


def time_cell(pipe: Pipeline, images: list[np.ndarray], localizer: Localizer) -> dict[str, float]:
    """Median CPU milliseconds per frame of each stage, tracking from the true first pose."""
    localizer.start(pipe.truth(0))
    bev, extract, register = [], [], []
    for i, image in enumerate(images):
        t0 = time.process_time()
        warped = pipe.extractor.bev.warp(image)
        t1 = time.process_time()
        feats = pipe.extractor.extract(image)  # includes its own warp: subtract it below
        t2 = time.process_time()
        localizer.update(FrameInput(i, float(pipe.recording.timestamps[i]), feats, _odometry_step(pipe.recording, i)))
        t3 = time.process_time()
        del warped
        bev.append(t1 - t0)
        extract.append(max(t2 - t1 - (t1 - t0), 0.0))
        register.append(t3 - t2)
    return {name: 1e3 * float(np.median(v)) for name, v in (("bev", bev), ("extract", extract), ("register", register))}


def repeated_cell(pipe: Pipeline, images: list[np.ndarray], backend: str | None, k: int, repeats: int) -> dict[str, float]:
    """Median over `repeats` runs of each stage's median, their sum and the fps it gives."""
    localizer = make_localizer(pipe, backend, k)
    runs = [time_cell(pipe, images, localizer) for _ in range(repeats)]
    ms = {name: float(np.median([r[name] for r in runs])) for name in runs[0]}
    total = sum(ms.values())
    return {**ms, "total": total, "fps": 1e3 / total}


def table_row(recording: str, localizer: str, backend: str, k: int, cell: dict[str, float]) -> dict[str, object]:
    """One row of the table: which recording, localizer and backend, K, ms per stage, fps."""
    stages = {f"{n} ms": v for n, v in cell.items() if n != "fps"}
    return {"recording": recording, "localizer": localizer, "backend": backend, "K": k, **stages, "fps": cell["fps"]}


def profile_table(pipe: Pipeline, images: list[np.ndarray], backend: str | None, top: int) -> pd.DataFrame:
    """The `top` functions by own time (cProfile) of one run over `images`, in ms per frame: what limits the rate."""
    localizer = make_localizer(pipe, backend, 9)  # built outside the profile, as outside the timings
    profiler = cProfile.Profile()
    profiler.runcall(time_cell, pipe, images, localizer)
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    rows = [
        {
            "function": f"{Path(file).name}:{line} {name}",
            "calls per frame": calls / len(images),
            "ms per frame": 1e3 * own / len(images),
        }
        for (file, line, name), (_, calls, own, _, _) in stats.items()
    ]
    return pd.DataFrame(rows).sort_values("ms per frame", ascending=False).head(top)


def folder_path(folder: str, frames: int) -> Path:
    """The `--folder` recording: an existing folder, or the built-in track of that name written to the cache."""
    if Path(folder).is_dir():
        return Path(folder)
    cfg = compose([*QUIET, f"dataset.world.track={folder}"])
    return cached_recording(synthetic_config(cfg.dataset.world), Path(str(cfg.dataset.cache_dir)).expanduser(), frames=frames)


def end_to_end(dataset: list[str], localizer: str, frames: int, threads: int) -> float:
    """fps of one whole run (`app.run`, no Rerun recording, OpenCV on `threads` as in `python -m lanebench`)
    over the first `frames` frames."""
    cfg = compose([*QUIET, *dataset, f"localizer={localizer}", f"dataset.max_frames={frames}"])
    before = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        with tempfile.TemporaryDirectory() as out:
            return float(run(cfg, Path(out)).summary["fps"])
    finally:
        cv2.setNumThreads(before)


def main() -> None:
    parser = timing_parser(__doc__, frames=120, repeats=3)
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--ks", nargs="+", type=int, default=list(KS))
    parser.add_argument("--folder", default="kidney", help="dataset=folder recording: a folder, or a built-in track name")
    parser.add_argument("--e2e-frames", type=int, default=300)
    parser.add_argument("--profile", type=int, default=0, help="also list the N costliest functions (default recording)")
    args = parser.parse_args()
    default_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the per-stage target is one core; the end-to-end runs get OpenCV's default back

    folder = folder_path(args.folder, max(args.frames, args.e2e_frames))
    datasets = {"default": [], f"folder ({args.folder})": ["dataset=folder", f"dataset.path={folder}"]}
    rows, e2e = [], []
    images_default: list[np.ndarray] = []
    for name, dataset in datasets.items():
        pipe = build_pipeline(compose([*QUIET, *dataset]))
        images = [pipe.recording.image(i) for i in range(min(args.frames, len(pipe.recording)))]
        images_default = images if name == "default" else images_default
        for backend in args.backends if name == "default" else ["custom"]:
            for k in args.ks if name == "default" else [9]:
                cell = repeated_cell(pipe, images, backend, k, args.repeats)
                rows.append(table_row(name, "paper", backend, k, cell))
                print(f"{name:16s} {backend:10s} K={k:<3d} {cell['total']:7.1f} ms/frame  {cell['fps']:6.1f} fps", flush=True)
        for method in ("robust", "pf"):
            pipe_m = build_pipeline(compose([*QUIET, *dataset, f"localizer={method}"]))
            cell = repeated_cell(pipe_m, images, None, 1, args.repeats)
            rows.append(table_row(name, method, "likelihood field", 1, cell))
            print(f"{name:16s} {method:10s} {cell['total']:7.1f} ms/frame  {cell['fps']:6.1f} fps", flush=True)
        for method in ("paper", "robust"):
            fps = float(np.median([end_to_end(dataset, method, args.e2e_frames, default_threads) for _ in range(args.repeats)]))
            e2e.append({"recording": name, "localizer": method, "frames": args.e2e_frames, "wall fps": fps})
            print(f"{name:16s} {method:10s} end to end {fps:6.1f} fps", flush=True)
    profiles = ""
    if args.profile:
        for method in ("paper", "robust"):
            pipe_p = build_pipeline(compose([*QUIET, f"localizer={method}"]))
            shown = profile_table(pipe_p, images_default, "custom" if method == "paper" else None, args.profile)
            profiles += (
                f"\n\nWhere the time goes, {method}{' custom K = 9' if method == 'paper' else ''}, default recording "
                f"(cProfile, own time; the profiler slows small calls):\n\n{shown.to_markdown(index=False, floatfmt='.2f')}"
            )
    table = pd.DataFrame(rows).to_markdown(index=False, floatfmt=".1f")
    e2e_table = pd.DataFrame(e2e).to_markdown(index=False, floatfmt=".1f")
    options = [
        f"--frames {args.frames}",
        f"--repeats {args.repeats}",
        *([] if args.backends == list(BACKENDS) else [f"--backends {' '.join(args.backends)}"]),
        *([] if args.ks == list(KS) else [f"--ks {' '.join(map(str, args.ks))}"]),
        *([] if args.folder == "kidney" else [f"--folder {args.folder}"]),
        *([] if args.e2e_frames == 300 else [f"--e2e-frames {args.e2e_frames}"]),
        *([f"--profile {args.profile}"] if args.profile else []),
        *([f"--out {args.out}"] if args.out else []),
    ]
    text = (
        f"Regenerate: `python benchmarks/localizer.py {' '.join(options)}`\n\n"
        f"Per stage: first {len(images)} frames of each recording (default: the oval, 640x480; folder: the {args.folder} "
        f"recording read as `dataset=folder`), median CPU ms per frame (OpenCV on one thread), median of {args.repeats} "
        "runs.\n\n"
        f"{table}\n\nEnd to end: `python -m lanebench logging.rerun=false dataset.max_frames={args.e2e_frames}` (decoding "
        f"on the reader thread included; fps = frames / wall seconds of the frame loop), median of {args.repeats} runs.\n\n"
        f"{e2e_table}{profiles}\n"
    )
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
