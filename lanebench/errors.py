"""User-facing errors: one line that names the file (or config key) and the problem."""

from __future__ import annotations

import sys
from pathlib import Path


class LanebenchError(Exception):
    """An error caused by the user's input; the CLI prints it as one line and exits 2."""


class RecordingError(LanebenchError):
    """A recording folder violates the shared format (names the offending file)."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ConfigError(LanebenchError):
    """An impossible configuration value (names the config key)."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"config {key}: {problem}")


def require(condition: bool, key: str, problem: str) -> None:
    """Raise a ConfigError for `key` unless `condition` holds."""
    if not condition:
        raise ConfigError(key, problem)


def warn(message: str) -> None:
    """A one-line warning on stderr about suspicious input that does not stop the run."""
    print(f"lanebench: warning: {message}", file=sys.stderr, flush=True)
