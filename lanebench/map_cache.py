"""Disk cache of a map's set-up products (aerial features, LaneMap), keyed by the map file and the settings
that shaped them: the jobs of a sweep and repeated runs on one map decode and extract it once, and a large
map's set-up is paid once per machine. `dataset.cache_dir=''` turns it off."""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from lanebench.recording import MapInfo

# code of the products (the pipeline chooses what goes in: the LaneMap's unknown regions, its band)
SOURCES = ("lanebench.features.aerial", "lanebench.features.segment", "lanebench.lanemap", "lanebench.pipeline")
T = TypeVar("T")


@functools.cache
def code_digest() -> str:
    """Digest of the modules that compute the cached products: editing one of them invalidates the cache."""
    digest = hashlib.sha256()
    for name in SOURCES:
        digest.update(Path(str(importlib.import_module(name).__file__)).read_bytes())
    return digest.hexdigest()[:16]


def map_key(info: MapInfo, *settings: object) -> str:
    """Digest of the map image (path, size, modification time), its placement, the settings' reprs and the code."""
    stat = info.image.stat()
    fields = [code_digest(), str(info.image.resolve()), stat.st_size, stat.st_mtime_ns]
    fields += [info.resolution, list(info.origin), info.height, info.width, [repr(s) for s in settings]]
    return hashlib.sha256(json.dumps(fields).encode()).hexdigest()[:24]


def cache_directory(cache_dir: str | None) -> Path | None:
    """<cache_dir>/maps, or None when the cache is off (no or empty cache_dir)."""
    return Path(cache_dir).expanduser() / "maps" if cache_dir else None


def cached(directory: Path | None, key: str, build: Callable[[], T]) -> T:
    """`build()`, or the result an earlier call with the same key saved under `directory` (None: no cache).

    The file is written to a temporary name and renamed, so that parallel jobs never read half a file;
    an unreadable one (interrupted disk, older Python) is rebuilt."""
    if directory is None:
        return build()
    path = directory / f"{key}.pkl"
    if path.is_file():
        try:
            with path.open("rb") as fh:
                return pickle.load(fh)
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError):
            pass
    value = build()
    directory.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as fh:
        pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return value
