#!/usr/bin/env bash
# Set up harvestvs on a fresh Debian/Ubuntu machine (as root, or with sudo): the system libraries
# for headless rendering (EGL and OSMesa) and pyrealsense2 (libusb), a virtual environment in .venv and the package with
# its development tools. Safe to run again: it skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
need=()
for pkg in libegl1 libgl1-mesa-dri libosmesa6 libusb-1.0-0; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "installing system packages: ${need[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# --no-compile: byte-compiling every installed package (ray, rerun, ...) took a minute of the set-up; Python
# compiles the modules a command imports on first use
.venv/bin/python -m pip install -q --no-compile -e ".[dev]"
echo "harvestvs is set up in .venv ($(.venv/bin/python -c 'import harvestvs; print(harvestvs.__version__)'))"
