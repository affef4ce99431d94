"""Registration-only benchmark of the ICP backends on a fixed, seeded set of paper-scale problems.

Prints a Markdown report (and writes it with --out): per backend and thread count the median / p95
time of set_target and of register, the final pose error and success rate from one in-basin start,
ratios against Open3D, and the K-batched case (K = 1, 9, 25 starts: custom solves them as one batch,
the libraries loop). Every (backend, threads) job runs in its own process pinned to that many CPUs
(KISS-ICP fixes its TBB threads per process; Open3D has no thread knob), with the same iterations,
correspondence distance and tolerances for all. Jobs run in interleaved rounds, the 1-thread jobs of
successive rounds on different CPUs, and the timing samples of all rounds are pooled.

    python benchmarks/registration.py --out results/backends.md   # full (about 10-15 min on 2 cores)
    python benchmarks/registration.py --quick                      # a fast smoke version (< 1 min)

The whole-localizer per-frame timing is a later step: `time_job` is the per-process hook to extend.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lanebench.geometry import compose  # noqa: E402
from lanebench.localizers import initial_offsets  # noqa: E402
from lanebench.registration import make_backend  # noqa: E402
from lanebench.registration.problems import ProblemSpec, make_problem, perturbed_start, pose_error  # noqa: E402

SIZES = {  # name -> spec: source points, map resolution, ROI side; about 11k / 29k / 105k ROI points
    "S": ProblemSpec(n_source=500, roi=3.0, map_resolution=0.005),
    "M": ProblemSpec(n_source=2000, roi=4.0, map_resolution=0.005, crossing=True),
    "L": ProblemSpec(n_source=5000, roi=4.0, map_resolution=0.0025, crossing=True),
}
VARIANTS: dict[str, dict[str, Any]] = {  # label -> config overrides on conf/backend/<name>.yaml
    "custom": {"name": "custom"},
    "custom cauchy": {"name": "custom", "robust": "cauchy"},
    "custom kdtree": {"name": "custom", "nearest": "kdtree"},
    "open3d": {"name": "open3d"},
    "kiss_icp": {"name": "kiss_icp"},
    "small_gicp": {"name": "small_gicp"},
    "small_gicp GICP": {"name": "small_gicp", "registration_type": "GICP"},
}
THREAD_KNOB = {"kiss_icp", "small_gicp"}  # backends whose config takes `threads`
SUCCESS_M, SUCCESS_DEG = 0.02, 1.0  # a registration succeeds within 2 cm and 1 degree of the truth
START_XY, START_DEG = 0.04, 3.0  # the in-basin start: this far off the truth


def _yaml(path: str) -> dict[str, Any]:
    import yaml

    return yaml.safe_load((ROOT / path).read_text())


SHIPPED = _yaml("conf/backend/custom.yaml")  # the shared ICP settings every backend gets, unless overridden
LOCALIZER = _yaml("conf/localizer/paper.yaml")  # the K-start lattice spreads


@dataclass(frozen=True)
class Plan:
    """What one benchmark run measures."""

    seeds: int  # problems per size that are timed
    accuracy_seeds: int  # problems per size whose final errors are reported (one run each)
    repeats: int
    ks: tuple[int, ...]
    threads: tuple[int, ...]
    rounds: int
    iterations: int = int(SHIPPED["max_iterations"])
    max_correspondence_distance: float = float(SHIPPED["max_correspondence_distance"])
    tolerance: float = float(SHIPPED["translation_tolerance"])


FULL = Plan(seeds=4, accuracy_seeds=12, repeats=3, ks=(1, 9, 25), threads=(1, 2), rounds=2)
QUICK = Plan(seeds=1, accuracy_seeds=1, repeats=1, ks=(1, 9), threads=(1,), rounds=1)


def backend_config(variant: str, threads: int, plan: Plan) -> dict[str, Any]:
    """The shipped yaml of the variant's backend with the benchmark's shared settings."""
    over = VARIANTS[variant]
    cfg = _yaml(f"conf/backend/{over['name']}.yaml")
    cfg.update(over)
    cfg.update(
        max_iterations=plan.iterations,
        max_correspondence_distance=plan.max_correspondence_distance,
        translation_tolerance=plan.tolerance,
        rotation_tolerance=plan.tolerance,
    )
    if over["name"] in THREAD_KNOB:
        cfg["threads"] = threads
    return cfg


def write_problems(path: Path, plan: Plan) -> list[str]:
    """Generate the problem set once into an .npz; returns the problem ids."""
    arrays: dict[str, np.ndarray] = {}
    ids = []
    for size, spec in SIZES.items():
        for seed in range(max(plan.seeds, plan.accuracy_seeds)):
            pid = f"{size}{seed}"
            p = make_problem(spec, 1000 * (ord(size) - 64) + seed)
            arrays[f"{pid}/target"], arrays[f"{pid}/source"], arrays[f"{pid}/truth"] = p.target, p.source, p.true_pose
            arrays[f"{pid}/start"] = perturbed_start(p, seed, xy=START_XY, yaw=np.radians(START_DEG))
            ids.append(pid)
    np.savez(path, **arrays)
    return ids


def starts_for(start: np.ndarray, k: int) -> np.ndarray:
    """K initial poses: the localizer's lattice of offsets around the in-basin start (the first is the start)."""
    spread_xy, spread_yaw = float(LOCALIZER["spread_xy"]), np.radians(float(LOCALIZER["spread_yaw_deg"]))
    return np.array([compose(start, o) for o in initial_offsets(k, spread_xy, spread_yaw, "lattice", 0)])


def time_job(variant: str, threads: int, problems: Path, plan: Plan) -> dict[str, Any]:
    """Run one backend over all problems in this process; timing samples and accuracy per problem."""
    data = np.load(problems)
    ids = sorted({key.split("/")[0] for key in data.files}, key=lambda s: (s[0], int(s[1:])))
    cfg = backend_config(variant, threads, plan)
    backends = {size: make_backend(cfg, float(spec.map_resolution)) for size, spec in SIZES.items()}
    out: dict[str, Any] = {"variant": variant, "threads": threads, "problems": {}}
    warm = ids[0]
    backends[warm[0]].set_target(data[f"{warm}/target"])
    backends[warm[0]].register(data[f"{warm}/source"], data[f"{warm}/start"][None])  # warm-up (imports, caches)
    for rep in range(plan.repeats):
        for pid in ids:
            timed = int(pid[1:]) < plan.seeds
            if rep > 0 and not timed:
                continue
            b = backends[pid[0]]
            target, source, truth, start = (data[f"{pid}/{n}"] for n in ("target", "source", "truth", "start"))
            rec = out["problems"].setdefault(pid, {"n_source": len(source), "n_target": len(target), "set_ms": [], "reg_ms": {}})
            b.set_target(target[:64])  # forget the cached ROI (untimed), so the next call really builds
            t0 = time.perf_counter()
            b.set_target(target)
            if timed:
                rec["set_ms"].append(1e3 * (time.perf_counter() - t0))
            for k in plan.ks:
                guesses = starts_for(start, k)
                t1 = time.perf_counter()
                results = b.register(source, guesses)
                if timed:
                    rec["reg_ms"].setdefault(str(k), []).append(1e3 * (time.perf_counter() - t1))
                if rep == 0:
                    first, best = results[0], min(results, key=lambda r: r.nn_rmse)
                    rec[f"k{k}"] = {
                        "first_err": pose_error(first.pose, truth),
                        "best_err": pose_error(best.pose, truth),
                        "converged": first.converged,
                        "iterations": first.iterations,
                        "nn_rmse": first.nn_rmse,
                    }
    # Where custom's time goes: lookup build vs a cache hit vs the iterations.
    if VARIANTS[variant]["name"] == "custom" and cfg.get("nearest", "lookup") == "lookup":
        b = backends["M"]
        pid = next(p for p in ids if p[0] == "M")
        target = data[f"{pid}/target"]
        b.set_target(target[:64])
        t0 = time.perf_counter()
        b.set_target(target)
        t1 = time.perf_counter()
        b.set_target(target.copy())
        t2 = time.perf_counter()
        index = b.index  # type: ignore[attr-defined]
        h, w = index._labels.shape
        col = ((target[:, 0] - index._corner[0]) / index.cell).astype(np.int64)
        row = ((target[:, 1] - index._corner[1]) / index.cell).astype(np.int64)
        raster = np.full((h, w), 255, np.uint8)
        raster.reshape(-1)[row * w + col] = 0
        t3 = time.perf_counter()
        cv2.distanceTransformWithLabels(raster, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
        t4 = time.perf_counter()
        out["profile"] = {
            "build_ms": 1e3 * (t1 - t0),
            "cache_hit_ms": 1e3 * (t2 - t1),
            "dt_ms": 1e3 * (t4 - t3),
            "raster_px": h * w,
        }
    return out


def run_worker(args: argparse.Namespace) -> None:
    """Child process entry: one job, JSON on the last stdout line."""
    job = json.loads(args.worker)
    plan = Plan(**{**job["plan"], "ks": tuple(job["plan"]["ks"]), "threads": tuple(job["plan"]["threads"])})
    print(json.dumps(time_job(job["variant"], job["threads"], Path(job["problems"]), plan)))


def launch(variant: str, threads: int, cpus: list[int], problems: Path, plan: Plan) -> dict[str, Any] | str:
    """Run a job in a fresh process pinned to `cpus`; its result, or the error text."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    job = json.dumps({"variant": variant, "threads": threads, "problems": str(problems), "plan": asdict(plan)})
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", job],
        capture_output=True,
        text=True,
        env=env,
        preexec_fn=lambda: os.sched_setaffinity(0, cpus),
        check=False,
    )
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        return lines[-1] if lines else f"exit {proc.returncode}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def pooled(jobs: list[dict[str, Any]], key: str, k: int | None = None) -> np.ndarray:
    """All timing samples (ms) of one kind, pooled over problems and rounds."""
    samples: list[float] = []
    for job in jobs:
        for rec in job["problems"].values():
            samples += rec["set_ms"] if key == "set" else rec["reg_ms"].get(str(k), [])
    return np.array(samples)


def per_problem_median(jobs: list[dict[str, Any]], k: int) -> dict[str, float]:
    """Median register time (ms) of each problem over repeats and rounds."""
    out: dict[str, list[float]] = {}
    for job in jobs:
        for pid, rec in job["problems"].items():
            out.setdefault(pid, []).extend(rec["reg_ms"].get(str(k), []))
    return {pid: float(np.median(v)) for pid, v in out.items() if v}


def fmt(x: float, digits: int = 1) -> str:
    return f"{x:.{digits}f}"


def report(results: dict[tuple[str, int], list[dict[str, Any]]], errors: dict[str, str], plan: Plan, argv: str, env: str) -> str:
    """The Markdown report."""
    lines = [
        "# ICP backends: registration-only benchmark",
        "",
        f"Regenerate: `{argv}`",
        "",
        env,
        "",
        "Problems: "
        + ", ".join(f"{n}: {s.n_source} source pts, {s.roi} m ROI, {1e3 * s.map_resolution:g} mm/px" for n, s in SIZES.items())
        + f"; {plan.accuracy_seeds} seeds each ({plan.accuracy_seeds * len(SIZES)} problems for the errors, the first "
        f"{plan.seeds} of each size timed), curved two-lane roads (S) or a crossing of two "
        "(M, L), 4 mm source noise, 5 % clutter. "
        f"All backends: {plan.iterations} iterations max, max correspondence distance {plan.max_correspondence_distance} m, "
        f"tolerances {plan.tolerance:g} m / rad, scored by the shared `score_poses`. "
        f"Start {START_XY * 100:g} cm / {START_DEG:g}° off the truth (K starts: the localizer's lattice, spread "
        f"{LOCALIZER['spread_xy']} m / {LOCALIZER['spread_yaw_deg']}°, around it); "
        f"success = final pose within {SUCCESS_M * 100:g} cm and "
        f"{SUCCESS_DEG:g}°. Times: median / p95 over {plan.repeats} repeats x {plan.rounds} rounds x all problems, "
        "each (backend, threads) in its own process pinned to that many CPUs.",
        "",
    ]
    labels = [v for v in VARIANTS if any((v, t) in results for t in plan.threads)]
    k1 = plan.ks[0]
    ref: dict[int, float] = {}
    for t in plan.threads:
        if ("open3d", t) in results:
            ref[t] = float(np.median(pooled(results[("open3d", t)], "reg", k1)))
    lines += [
        f"## One start (K = {k1})",
        "",
        "| backend | threads | set_target ms median | register ms median | register ms p95 | register vs Open3D | "
        "set_target + register ms | pos err median mm | pos err p95 mm | yaw err median ° | success | converged |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v in labels:
        for t in plan.threads:
            if (v, t) not in results:
                continue
            jobs = results[(v, t)]
            st, rg = pooled(jobs, "set"), pooled(jobs, "reg", k1)
            acc = [rec[f"k{k1}"] for rec in jobs[0]["problems"].values()]
            pos = np.array([a["first_err"][0] for a in acc]) * 1e3
            yaw = np.degrees([a["first_err"][1] for a in acc])
            ok = np.mean((pos < SUCCESS_M * 1e3) & (yaw < SUCCESS_DEG))
            ratio = f"{ref[t] / np.median(rg):.2f}x faster" if t in ref else "n/a"
            lines.append(
                f"| {v} | {t} | {fmt(np.median(st))} | {fmt(np.median(rg), 2)} | {fmt(np.percentile(rg, 95), 2)} | {ratio} | "
                f"{fmt(np.median(st) + np.median(rg))} | {fmt(np.median(pos))} | {fmt(np.percentile(pos, 95))} | "
                f"{fmt(np.median(yaw), 2)} | {ok:.0%} | {np.mean([a['converged'] for a in acc]):.0%} |"
            )
    lines += [
        "",
        "`register vs Open3D`: Open3D's median register time divided by this row's (same thread count). "
        "`converged` is each library's own report (Open3D: the shared fixed-point check, strict at the tolerance).",
        "",
        "## K starts per problem (custom batched, libraries looping)",
        "",
        "| backend | threads | K | register ms median | register ms p95 | ms per start | vs Open3D | "
        "set_target + register ms | best-of-K success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v in labels:
        for t in plan.threads:
            if (v, t) not in results:
                continue
            jobs = results[(v, t)]
            st = float(np.median(pooled(jobs, "set")))
            for k in plan.ks:
                rg = pooled(jobs, "reg", k)
                o3d = results.get(("open3d", t))
                ratio = f"{np.median(pooled(o3d, 'reg', k)) / np.median(rg):.2f}x" if o3d else "n/a"
                acc = [rec[f"k{k}"]["best_err"] for rec in jobs[0]["problems"].values()]
                ok = np.mean([(e[0] < SUCCESS_M) and (np.degrees(e[1]) < SUCCESS_DEG) for e in acc])
                lines.append(
                    f"| {v} | {t} | {k} | {fmt(np.median(rg), 2)} | {fmt(np.percentile(rg, 95), 2)} | "
                    f"{fmt(np.median(rg) / k, 2)} | {ratio} | {fmt(st + np.median(rg))} | {ok:.0%} |"
                )
    lines += ["", "## Speed-up of custom over the fastest library backend", ""]
    lines += [
        "Per thread count and K: the library with the lowest median register time; custom's factor on register alone "
        "(median over the timed problems of the per-problem ratio of median times) and on set_target + register "
        "(ratio of the pooled medians).",
        "",
        "| threads | K | fastest library | its register ms | custom register ms | speed-up register | "
        "speed-up set_target + register |",
        "|---|---|---|---|---|---|---|",
    ]
    libs = [v for v in labels if VARIANTS[v]["name"] != "custom"]
    for t in plan.threads:
        if ("custom", t) not in results:
            continue
        cust = results[("custom", t)]
        cust_set = float(np.median(pooled(cust, "set")))
        for k in plan.ks:
            cand = [(float(np.median(pooled(results[(v, t)], "reg", k))), v) for v in libs if (v, t) in results]
            if not cand:
                continue
            best_ms, best = min(cand)
            lib_pp, cus_pp = per_problem_median(results[(best, t)], k), per_problem_median(cust, k)
            reg_ratio = np.median([lib_pp[p] / cus_pp[p] for p in cus_pp])
            lib_set = float(np.median(pooled(results[(best, t)], "set")))
            tot_ratio = (lib_set + best_ms) / (cust_set + float(np.median(pooled(cust, "reg", k))))
            lines.append(
                f"| {t} | {k} | {best} | {fmt(best_ms, 2)} | {fmt(np.median(pooled(cust, 'reg', k)), 2)} | "
                f"{reg_ratio:.1f}x | {tot_ratio:.1f}x |"
            )
    prof = [j["profile"] for j in results.get(("custom", plan.threads[0]), []) if "profile" in j]
    if prof:
        cust = results[("custom", plan.threads[0])]
        per_iter = [
            np.median(rec["reg_ms"][str(k1)]) / max(rec[f"k{k1}"]["iterations"], 1) * 1e3
            for pid, rec in cust[0]["problems"].items()
            if pid[0] == "M" and rec["reg_ms"].get(str(k1))
        ]
        iters = [rec[f"k{k1}"]["iterations"] for rec in cust[0]["problems"].values()]
        mpx = np.median([p["raster_px"] for p in prof]) / 1e6
        build, dt = np.median([p["build_ms"] for p in prof]), np.median([p["dt_ms"] for p in prof])
        lines += [
            "",
            "## Where custom's time goes",
            "",
            f"- set_target (an M problem: {SIZES['M'].roi} m ROI at 5 mm, a {mpx:.2f} Mpx raster): {fmt(build, 2)} ms, of which "
            f"OpenCV's labelled distance transform {fmt(dt, 2)} ms (the rest: rasterising, one gather of the table). "
            "Its cost follows the ROI's bounding-box area in pixels, not the point count. The same ROI again (cache hit: "
            f"one array comparison): {fmt(1e3 * np.median([p['cache_hit_ms'] for p in prof]), 0)} µs.",
            f"- register: about {fmt(np.median(per_iter), 0)} µs per iteration for one start of {SIZES['M'].n_source} points "
            f"(M problems), median {np.median(iters):.0f} iterations per start (K = {k1}); a K-batch costs much less than K "
            "separate starts because the per-call overhead is paid once per iteration; the shared scoring of the final "
            "poses is one more lookup pass.",
        ]
    if errors:
        lines += ["", "## Jobs that did not run", ""] + [f"- {k}: {v}" for k, v in errors.items()]
    return "\n".join(lines) + "\n"


def environment() -> str:
    """Versions and machine, one line."""
    from importlib import metadata

    import numpy

    versions = [f"numpy {numpy.__version__}", f"opencv {cv2.__version__}"]
    for package in ("open3d", "kiss-icp", "small_gicp"):
        try:
            versions.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{package} not installed")
    load = os.getloadavg()
    return (
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        + ", ".join(versions)
        + f"; load average at start {load[0]:.2f} (another process may share the CPUs)."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 problem per size, 1 repeat, K = 1 and 9, 1 thread, 1 round")
    parser.add_argument("--out", type=Path, help="also write the report to this Markdown file")
    parser.add_argument("--rounds", type=int, help="override the number of interleaved rounds")
    parser.add_argument("--variants", nargs="*", help=f"subset of {list(VARIANTS)}")
    parser.add_argument("--threads", nargs="*", type=int, help="override the thread counts")
    parser.add_argument("--iterations", type=int, help="override max_iterations (default: conf/backend/custom.yaml)")
    parser.add_argument("--max-distance", type=float, help="override max_correspondence_distance (default: custom.yaml)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        run_worker(args)
        return
    plan = QUICK if args.quick else FULL
    if args.rounds:
        plan = Plan(**{**asdict(plan), "rounds": args.rounds})
    if args.threads:
        plan = Plan(**{**asdict(plan), "threads": tuple(args.threads)})
    if args.iterations:
        plan = Plan(**{**asdict(plan), "iterations": args.iterations})
    if args.max_distance:
        plan = Plan(**{**asdict(plan), "max_correspondence_distance": args.max_distance})
    variants = args.variants or list(VARIANTS)
    cpus = sorted(os.sched_getaffinity(0))
    env = environment()
    results: dict[tuple[str, int], list[dict[str, Any]]] = {}
    errors: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        problems = Path(tmp) / "problems.npz"
        write_problems(problems, plan)
        for rnd in range(plan.rounds):
            for t in plan.threads:
                if t > len(cpus):
                    continue
                pinned = [cpus[(rnd + i) % len(cpus)] for i in range(t)]
                for v in variants:
                    t0 = time.perf_counter()
                    out = launch(v, t, pinned, problems, plan)
                    took = time.perf_counter() - t0
                    print(f"round {rnd + 1}/{plan.rounds} {v} threads={t} cpus={pinned}: {took:.0f} s", file=sys.stderr)
                    if isinstance(out, str):
                        errors[f"{v} threads={t}"] = out
                    else:
                        results.setdefault((v, t), []).append(out)
    argv = "python benchmarks/registration.py" + (" --quick" if args.quick else "") + (f" --out {args.out}" if args.out else "")
    if args.rounds:
        argv += f" --rounds {args.rounds}"
    if args.threads:
        argv += " --threads " + " ".join(map(str, args.threads))
    if args.iterations:
        argv += f" --iterations {args.iterations}"
    if args.max_distance:
        argv += f" --max-distance {args.max_distance}"
    if args.variants:
        argv += " --variants " + " ".join(repr(v) if " " in v else v for v in args.variants)
    text = report(results, errors, plan, argv, env)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
