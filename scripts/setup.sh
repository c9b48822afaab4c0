#!/usr/bin/env bash
# One-shot, idempotent set-up of moc-sim on a fresh Debian machine (Python 3.11, CPU only).
# Creates ./.venv with the pinned CPU torch first, then the project with every extra.
# Re-running it on a set-up machine takes seconds.
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless OpenGL (Mesa EGL / OSMesa, llvmpipe) for MuJoCo and pyrender; Xvfb for the viewer test;
# ffmpeg for the report videos.
DEB_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6 libgl1 libglx-mesa0 libgles2 xvfb"
missing=""
for p in $DEB_PKGS; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
PIP=".venv/bin/python -m pip"
$PIP install -q --upgrade pip >/dev/null
# torch first, exactly this CPU build (the machine holds its wheel; an open range pulls a multi-GB CUDA build).
$PIP install -q -c scripts/constraints.txt torch==2.13.0
# pyrender 0.1.45 pins PyOpenGL==3.1.0, which breaks MuJoCo's EGL backend; PyOpenGL>=3.1.5 fixes both.
# Its other requirements come with the [render] extra; pyrender itself goes in without its pin.
$PIP install -q -c scripts/constraints.txt -e ".[all]"
$PIP install -q --no-deps pyrender==0.1.45
echo "moc-sim set-up done: $(.venv/bin/python -c 'import torch, mujoco, kornia; print("torch", torch.__version__, "mujoco", mujoco.__version__, "kornia", kornia.__version__)')"
