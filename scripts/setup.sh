#!/usr/bin/env bash
# Set up everything mesh_mcl_ros needs on a fresh machine: the system library open3d loads
# (libusb-1.0-0), a CPython 3.12 virtual environment in .venv, every pinned Python dependency
# and the package itself (editable). Idempotent: a second run with unchanged requirements
# returns at once.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="$ROOT/.venv"

log() { printf '[setup] %s\n' "$*" >&2; }

# 1. System library for open3d.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    log 'installing libusb-1.0-0 (apt) for open3d'
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >&2
  else
    log 'libusb-1.0-0 is missing: run "sudo apt-get install libusb-1.0-0" (open3d needs it)'
    exit 1
  fi
fi

# 2. CPython 3.12 (the ROS 2 Jazzy wheels on PyPI exist for 3.12 only).
find_python() {
  for c in "${MESH_MCL_PYTHON:-}" python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 \
           /usr/bin/python3.12 /usr/local/bin/python3.12; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  return 1
}
stamp_src=$(cat requirements.txt requirements-test.txt constraints.txt setup.py | sha256sum | cut -c1-16)
if [ -f "$VENV/.installed-$stamp_src" ]; then
  exit 0
fi
PY=$(find_python) || { log 'CPython 3.12 not found: install it (e.g. "pyenv install 3.12") or set MESH_MCL_PYTHON'; exit 1; }
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
log 'installing pinned dependencies (first run downloads torch, ~3 GB)'
pip_log="$VENV/pip-install.log"
pip_install() {
  "$VENV/bin/python" -m pip install --disable-pip-version-check "$@" >>"$pip_log" 2>&1 || {
    tail -n 40 "$pip_log" >&2; log "pip install failed; full log: $pip_log"; exit 1; }
}
: >"$pip_log"
pip_install -r requirements.txt -r requirements-test.txt -c constraints.txt
pip_install --no-deps --no-build-isolation -e .
rm -f "$VENV"/.installed-*
touch "$VENV/.installed-$stamp_src"
log 'done'
