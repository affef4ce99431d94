"""`python -m lanebench`: Hydra entry point; one run, or a multirun when a sweep config asks.

Every input error, whether lanebench's own or Hydra's (unknown config group, bad override), is one
line on stderr and exit status 2; Ctrl-C is exit 130 at any stage. In a multirun a failing job
(whatever the exception) leaves an error.json and the other jobs go on; the aggregation callback
then reports it and makes the sweep's exit status non-zero.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

from lanebench.errors import LanebenchError

if TYPE_CHECKING:  # heavy imports happen inside main(), where Ctrl-C is handled
    from omegaconf import DictConfig

# For hydra/launcher=ray(_local): keep a local Ray on loopback and send no usage statistics.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
logging.getLogger("numexpr").setLevel(logging.WARNING)  # no "NumExpr defaulting to N threads." before lanebench's output


def _main(cfg: DictConfig) -> float | None:
    """One job: resume check, run, one-line error (exit 2 alone; error.json and go on in a multirun)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf.errors import OmegaConfBaseException

    from lanebench.app import atomic_write_text, format_summary, run
    from lanebench.config import completed_summary, config_fingerprint

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        fingerprint = config_fingerprint(cfg)
        finished = completed_summary(out_dir, fingerprint) if cfg.resume is True else None
        if finished is not None:
            print(f"lanebench: {out_dir}: already complete for this config, skipped (same data; resume=false reruns it)")
            return finished.get("ate_m")
        (out_dir / "error.json").unlink(missing_ok=True)
        result = run(cfg, out_dir, fingerprint=fingerprint, in_sweep=multirun)
    except KeyboardInterrupt:
        partial = out_dir / "per_frame.partial.csv"
        where = f"; the frames done so far are in {partial}" if partial.is_file() else ""
        exit_interrupted(f"lanebench: interrupted{where}")
    except Exception as exc:
        expected = isinstance(exc, LanebenchError | OmegaConfBaseException)
        message = one_line(exc) if expected else f"{type(exc).__name__}: {one_line(exc)}"
        if not multirun:
            if not expected:
                raise  # a bug, not an input error: keep its traceback
            _remove_if_unstarted(out_dir)
            print(f"lanebench: error: {message}", file=sys.stderr)
            sys.exit(2)
        record = {"status": "failed", "error": message}
        if not expected:
            record["traceback"] = traceback.format_exc()
            traceback.print_exc()
        atomic_write_text(out_dir / "error.json", json.dumps(record, indent=2))
        print(f"lanebench: error: {out_dir.name}: {message}", file=sys.stderr)
        return None
    print(f"lanebench: {out_dir}\n{format_summary(result.summary)}")
    return result.summary.get("ate_m")


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (Hydra's and OmegaConf's span several; its search path is dropped)."""
    text = str(exc).split("Config search path")[0]
    options = getattr(exc, "options", None)
    if options:  # hydra's MissingConfigException: an unknown config group option
        text = f"{text.splitlines()[0]} (available: {', '.join(options)})"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return "; ".join(lines) or type(exc).__name__


def exit_interrupted(message: str) -> None:
    """Print the one-line notice and exit 130 now.

    os._exit, not sys.exit: after a Ctrl-C during start-up CPython sometimes killed itself with SIGINT at
    shutdown although the KeyboardInterrupt was caught (2 of 16 tries; it keeps a flag set when the
    interrupt lands inside an extension's own PyRun call). app.run has already closed the run's files.
    """
    print(message, file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


def _remove_if_unstarted(out_dir: Path) -> None:
    """Delete the output folder Hydra made for a run that was rejected before it wrote anything."""
    if not out_dir.is_dir() or any(p.name != ".hydra" for p in out_dir.iterdir()):
        return
    shutil.rmtree(out_dir / ".hydra", ignore_errors=True)
    cwd = Path.cwd().resolve()
    folder = out_dir.resolve()
    if folder == cwd or folder in cwd.parents:
        return
    folder.rmdir()
    folder = folder.parent
    while cwd in folder.parents and not any(folder.iterdir()):  # the outputs/<date> folders it created under cwd
        folder.rmdir()
        folder = folder.parent


def main() -> None:
    """Console-script entry (`lanebench ...`), same as `python -m lanebench`."""
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises instead of printing a multi-line report: we print one line
    try:
        import hydra
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        from lanebench.config import config_dir, register_resolvers

        register_resolvers()
        hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")(_main)()
    except KeyboardInterrupt:
        exit_interrupted("lanebench: interrupted")
    except (LanebenchError, HydraException, OmegaConfBaseException) as exc:
        print(f"lanebench: error: {one_line(exc)}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:  # e.g. an output folder that cannot be created or written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lanebench: error: {where}{exc.strerror or one_line(exc)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
