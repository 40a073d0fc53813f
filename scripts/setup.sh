#!/usr/bin/env bash
# Create .venv with the CPU torch wheel first (so pip never pulls a CUDA build), then the project.
set -euo pipefail
cd "$(dirname "$0")/.."
# Headless OpenGL for ballbot_lab/render.py (MuJoCo's EGL backend on Mesa's llvmpipe): install the
# Debian libraries only when one is missing and apt-get exists (CI runs this as root).
GL_PKGS="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri"
missing=""
for p in $GL_PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ] && command -v apt-get >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi
# A C compiler and Python's headers for the extensions ballbot_lab.humanoid._fold and
# ballbot_lab.balance._aniso (setup.py), the same way: only when missing and apt-get exists.
if command -v apt-get >/dev/null 2>&1; then
    build_pkgs=""
    command -v cc >/dev/null 2>&1 || build_pkgs="build-essential"
    python3.11 -c 'import os, sysconfig, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
        || build_pkgs="$build_pkgs python3.11-dev"
    if [ -n "$build_pkgs" ]; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq && apt-get install -y -qq --no-install-recommends $build_pkgs >/dev/null
    fi
fi
[ -x .venv/bin/python ] || python3.11 -m venv .venv
.venv/bin/pip install -q --upgrade pip
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e '.[test]'
