"""What every benchmark's table ends with: the command that regenerates it, the machine's load, the file."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def timing_parser(doc: str, frames: int, repeats: int) -> argparse.ArgumentParser:
    """The options every timing benchmark takes: how many frames, how many repeats (their median), and --out."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--frames", type=int, default=frames)
    parser.add_argument("--repeats", type=int, default=repeats)
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this Markdown file")
    return parser


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as a benchmark's header quotes them."""
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


def regenerate(command: str, out: Path | None) -> str:
    """The header's first line: the command (with `--out` when the table was written to a file)."""
    return f"Regenerate: `{command}" + (f" --out {out}`" if out else "`")


def publish(table: str, header: str, out: Path | None) -> None:
    """Print a benchmark's Markdown table and, with `--out`, write it there under its header."""
    print(table)
    if out:
        out.write_text(header + table + "\n")
