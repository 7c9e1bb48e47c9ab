#!/usr/bin/env bash
# Set up a fresh machine for mjx-vehicle: system packages for headless rendering and for checking
# the study's report in a browser (when missing and when we can install them), then .venv with the
# pinned CPU torch and the project in editable mode with its dev and ray extras.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
TORCH=${TORCH:-torch==2.13.0}
VENV=${VENV:-.venv}
APT_PACKAGES="libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri ffmpeg chromium"

# apt-get, retried while another apt (a second setup, an unattended upgrade) holds its locks: apt
# waits for dpkg's lock when asked to, but not for the lists and archives locks.
apt_retry() {
  local try
  for try in $(seq 30); do
    apt-get -o DPkg::Lock::Timeout=60 "$@" && return 0
    echo "setup: apt-get $1 failed (try $try of 30; another apt may hold its lock); retrying in 10 s" >&2
    sleep 10
  done
  return 1
}

missing=""
if command -v dpkg-query >/dev/null 2>&1; then
  for pkg in $APT_PACKAGES; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
  done
fi
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing system packages:$missing"
    export DEBIAN_FRONTEND=noninteractive
    apt_retry update -qq
    apt_retry install -y -qq --no-install-recommends $missing >/dev/null
  else
    echo "setup: warning: missing system packages for rendering:$missing (install them as root: apt-get install$missing)" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build.
"$VENV/bin/python" -m pip install -q "$TORCH"
"$VENV/bin/python" -m pip install -q -e ".[dev,ray]"
touch "$VENV/.installed"
echo "setup: ready ($("$VENV/bin/python" -c 'import torch, mujoco; print("torch", torch.__version__, "mujoco", mujoco.__version__)'))"
