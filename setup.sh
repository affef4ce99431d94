#!/usr/bin/env bash
# Set up lanebench on a fresh Debian/Ubuntu machine: the system library Open3D needs
# (libusb-1.0), a Python 3.11+ virtual environment in .venv, and the package with dev tools
# (LANEBENCH_EXTRAS=dev,cluster adds the Ray and Submitit launchers).
set -euo pipefail
cd "$(dirname "$0")"

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq libusb-1.0-0
fi

PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  for candidate in python3.11 python3.12 python3.13 python3; do
    if command -v "$candidate" >/dev/null 2>&1; then PY="$candidate"; break; fi
  done
fi
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "lanebench needs Python >= 3.11"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
EXTRAS="${LANEBENCH_EXTRAS:-dev}"  # e.g. LANEBENCH_EXTRAS=dev,cluster for the Ray / Slurm launchers
.venv/bin/python -m pip install -q -e ".[$EXTRAS]"
echo "lanebench is set up in .venv ($(.venv/bin/python --version))"
