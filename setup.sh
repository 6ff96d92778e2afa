#!/usr/bin/env bash
# Set up a fresh clone: system library check, .venv, and an editable install with test extras.
# Idempotent: a second run only re-checks.  Usage: bash setup.sh
# FLIPTOSEE_TORCH_INDEX=URL: install torch from that index first (e.g. the CPU wheels; see README).
set -euo pipefail
cd "$(dirname "$0")"

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null || {
  echo "setup.sh: Python 3.11 is required (drake 1.51 and the pinned torch build); found $("$PY" --version 2>&1)" >&2
  exit 1
}

# System libraries the wheels do not bundle (readelf -d on their .so files, less what ships
# inside): open3d's libOpen3D.so needs GL, EGL, X11, udev, libusb and libidn2 at import;
# pydrake's vendored LCM needs GLib.  Pairs are soname:Debian package.
SYSTEM_LIBS=(
  libGL.so.1:libgl1
  libEGL.so.1:libegl1
  libX11.so.6:libx11-6
  libudev.so.1:libudev1
  libusb-1.0.so.0:libusb-1.0-0
  libidn2.so.0:libidn2-0
  libglib-2.0.so.0:libglib2.0-0
)
LDCONFIG=$(command -v ldconfig || echo /sbin/ldconfig)
have=$("$LDCONFIG" -p 2>/dev/null | awk 'NR > 1 {print $1}' || true)
missing=()
for pair in "${SYSTEM_LIBS[@]}"; do
  grep -qxF "${pair%%:*}" <<<"$have" || missing+=("${pair#*:}")
done
# `python3.11 -m venv` needs ensurepip, which Debian ships apart (python3.11-venv).
if [ ! -x .venv/bin/python ] && ! "$PY" -c 'import ensurepip' 2>/dev/null; then
  missing+=(python3.11-venv)
fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup.sh: installing ${missing[*]} (needed by open3d, pydrake or venv)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup.sh: missing system packages for open3d, pydrake or venv; install them" \
         "(Debian: sudo apt-get install ${missing[*]})" >&2
    exit 1
  fi
fi

# Headless Chromium renders the demo's static Meshcat replay in tests/test_demo.py (skipped without it).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup.sh: installing chromium (headless screenshot test of the demo replay)"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } ||
      echo "setup.sh: optional chromium could not be installed; the replay screenshot test will skip" >&2
  else
    echo "setup.sh: optional: install chromium (Debian: sudo apt-get install chromium) to run the replay screenshot test" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c 'import fliptosee, pydrake, torch, open3d, pytest, ray, nbclient, ipykernel, ruff' 2>/dev/null; then
  .venv/bin/python -m pip install -q --upgrade pip
  # Off by default.  Set to https://download.pytorch.org/whl/cpu to get the pinned torch's CPU
  # build where pip would otherwise fetch the CUDA one (several GB); see README.
  if [ -n "${FLIPTOSEE_TORCH_INDEX:-}" ]; then
    torch_pin=$(grep -o '"torch==[^"]*"' pyproject.toml | tr -d '"') || {
      echo "setup.sh: no torch== pin found in pyproject.toml" >&2; exit 1; }
    .venv/bin/python -m pip install -q --index-url "$FLIPTOSEE_TORCH_INDEX" "$torch_pin"
  fi
  .venv/bin/python -m pip install -q -e '.[test]'
fi
echo "setup.sh: ready (.venv)"
