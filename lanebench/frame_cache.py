"""A recording's frames, decoded once, kept on disk as one raw array: the jobs of a sweep decode each image once.

Every job of a sweep reads the same recording, and each would decode every JPEG / PNG again (about 1.4 ms a
640x480 JPEG: a sixth of a paper-localizer frame, work a second worker repeats instead of sharing). The first
job that reads them also writes the frames it reads, as decoded, to <cache_dir>/frames/<key>.npy (key: those
frames' paths, sizes and modification times, and the camera's image size); the jobs after it read each frame
from that file with one read call (0.04 ms against 1.4 ms to decode), and the OS keeps one copy of its pages for
all of them. The file is written under a temporary name and
renamed when every frame is in, so that no job reads half a cache (a job that starts while another writes it
decodes without writing); frames that could not be decoded are listed
beside it and read (and reported) again from their files. Past `limit_mb` of caches the oldest are removed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

LIMIT_MB = 4096  # all frame caches together (dataset.frame_cache_mb)


@dataclass(frozen=True)
class FrameCache:
    """Where one recording's decoded frames live: `<key>.npy` (n x H x W x 3 uint8) and `<key>.bad.npy`."""

    path: Path
    shape: tuple[int, int, int, int]
    limit_mb: float = LIMIT_MB

    @classmethod
    def of(cls, directory: Path, frame_paths: list[Path], height: int, width: int, limit_mb: float = LIMIT_MB) -> FrameCache:
        digest = hashlib.sha256(f"{height}x{width}".encode())
        for path in frame_paths:
            try:
                stat = path.stat()
                digest.update(f"{path.resolve()}\0{stat.st_size}\0{stat.st_mtime_ns}\0".encode())
            except OSError:
                digest.update(f"{path}\0missing\0".encode())
        return cls(directory / f"{digest.hexdigest()[:24]}.npy", (len(frame_paths), height, width, 3), limit_mb)

    @property
    def bad_path(self) -> Path:
        return self.path.with_suffix(".bad.npy")

    @property
    def megabytes(self) -> float:
        return float(np.prod(self.shape)) / 2**20

    def load(self) -> StoredFrames | None:
        """The complete cache opened for reading, or None if there is none (or it is not this recording's shape)."""
        try:
            frames = np.load(self.path, mmap_mode="r")  # the header: shape, dtype and where the pixels start
            bad = np.load(self.bad_path)
            fh = self.path.open("rb")
        except (OSError, ValueError, EOFError):
            return None
        if frames.shape != self.shape or frames.dtype != np.uint8:
            fh.close()
            return None
        return StoredFrames(fh, int(frames.offset), self.shape[1:], frozenset(int(i) for i in bad))

    def writer(self) -> CacheWriter | None:
        """A writer for this cache, or None when it would not fit (`limit_mb`, or the disk's free space)."""
        directory = self.path.parent
        try:
            directory.mkdir(parents=True, exist_ok=True)
            free_mb = shutil.disk_usage(directory).free / 2**20
        except OSError:
            return None
        if self.megabytes > self.limit_mb or self.megabytes > 0.5 * free_mb or self._being_written():
            return None
        self._make_room(directory)
        tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.tmp.npy")
        try:
            return CacheWriter(self, tmp, np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=self.shape))
        except OSError:
            tmp.unlink(missing_ok=True)
            return None

    def _being_written(self) -> bool:
        """Whether a live process is writing this cache now (two jobs that start together: the second just decodes);
        the temporary files of writers that died are removed."""
        for tmp in self.path.parent.glob(f".{self.path.stem}.*.tmp.npy"):
            pid = tmp.name.split(".")[-3]
            if pid.isdigit() and _alive(int(pid)):
                return True
            tmp.unlink(missing_ok=True)
        return False

    def _make_room(self, directory: Path) -> None:
        """Remove the oldest complete caches until this one fits within `limit_mb` beside the rest (another job's
        file still being written is not ours to remove)."""
        caches = []
        for path in directory.glob("*.npy"):
            if path.name.startswith(".") or path.name.endswith(".bad.npy"):
                continue
            try:
                caches.append((path.stat(), path))
            except OSError:  # removed meanwhile
                continue
        caches.sort(key=lambda entry: entry[0].st_mtime)
        total = sum(stat.st_size for stat, _ in caches) / 2**20
        for stat, old in caches:
            if total + self.megabytes <= self.limit_mb:
                break
            total -= stat.st_size / 2**20
            old.unlink(missing_ok=True)
            old.with_suffix(".bad.npy").unlink(missing_ok=True)


@dataclass
class StoredFrames:
    """A complete cache open for reading: frame i is one read at `offset` + i frame sizes (no decoding, no mapping)."""

    fh: BinaryIO
    offset: int
    frame_shape: tuple[int, int, int]
    bad: frozenset[int]  # frames that could not be decoded when the cache was written

    def read(self, i: int) -> np.ndarray:
        image = np.empty(self.frame_shape, np.uint8)
        size = image.nbytes
        self.fh.seek(self.offset + i * size)
        if self.fh.readinto(memoryview(image).cast("B")) != size:
            raise OSError(f"{self.fh.name}: frame {i} is cut short")
        return image

    def close(self) -> None:
        self.fh.close()


@dataclass
class CacheWriter:
    """Frames written as they are decoded; `finish` makes the cache visible once all of them are in."""

    cache: FrameCache
    tmp: Path
    frames: np.ndarray
    written: int = field(default=0, init=False)  # frames put so far
    _bad: list[int] = field(default_factory=list, init=False)  # the undecodable ones

    def put(self, i: int, image: np.ndarray | None) -> np.ndarray | None:
        """Store frame i as decoded (None: undecodable) and pass it on; frames come in order."""
        if image is None:
            self._bad.append(i)
        else:
            self.frames[i] = image
        self.written = i + 1
        return image

    def finish(self) -> None:
        """Rename the file into place if every frame was put, else drop it (an interrupted or partial read)."""
        complete = self.written == self.cache.shape[0]
        try:
            if complete:
                self.frames.flush()
                bad_tmp = self.tmp.with_name(f"{self.tmp.stem}.bad.npy")
                np.save(bad_tmp, np.array(self._bad, np.int64))
                os.replace(bad_tmp, self.cache.bad_path)  # before the frames: a cache whose frames exist is complete
                os.replace(self.tmp, self.cache.path)
        except OSError:
            complete = False
        finally:
            del self.frames
            if not complete:
                self.tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, another user's
        return True
    return True
