"""Bad data and faults (issue 11): nothing non-finite gets in, a sweep never loses its table, resume is
keyed on the data, one job one folder, a bad frame does not abort a run, ambiguities are caught, every
input error is one line, common interop quirks are accepted, and the first hour is smooth."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from lanebench import config
from lanebench.config import compose, config_fingerprint, safe_dirname, validate
from lanebench.errors import ConfigError, RecordingError
from lanebench.recording import load_recording
from tests.interrupt import interruptible

ROOT = Path(__file__).resolve().parent.parent
QUIET = ["logging.progress=false", "logging.rerun=false"]


def lanebench(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lanebench", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def error_lines(out: subprocess.CompletedProcess[str]) -> list[str]:
    assert "Traceback" not in out.stderr, out.stderr
    return [line for line in out.stderr.splitlines() if line.startswith("lanebench: error:")]


@pytest.fixture
def rec(handmade_recording: Path, tmp_path: Path) -> Path:
    """A private copy of the 12-frame hand-made recording, to damage."""
    return Path(shutil.copytree(handmade_recording, tmp_path / "rec"))


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (old, text)
    path.write_text(text.replace(old, new))


def folder_cfg(rec: Path, *overrides: str):
    return compose(["dataset=folder", f"dataset.path={rec}", *QUIET, *overrides])


# ---------------------------------------------------------------- 1. nothing non-finite gets in


@pytest.mark.parametrize(
    ("file", "old", "new"),
    [
        ("dataset.yaml", r"initial_pose: \[.*\]", "initial_pose: [.nan, 0.0, 0.0]"),
        ("map.yaml", r"origin: \[.*\]", "origin: [.nan, 0.0, 0.0]"),
        ("camera.yaml", r"distortion:\n- 0", "distortion:\n- .inf"),
    ],
)
def test_non_finite_recording_numbers_are_refused(rec: Path, file: str, old: str, new: str) -> None:
    path = rec / file
    text = path.read_text()
    assert re.search(old, text), text
    path.write_text(re.sub(old, new, text, count=1))
    with pytest.raises(RecordingError, match=re.escape(str(path))) as err:
        load_recording(rec)
    assert "finite" in str(err.value)


@pytest.mark.parametrize(
    ("override", "key", "says"),
    [
        ("localizer.initial_pose=[nan,0,0]", "localizer.initial_pose[0]", "finite"),
        ("localizer.init_perturbation=[0,inf,0]", "localizer.init_perturbation[1]", "finite"),
        ("backend.max_iterations=abc", "backend.max_iterations", "integer"),
        ("dataset.max_frames=abc", "dataset.max_frames", "integer"),
        ("seed=abc", "seed", "integer"),
        ("localizer.init_perturbation=[1]", "localizer.init_perturbation", "list of 3"),
        ("localizer.n_initial=2.9", "localizer.n_initial", "integer"),
        ("dataset.world.n_boxes=2.9", "dataset.world.n_boxes", "integer"),
        ("bev.resolution=inf", "bev.resolution", "finite"),
        ("backend.cell=nan", "backend.cell", "finite"),
        ("logging.jpeg_quality=500", "logging.jpeg_quality", "within"),
        ("extractor.onboard.scale=fast", "extractor.onboard.scale", "auto"),
        ("+localizer.glare_from_contrast=maybe", "localizer.glare_from_contrast", "true or false"),
        ("dataset.frame_cache=sometimes", "dataset.frame_cache", "auto, true or false"),
        ("dataset.frame_cache_mb=-1", "dataset.frame_cache_mb", ">= 0"),
    ],
)
def test_every_config_value_is_type_checked_once(override: str, key: str, says: str) -> None:
    with pytest.raises(ConfigError) as err:
        validate(compose([override]))
    assert err.value.key == key and says in err.value.problem, str(err.value)


def test_default_and_sweep_configs_validate() -> None:
    for overrides in ([], ["dataset=folder", "dataset.path=/x"], ["backend=small_gicp"], ["+sweep=smoke"], ["+sweep=paper_axes"]):
        validate(compose(overrides))


def test_nan_initial_pose_is_one_line_and_leaves_nothing(rec: Path, tmp_path: Path) -> None:
    out = lanebench("dataset=folder", f"dataset.path={rec}", "localizer.initial_pose=[nan,0,0]", *QUIET, cwd=tmp_path)
    assert out.returncode == 2 and len(error_lines(out)) == 1 and "localizer.initial_pose" in out.stderr
    assert not (tmp_path / "outputs").exists()  # a run rejected before it started leaves no folder behind


# ---------------------------------------------------------------- 2. a sweep never loses its table


def test_sweep_of_failing_jobs_writes_its_table_and_exits_non_zero(rec: Path, tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    out = lanebench(
        "-m",
        "dataset=folder",
        f"dataset.path={rec}",
        "localizer.n_initial=0,-1",
        f"hydra.sweep.dir={sweep_dir}",
        *QUIET,
        cwd=tmp_path,
    )
    assert out.returncode == 1, out.stderr
    assert "2 of 2 jobs failed" in out.stderr and "Traceback" not in out.stderr
    runs = pd.read_csv(sweep_dir / "runs.csv")
    assert list(runs.status) == ["failed", "failed"] and runs.error.str.contains("localizer.n_initial").all()
    assert (sweep_dir / "aggregate.md").is_file()


def test_unexpected_exception_fails_one_job_not_the_sweep(rec: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lanebench.app
    from lanebench.__main__ import main

    real_run = lanebench.app.run

    def flaky_run(cfg, out_dir, **kw):  # a bug in one configuration only
        if cfg.localizer.n_initial == 5:
            raise RuntimeError("boom in the middle of a frame")
        return real_run(cfg, out_dir, **kw)

    monkeypatch.setattr(lanebench.app, "run", flaky_run)
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")  # main() sets it; monkeypatch restores it afterwards
    monkeypatch.chdir(tmp_path)
    sweep_dir = tmp_path / "sweep"
    argv = ["lanebench", "-m", "dataset=folder", f"dataset.path={rec}", "localizer.n_initial=1,5,9", "dataset.max_frames=2"]
    monkeypatch.setattr(sys, "argv", [*argv, f"hydra.sweep.dir={sweep_dir}", *QUIET])
    with pytest.raises(SystemExit) as exit_:
        main()
    assert exit_.value.code == 1
    runs = pd.read_csv(sweep_dir / "runs.csv").set_index("localizer.n_initial")
    assert runs.loc[1, "status"] == "ok" and runs.loc[9, "status"] == "ok"  # the jobs after the failing one still ran
    assert runs.loc[5, "status"] == "failed" and runs.loc[5, "error"] == "RuntimeError: boom in the middle of a frame"
    failed = sweep_dir / runs.loc[5, "job"]
    assert failed.name.startswith("dataset.max_frames=2,dataset.path=rec,dataset=folder,localizer.n_initial=5,")  # readable
    assert "flaky_run" in json.loads((failed / "error.json").read_text())["traceback"]
    assert "frames_flagged" in pd.read_csv(sweep_dir / "aggregate.csv").columns  # each row's health, not only ok/failed


def test_lookup_answers_more_than_32767_queries_per_row_or_column() -> None:
    from lanebench.registration.nearest import GridLookup, to_local

    rng = np.random.default_rng(0)
    index = GridLookup(rng.uniform(0, 2, (3000, 2)), cell=0.005)
    queries = to_local(index, rng.uniform(0, 2, (2, 40000, 2)))
    pieces = np.concatenate([index.nearest_local(queries[:, i : i + 10000]) for i in range(0, 40000, 10000)], axis=1)
    np.testing.assert_array_equal(index.nearest_local(queries), pieces)  # cv2.remap alone refuses >= 32767 columns
    np.testing.assert_array_equal(index.nearest_local(queries.T.copy()), pieces.T)  # ... and rows


def test_lookup_icp_registers_40000_source_points() -> None:
    from lanebench.registration import CustomIcp, IcpSettings

    rng = np.random.default_rng(1)
    s = np.linspace(0, 3, 600)
    target = np.concatenate([np.column_stack([s, np.full_like(s, y)]) for y in (-0.3, 0.0, 0.3)])
    source = target[rng.integers(0, len(target), 40000)] + rng.normal(0, 0.002, (40000, 2)) + [0.02, 0.01]
    icp = CustomIcp(IcpSettings(30, 0.05, 1e-5, 1e-5), nearest="lookup", cell=0.005)
    icp.set_target(target)
    (result,) = icp.register(source, np.zeros((1, 3)))
    assert abs(result.pose[1] + 0.01) < 0.003 and np.isfinite(result.nn_rmse)


# ---------------------------------------------------------------- 3. resume is keyed on the data too


def test_fingerprint_follows_the_recording_data(rec: Path) -> None:
    cfg = folder_cfg(rec)
    before = config_fingerprint(cfg)
    assert config_fingerprint(folder_cfg(rec)) == before  # stable while nothing changes
    edit(rec / "groundtruth.csv", "\n1,", "\n1,")  # same text, so the same digest
    assert config_fingerprint(cfg) == before
    gt = (rec / "groundtruth.csv").read_text().splitlines()
    gt[3] = gt[3][:-1] + ("1" if gt[3][-1] != "1" else "2")  # the user corrects one yaw
    (rec / "groundtruth.csv").write_text("\n".join(gt) + "\n")
    edited = config_fingerprint(cfg)
    assert edited != before
    frame = rec / "frames" / "000004.jpg"
    time.sleep(0.01)
    frame.write_bytes(frame.read_bytes())  # replaced by a file with the same bytes: new mtime
    assert config_fingerprint(cfg) != edited


def test_fingerprint_follows_the_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A finished run of other code is not reused: its fingerprint differs."""
    cfg = compose([])
    before = config_fingerprint(cfg)
    package = tmp_path / "lanebench"
    shutil.copytree(Path(config.__file__).parent, package)
    copy = package / "config.py"
    monkeypatch.setattr(config, "__file__", str(copy))
    config.code_version.cache_clear()
    try:
        assert config_fingerprint(cfg) == before  # the same source, wherever it sits
        copy.write_text(copy.read_text() + "\n# an edit\n")
        config.code_version.cache_clear()
        assert config_fingerprint(cfg) != before
    finally:
        monkeypatch.undo()
        config.code_version.cache_clear()


# ---------------------------------------------------------------- 4. one job, one folder


def test_job_folders_are_unique_per_combination() -> None:
    a, b = safe_dirname("c/a_b"), safe_dirname("c_a/b")
    assert a != b and a.startswith("c_a_b-") and "/" not in a + b
    assert safe_dirname("dataset.path=/data/run1,seed=0").startswith("dataset.path=run1,seed=0-")
    long = ",".join(f"dataset.world.knob{i}={i}" for i in range(30))
    assert safe_dirname(long) != safe_dirname(long + "0") and len(safe_dirname(long)) < 140
    assert safe_dirname("x=1") == safe_dirname("x=1")  # stable: a rerun finds its folder again


# ---------------------------------------------------------------- 5. a bad frame in the middle does not abort the run


def damage_frames(rec: Path) -> dict[int, str]:
    frames = rec / "frames"
    data = (frames / "000003.jpg").read_bytes()
    (frames / "000003.jpg").write_bytes(data[: len(data) // 2])  # truncated: libjpeg "decodes" it with a warning
    (frames / "000005.jpg").write_bytes(b"not an image at all")
    cv2.imwrite(str(frames / "000007.jpg"), np.zeros((100, 100, 3), np.uint8))  # wrong size
    return {3: "truncated JPEG", 5: "cannot decode", 7: "100x100"}


def test_unreadable_frames_are_flagged_and_the_run_completes(rec: Path, tmp_path: Path) -> None:
    bad = damage_frames(rec)
    run_dir = tmp_path / "run"
    out = lanebench("dataset=folder", f"dataset.path={rec}", f"hydra.run.dir={run_dir}", *QUIET, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    warnings = [line for line in out.stderr.splitlines() if line.startswith("lanebench: warning:")]
    for i, says in bad.items():
        assert any(f"{i:06d}.jpg" in w and says in w for w in warnings), out.stderr
    table = pd.read_csv(run_dir / "per_frame.csv")
    assert list(table.index[table.status == "unreadable"]) == sorted(bad)
    row = table.loc[3]
    assert (row.x, row.y, row.yaw) == (row.pred_x, row.pred_y, row.pred_yaw)  # prediction kept
    assert json.loads((run_dir / "metrics.json").read_text())["frames_flagged"] >= 3
    strict = lanebench(
        "dataset=folder", f"dataset.path={rec}", "dataset.strict=true", f"hydra.run.dir={tmp_path / 's'}", *QUIET, cwd=tmp_path
    )
    assert strict.returncode == 2 and "000003.jpg: truncated JPEG" in error_lines(strict)[0]


def test_every_frame_is_checked_against_camera_yaml(rec: Path) -> None:
    damage_frames(rec)
    recording = load_recording(rec)
    assert [i for i in range(len(recording)) if recording.try_image(i) is None] == [3, 5, 7]
    recording.strict = True
    with pytest.raises(RecordingError, match=r"000007\.jpg: image is 100x100 but camera\.yaml says 320x240"):
        recording.try_image(7)


# ---------------------------------------------------------------- 6. ambiguities are caught


def test_unpadded_frame_names_sort_numerically(rec: Path) -> None:
    for p in sorted((rec / "frames").iterdir()):
        p.rename(p.with_name(f"{int(p.stem)}.jpg"))
    names = [p.name for p in load_recording(rec).frame_paths]
    assert names == [f"{i}.jpg" for i in range(12)]  # text order would put 10.jpg and 11.jpg after 1.jpg


def test_degrees_and_shifted_timestamps_in_groundtruth_are_warned(rec: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt = pd.read_csv(rec / "groundtruth.csv")
    load_recording(rec)
    assert "warning" not in capsys.readouterr().err  # the clean recording is quiet
    gt.assign(yaw=90.0 + np.arange(len(gt)), timestamp=gt.timestamp + 0.08).to_csv(rec / "groundtruth.csv", index=False)
    load_recording(rec)
    err = capsys.readouterr().err
    assert f"{rec / 'groundtruth.csv'}: yaw looks like degrees" in err
    assert f"{rec / 'groundtruth.csv'}: timestamps differ from frames.csv" in err


def test_unwrapped_radian_yaw_is_not_mistaken_for_degrees(rec: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt = pd.read_csv(rec / "groundtruth.csv")
    heading = np.linspace(0.0, 20.0, len(gt))  # three turns around a circle, yaw unwrapped (never wrapped to +-pi)
    circle = gt.assign(x=np.sin(heading), y=1 - np.cos(heading), yaw=heading)
    circle.to_csv(rec / "groundtruth.csv", index=False, float_format="%.6f")
    load_recording(rec)
    assert "degrees" not in capsys.readouterr().err


def test_initial_pose_outside_the_map_is_an_error(rec: Path) -> None:
    from lanebench.app import initial_pose

    text = (rec / "dataset.yaml").read_text()
    (rec / "dataset.yaml").write_text(re.sub(r"initial_pose: \[.*\]", "initial_pose: [40.0, 0.0, 0.0]", text))
    recording = load_recording(rec)
    with pytest.raises(ConfigError, match="outside the map"):
        initial_pose(recording, folder_cfg(rec).localizer)


# ---------------------------------------------------------------- 7. every input error is one line


@pytest.mark.parametrize(
    ("file", "content", "says"),
    [
        ("camera.yaml", "width: 320 # caf\xe9\n".encode("latin-1"), "not UTF-8"),
        ("map.yaml", bytes(range(256)), "not UTF-8"),
        ("map.yaml", b"image: map.png\x00\x01\x02\nresolution: 1\n", "malformed YAML"),
        ("frames.csv", "frame,timestamp\n0,0\xa0\n".encode("latin-1"), "not UTF-8"),
    ],
)
def test_unreadable_text_files_are_one_line_errors(rec: Path, file: str, content: bytes, says: str) -> None:
    (rec / file).write_bytes(content)
    with pytest.raises(RecordingError, match=re.escape(f"{rec / file}: ") + ".*" + says):
        load_recording(rec)


def test_map_png_with_absurd_header_is_refused(rec: Path) -> None:
    import struct
    import zlib

    data = bytearray((rec / "map.png").read_bytes())
    data[16:24] = struct.pack(">II", 200000, 200000)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    (rec / "map.png").write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="PNG header declares 200000x200000 pixels"):
        load_recording(rec)


def test_cli_environment_errors_are_one_line_exit_2(rec: Path, tmp_path: Path) -> None:
    unknown = lanebench("backend=nope", cwd=tmp_path)
    assert unknown.returncode == 2 and len(error_lines(unknown)) == 1
    assert "backend/nope" in unknown.stderr and "available: custom" in unknown.stderr
    unwritable = lanebench("dataset=folder", f"dataset.path={rec}", "hydra.run.dir=/proc/lanebench-run", *QUIET, cwd=tmp_path)
    assert unwritable.returncode == 2 and len(error_lines(unwritable)) == 1 and "/proc/lanebench-run" in unwritable.stderr


def test_ctrl_c_during_start_up_is_clean(rec: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "lanebench", "dataset=folder", f"dataset.path={rec}", f"hydra.run.dir={tmp_path / 'r'}", *QUIET]
    proc = interruptible(cmd, tmp_path)
    time.sleep(0.4)  # while Python imports hydra, cv2, pandas and composes the config
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the run finished before it could be interrupted")
    assert proc.returncode == 130 and "Traceback" not in err and "lanebench: interrupted" in err, err


# ---------------------------------------------------------------- 8. interop


def test_bom_csv_headers_and_short_yaml_floats_are_accepted(rec: Path) -> None:
    for name in ("frames.csv", "groundtruth.csv"):
        (rec / name).write_bytes(b"\xef\xbb\xbf" + (rec / name).read_bytes())  # as Excel writes it
    edit(rec / "map.yaml", "resolution: 0.005", "resolution: 5e-3")
    edit(rec / "camera.yaml", "fx: 200.0", "fx: 2e2")
    recording = load_recording(rec)
    assert recording.map_info.resolution == 0.005 and recording.camera.intrinsics.fx == 200.0
    assert recording.groundtruth is not None and len(recording.groundtruth) == 12


def test_wrong_map_resolution_is_blamed_on_map_yaml(rec: Path) -> None:
    from lanebench.pipeline import build_pipeline

    edit(rec / "map.yaml", "resolution: 0.005", "resolution: 0.05")
    with pytest.raises(RecordingError) as err:
        build_pipeline(folder_cfg(rec, "localizer.initial_pose=[0.2,-0.15,0]"))
    assert str(err.value).startswith(f"{rec / 'map.yaml'}: resolution 0.05 m/px looks wrong")


# ---------------------------------------------------------------- the first hour


def test_help_lists_the_allowed_values_and_they_are_the_accepted_ones(tmp_path: Path) -> None:
    from lanebench.registration import make_backend

    out = lanebench("--help", cwd=tmp_path)
    assert out.returncode == 0
    header = out.stdout.split("== Configuration groups ==")[0]
    choices = dict(re.findall(r"([\w.]+)=((?:[\w]+\|)+[\w]+)", header))
    for key in (
        "localizer.motion",
        "localizer.pattern",
        "localizer.init",
        "backend.nearest",
        "backend.robust",
        "dataset.world.track",
    ):
        assert key in choices, header
    for key, values in choices.items():
        if key in ("dataset", "backend", "localizer"):
            continue  # config groups: Hydra lists them itself
        extra = ["backend=small_gicp"] if key == "backend.registration_type" else []
        extra += ["localizer=robust"] if key in ("localizer.mount", "localizer.selection") else []
        for value in values.split("|"):
            cfg = compose([*extra, f"{key}={value}"])
            validate(cfg)
            make_backend(cfg.backend, 0.005)
        with pytest.raises(ConfigError):
            cfg = compose([*extra, f"{key}=bogus"])
            validate(cfg)
            make_backend(cfg.backend, 0.005)


def test_a_run_prints_no_noise_and_writes_no_empty_log(rec: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    out = lanebench(
        "dataset=folder", f"dataset.path={rec}", "dataset.max_frames=2", f"hydra.run.dir={run_dir}", *QUIET, cwd=tmp_path
    )
    assert out.returncode == 0 and out.stdout.startswith(f"lanebench: {run_dir}"), out.stdout
    assert "NumExpr" not in out.stdout + out.stderr
    assert not list(run_dir.glob("*.log"))


def test_tests_do_not_write_into_the_users_cache() -> None:
    cache = Path(str(compose([]).dataset.cache_dir)).expanduser().resolve()
    assert cache != (Path.home() / ".cache" / "lanebench").resolve() and cache == Path(os.environ["LANEBENCH_CACHE"]).resolve()


def test_license_readme_commands_and_disk_use() -> None:
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert 'license = { text = "MIT" }' in (ROOT / "pyproject.toml").read_text()
    readme = (ROOT / "README.md").read_text()
    using = readme.split("## Using it")[1].split("\n## ")[0]
    blocks = re.findall(r"```bash\n(.*?)```", using, re.S)
    commands = [line for block in blocks for line in block.splitlines() if "-m lanebench" in line]
    assert commands and all(".venv/bin/python -m lanebench" in line for line in commands), commands
    assert re.search(r"\.venv.*\d(\.\d)? GB", readme) and re.search(r"\d+ MB per 100 frames", readme)
