"""The shared recording format: loading, lazy frames, TUM export, and one-line errors for bad input."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lanebench.errors import RecordingError
from lanebench.frame_cache import FrameCache
from lanebench.recording import Trajectory, load_recording, write_tum


def copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "rec"
    shutil.copytree(src, dst)
    return dst


def test_loads_handmade_recording(handmade_recording: Path) -> None:
    rec = load_recording(handmade_recording)
    assert len(rec) == 12 and rec.name == "handmade"
    assert rec.map_info.resolution == pytest.approx(0.005)
    assert rec.map_info.extent == pytest.approx((-1.0, 5.0, -1.5, 1.5))
    assert rec.groundtruth is not None and len(rec.groundtruth) == 12
    assert rec.image(3).shape == (240, 320, 3)
    assert rec.lane_width == pytest.approx(0.30)
    # ROS map_server convention: pixel (0, H-1) is the lower-left corner cell
    np.testing.assert_allclose(rec.map_info.pixel_to_world(np.array([0]), np.array([599]))[0], [-0.9975, -1.4975])


def test_map_pixel_world_round_trip(handmade_recording: Path) -> None:
    info = load_recording(handmade_recording).map_info
    pts = np.array([[0.3, -0.2], [4.1, 1.2]])
    uv = info.world_to_pixel(pts)
    np.testing.assert_allclose(info.pixel_to_world(uv[:, 0], uv[:, 1]), pts, atol=1e-12)


def test_tum_export(tmp_path: Path) -> None:
    traj = Trajectory.from_poses(np.arange(2), np.array([0.0, 0.1]), np.array([[1.0, 2.0, 0.0], [1.5, 2.5, np.pi / 2]]))
    write_tum(tmp_path / "t.tum", traj)
    rows = [list(map(float, line.split())) for line in (tmp_path / "t.tum").read_text().splitlines()]
    assert len(rows) == 2 and len(rows[0]) == 8
    np.testing.assert_allclose(rows[1], [0.1, 1.5, 2.5, 0.0, 0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)


BAD_CASES = [
    ("missing map image", lambda r: (r / "map.png").unlink(), "map.png", "missing"),
    ("missing frame image", lambda r: sorted((r / "frames").iterdir())[0].unlink(), "frames.csv", "lists 12 frames"),
    (
        "corrupt frame image",
        lambda r: sorted((r / "frames").iterdir())[0].write_bytes(b"not an image"),
        "000000.jpg",
        "cannot decode",
    ),
    ("malformed yaml", lambda r: (r / "camera.yaml").write_text("fx: [1, 2\nfy: 3"), "camera.yaml", "malformed YAML"),
    (
        "zero resolution",
        lambda r: (r / "map.yaml").write_text("image: map.png\nresolution: 0\norigin: [0, 0, 0]\n"),
        "map.yaml",
        "> 0",
    ),
    ("negative fx", lambda r: _edit(r / "camera.yaml", "fx: 200.0", "fx: -5"), "camera.yaml", "'fx' must be > 0"),
    ("map yaw", lambda r: _edit(r / "map.yaml", "0.0]", "0.3]"), "map.yaml", "yaw must be 0"),
    ("malformed csv", lambda r: _edit(r / "groundtruth.csv", "3,0.300", "3,abc"), "groundtruth.csv", "non-numeric"),
    ("gt row missing", lambda r: _drop_last_line(r / "groundtruth.csv"), "groundtruth.csv", "has 11 rows"),
    ("missing column", lambda r: _edit(r / "frames.csv", "frame,timestamp", "frame,time"), "frames.csv", "missing column"),
    ("missing index key", lambda r: _edit(r / "dataset.yaml", "camera: camera.yaml", ""), "dataset.yaml", "'camera'"),
    ("image size mismatch", lambda r: _edit(r / "camera.yaml", "width: 320", "width: 640"), "000000.jpg", "camera.yaml says"),
]


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def _drop_last_line(path: Path) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")


@pytest.mark.parametrize(("label", "breaker", "names", "says"), BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_recordings_give_one_clear_error(
    handmade_recording: Path, tmp_path: Path, label: str, breaker, names: str, says: str
) -> None:
    rec = copy(handmade_recording, tmp_path)
    breaker(rec)
    with pytest.raises(RecordingError) as info:
        load_recording(rec)
    message = str(info.value)
    assert "\n" not in message
    assert names in message and says in message, message


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        load_recording(tmp_path / "nope")


def test_prefetched_frames_are_the_frames_in_order(handmade_recording: Path, tmp_path: Path) -> None:
    """The reader thread yields try_image(i) for every i in order, a bad frame as None; strict raises at it."""
    root = copy(handmade_recording, tmp_path)
    rec = load_recording(root)
    bad = sorted((root / "frames").iterdir())[5]
    bad.write_bytes(bad.read_bytes()[:100])  # truncated
    for depth in (1, 3, 50):
        got = list(rec.prefetched(len(rec), depth=depth))
        assert [g is None for g in got] == [i == 5 for i in range(len(rec))]
        assert all(np.array_equal(g, rec.image(i)) for i, g in enumerate(got) if g is not None)
    rec.strict = True
    frames = rec.prefetched(len(rec))
    assert sum(1 for _, _ in zip(range(5), frames, strict=False)) == 5  # frames before the bad one arrive
    with pytest.raises(RecordingError, match=bad.name):
        next(frames)


def complete(cache: FrameCache) -> bool:
    """Whether the cache holds all its frames (opened and closed again)."""
    stored = cache.load()
    if stored is not None:
        stored.close()
    return stored is not None


def test_frame_cache_is_filled_by_a_whole_read_and_then_replaces_decoding(handmade_recording: Path, tmp_path: Path) -> None:
    """The first read of the frames stores them; the next read gets the same frames from the cache (a frame file
    overwritten in place with the same size and time is still served as cached); a bad frame stays flagged."""
    root = copy(handmade_recording, tmp_path)
    rec = load_recording(root)
    bad = sorted((root / "frames").iterdir())[5]
    bad.write_bytes(bad.read_bytes()[:100])  # truncated
    k = rec.camera.intrinsics
    cache = FrameCache.of(tmp_path / "frames", rec.frame_paths, k.height, k.width)
    first = list(rec.prefetched(len(rec), cache=cache))
    assert cache.path.is_file() and complete(cache)
    assert np.array_equal(np.load(cache.bad_path), [5])
    decoded = rec.image(2)
    good = sorted((root / "frames").iterdir())[2]
    stat = good.stat()
    good.write_bytes(b"\xff" * stat.st_size)  # same size ...
    os.utime(good, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # ... and time: the cache cannot tell
    again = list(rec.prefetched(len(rec), cache=cache))
    assert np.array_equal(again[2], decoded)  # from the cache, not the (now undecodable) file
    assert [g is None for g in again] == [g is None for g in first] == [i == 5 for i in range(len(rec))]
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True) if a is not None)
    rec.strict = True  # a cached bad frame is read again from its file: strict still stops at it
    with pytest.raises(RecordingError, match=bad.name):
        list(rec.prefetched(len(rec), cache=cache))


def test_frame_cache_keeps_nothing_of_an_interrupted_read_and_follows_the_files(handmade_recording: Path, tmp_path: Path) -> None:
    root = copy(handmade_recording, tmp_path)
    rec = load_recording(root)
    k = rec.camera.intrinsics
    directory = tmp_path / "frames"
    cache = FrameCache.of(directory, rec.frame_paths, k.height, k.width)
    frames = rec.prefetched(len(rec), cache=cache)
    next(frames), next(frames)
    frames.close()  # interrupted
    assert not complete(cache) and not list(directory.iterdir())
    list(rec.prefetched(len(rec), cache=cache))
    assert complete(cache)
    frame = rec.frame_paths[0]
    frame.write_bytes(frame.read_bytes() + b"\0")  # a changed frame is another cache
    assert FrameCache.of(directory, rec.frame_paths, k.height, k.width).path != cache.path
    assert FrameCache.of(directory, rec.frame_paths[:4], k.height, k.width).path != cache.path
    small = FrameCache.of(directory, rec.frame_paths, k.height, k.width, limit_mb=cache.megabytes / 2)
    assert small.writer() is None  # over the limit: not cached, read as usual
    other = FrameCache.of(directory, rec.frame_paths[:3], k.height, k.width)
    writing = other.writer()  # this process writes it ...
    assert writing is not None and other.writer() is None  # ... so a second job would only decode
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    writing.tmp.rename(writing.tmp.with_name(writing.tmp.name.replace(f".{os.getpid()}.", f".{dead.stdout.strip()}.")))
    assert other.writer() is not None  # a dead writer's file is no obstacle (and is removed)


def test_frame_caches_past_the_limit_remove_the_oldest(handmade_recording: Path, tmp_path: Path) -> None:
    rec = load_recording(handmade_recording)
    k = rec.camera.intrinsics
    directory = tmp_path / "frames"
    one = FrameCache.of(directory, rec.frame_paths[:4], k.height, k.width)
    limit = 2.0 * one.megabytes
    caches = [FrameCache.of(directory, rec.frame_paths[:n], k.height, k.width, limit_mb=limit) for n in (4, 3, 2)]
    for cache in caches:
        list(rec.prefetched(cache.shape[0], cache=cache))
    assert not complete(caches[0])  # 4 + 3 + 2 frames > 2 x 4: the oldest went
    assert complete(caches[1]) and complete(caches[2])
    writing = FrameCache.of(directory, rec.frame_paths[:1], k.height, k.width, limit_mb=limit).writer()
    assert writing is not None
    os.utime(writing.tmp, (0, 0))  # the oldest file there
    FrameCache.of(directory, rec.frame_paths[:5], k.height, k.width, limit_mb=limit).writer()  # makes room ...
    assert writing.tmp.is_file()  # ... among complete caches only: a file still being written stays
