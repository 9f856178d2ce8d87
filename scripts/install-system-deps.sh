#!/usr/bin/env bash
# Debian packages that headless napari (Qt under Xvfb with Mesa OpenGL) needs. Run as root.
set -euo pipefail
if ! command -v apt-get >/dev/null; then
  echo "install-system-deps: apt-get not found; install Xvfb, Mesa GL/EGL and the xcb libraries by hand." >&2
  exit 1
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
  xvfb xauth libgl1 libegl1 libgl1-mesa-dri libxkbcommon-x11-0 libxcb-icccm4 libxcb-image0 \
  libxcb-keysyms1 libxcb-randr0 libxcb-render-util0 libxcb-xinerama0 libxcb-xfixes0 \
  libxcb-shape0 libxcb-cursor0 libdbus-1-3 libfontconfig1 >/dev/null
echo "install-system-deps: done"
