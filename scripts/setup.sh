#!/usr/bin/env bash
# Idempotent environment setup for edgeflow's host side: system packages (Mesa for headless MuJoCo,
# GStreamer + PyGObject build deps, OpenSSH, ffmpeg), a Python 3.12 virtualenv in .venv, and the
# pinned Python packages from requirements/host.lock. Quick when already done (stamp files).
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
LOCK=requirements/host.lock
STAMP="$VENV/.edgeflow-installed"

APT_PACKAGES=(
  libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 libgles2          # MuJoCo headless (EGL / OSMesa)
  gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-libav
  gir1.2-gstreamer-1.0 gir1.2-gst-plugins-base-1.0                    # GStreamer through PyGObject
  libgirepository1.0-dev libcairo2-dev pkg-config gcc                 # building PyGObject (<3.51: girepository-1.0)
  openssh-server openssh-client rsync                                 # the loopback "device"
  ffmpeg                                                              # LeRobot video encoding
)

say() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }

find_python() {
  # Python 3.12: $PYTHON, python3.12 on PATH, or pyenv's 3.12.x.
  local c
  for c in "${PYTHON:-}" python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  return 1
}

apt_install() {
  local missing=()
  for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  if ! command -v apt-get >/dev/null; then
    say "missing system packages (${missing[*]}) and no apt-get: install them with your package manager"; return 1
  fi
  local SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  say "installing system packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

main() {
  apt_install
  if [ -f "$STAMP" ] && [ "$STAMP" -nt "$LOCK" ] && [ "$STAMP" -nt pyproject.toml ]; then
    exit 0  # already set up for this lock
  fi
  local py
  py=$(find_python) || { say "Python 3.12 not found: install it (pyenv install 3.12) or set PYTHON=/path/to/python3.12"; exit 1; }
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV with $py"
    "$py" -m venv "$VENV"
  fi
  "$VENV/bin/python" -m pip install -q --upgrade pip uv
  say "installing pinned packages from $LOCK (a fresh machine downloads ~3 GB: torch is a CUDA build)"
  # Compile bytecode at install: the environment may set PYTHONDONTWRITEBYTECODE, and every stage
  # process (DVC runs many) would otherwise recompile its imports (seconds each).
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" -q --compile-bytecode -r "$LOCK"
  "$VENV/bin/uv" pip install --python "$VENV/bin/python" -q --no-deps -e .
  touch "$STAMP"
  say "ready: $VENV ($("$VENV/bin/python" --version))"
}

main "$@"
