#!/usr/bin/env bash
# Set up legmocap in .venv inside the checkout: system libraries, then the package with
# everything its tests need. Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

# Open3D's wheel links the system libusb-1.0 (and OpenGL/gomp, present on most desktops).
need_sys=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need_sys+=(libusb-1.0-0)
ldconfig -p 2>/dev/null | grep -q 'libgomp.so.1' || need_sys+=(libgomp1)
ldconfig -p 2>/dev/null | grep -q 'libGL.so.1' || need_sys+=(libgl1)
if [ ${#need_sys[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  echo "setup: installing system packages: ${need_sys[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_sys[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
  echo "setup: legmocap needs Python >= 3.11 (found $("$PY" --version))" >&2; exit 1; }
[ -x .venv/bin/python ] || "$PY" -m venv .venv

stamp=.venv/.legmocap-installed
want=$(sha256sum pyproject.toml | cut -c1-16)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing legmocap and its dependencies into .venv (a few minutes the first time)"
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q -e '.[dev]' 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -c 'import legmocap, open3d, h5py, opensim' \
    || { echo "setup: the installation is incomplete (see the messages above)" >&2; exit 1; }
  echo "$want" > "$stamp"
fi
echo "setup: ready (.venv/bin/legmocap)"
