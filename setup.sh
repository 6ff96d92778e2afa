#!/usr/bin/env bash
# Set up a fresh clone: system library check, .venv, and an editable install with test extras.
# Idempotent: a second run only re-checks.  Usage: bash setup.sh
set -euo pipefail
cd "$(dirname "$0")"

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null || {
  echo "setup.sh: Python 3.11 is required (drake 1.51 and the pinned torch build); found $("$PY" --version 2>&1)" >&2
  exit 1
}

# open3d needs libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup.sh: installing libusb-1.0-0 (needed by open3d)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "setup.sh: open3d needs the system library libusb-1.0; install it (Debian: sudo apt-get install libusb-1.0-0)" >&2
    exit 1
  fi
fi

# Headless Chromium renders the demo's static Meshcat replay in tests/test_demo.py (skipped without it).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup.sh: installing chromium (headless screenshot test of the demo replay)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "setup.sh: optional: install chromium (Debian: sudo apt-get install chromium) to run the replay screenshot test" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c 'import fliptosee, pydrake, torch, open3d, pytest, ray, nbclient, ipykernel, ruff' 2>/dev/null; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[test]'
fi
echo "setup.sh: ready (.venv)"
