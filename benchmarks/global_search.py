"""Time one global search (branch and bound over the whole map, every heading) against the map's area.

The default recording's map (oval, 5 mm pixels) is tiled 1x1, 2x1, 2x2 and 4x4 (1x, 2x, 4x and 16x its
area); each size is searched with the clouds of a few frames: CPU seconds of the search alone (one thread,
so one core's time even when other work shares the machine) and its wall time, and the one-off grid build.
Tiling repeats the track, so every tile adds its own copies of every hypothesis: the worst case for
branch and bound (a map of one long, varied road would prune better).

    python benchmarks/global_search.py [--frames 5] [--out results/global_search_timing.md]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pandas as pd

from lanebench.config import compose
from lanebench.lanemap import LaneMap
from lanebench.localizers.global_search import GlobalSearch
from lanebench.pipeline import build_pipeline

TILES = ((1, 1), (2, 1), (2, 2), (4, 4))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    pipe = build_pipeline(compose(["localizer=robust", "logging.progress=false"]))
    loc = pipe.robust()
    frames = np.linspace(0, len(pipe.recording) - 1, args.frames).round().astype(int)
    clouds = [loc.measurement(pipe.extractor.extract(pipe.recording.image(int(i))), None)[:2] for i in frames]
    base = pipe.recording.map_info
    f = loc.field.settings
    rows = []
    for ty, tx in TILES:
        info = replace(base, height=base.height * ty, width=base.width * tx)
        mask = np.tile(pipe.aerial.mask, (ty, tx))
        lanemap = LaneMap.build(mask, info, np.tile(pipe.aerial.glare, (ty, tx)))
        t0 = time.process_time()
        ref = loc.global_search
        gs = GlobalSearch.for_map(lanemap, f.sigma, f.gate, ref.max_range, ref.separation, road=ref.road)
        build = time.process_time() - t0
        times, walls, scored = [], [], []
        for pts, cls in clouds:
            thin, tc = gs.thin(pts, cls)
            t0, w0 = time.process_time(), time.perf_counter()
            r = gs.search(thin, tc, gs.margin(len(thin), loc.probability), loc.settings.max_hypotheses)
            times.append(time.process_time() - t0)
            walls.append(time.perf_counter() - w0)
            scored.append(r.n_scored)
        w, h = info.width * info.resolution, info.height * info.resolution
        rows.append(
            {
                "map": f"{w:.1f} m x {h:.1f} m",
                "area m2": w * h,
                "area x": tx * ty,
                "pixels (5 mm)": info.width * info.height,
                "grid build CPU s": build,
                "search CPU s (median)": float(np.median(times)),
                "search CPU s (max)": float(np.max(times)),
                "search wall s (median)": float(np.median(walls)),
                "nodes scored (median)": int(np.median(scored)),
            }
        )
        print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    md = table.to_markdown(index=False, floatfmt=".3g")
    print(md)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        head = f"Regenerate: `python benchmarks/global_search.py --frames {args.frames} --out {args.out}`\n\n"
        args.out.write_text(head + md + "\n")


if __name__ == "__main__":
    main()
