"""Start a subprocess that Ctrl-C can interrupt, whatever SIGINT disposition the test run inherited."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interruptible(cmd: list[str], cwd: Path) -> subprocess.Popen[str]:
    """Popen with SIGINT back at its default in the child, as a terminal starts a program: a shell starts a
    background job (`pytest &`, a CI script's) with SIGINT ignored, the child inherits that, and Python then
    leaves it ignored, so the signal the test sends would do nothing (the run finishes, or times out)."""
    return subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
