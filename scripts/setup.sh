#!/usr/bin/env bash
# Installs everything from scratch: Debian's OSMesa, a virtual environment in .venv, the project,
# PyOpenGL 3.1.10 (after pyrender, whose pin 3.1.0 fails under OSMesa) and the nuscenes-devkit test
# dependency (on its own: it pins numpy<2, which rerun-sdk cannot live with; it reads fine under 2),
# and the devkit once more in .venv-devkit with its own pins (scripts/devkit_env.sh).
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libosmesa6 >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
PIP=".venv/bin/pip"
# constraints-cpu.txt pins torch to the CPU build that lies on this machine's disk.
$PIP install -q -c constraints-cpu.txt -e '.[test,distributed]'
$PIP install -q --no-deps 'PyOpenGL==3.1.10'
if ! .venv/bin/python -c 'import nuscenes, motmetrics' 2>/dev/null; then
  $PIP install -q --no-deps 'nuscenes-devkit==1.2.0'
  # The devkit's own dependencies, less its numpy<2 pin; motmetrics for its tracking evaluation
  # (1.1.3, which the devkit names, no longer imports on Python 3.11).
  $PIP install -q -c constraints-cpu.txt cachetools descartes fire opencv-python-headless \
    pyquaternion scikit-learn pycocotools parameterized 'motmetrics==1.4.0' xmltodict
fi
# The devkit as its users install it, in an environment of its own with its own pins (numpy<2),
# for tests/simscenes/test_devkit_env.py (~40 s and ~560 MB the first time).
bash scripts/devkit_env.sh
touch .venv/.installed
echo "setup: done (.venv)"
