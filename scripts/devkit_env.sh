#!/usr/bin/env bash
# nuscenes-devkit as its users install it, in an environment of its own: `.venv-devkit` (or
# $DEVKIT_VENV) with `pip install nuscenes-devkit==1.2.0` (the latest release) and nothing else, so
# the devkit brings its own pins (numpy<2, shapely 2.0, opencv-python-headless, ...). The
# compatibility tests (tests/simscenes/test_devkit_env.py) run it there in a subprocess on a
# dataset the project generates. Idempotent: a second run only checks. Costs ~40 s and ~560 MB.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${DEVKIT_VENV:-.venv-devkit}
DEVKIT_VERSION=1.2.0

if "$VENV/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('nuscenes-devkit') != '$DEVKIT_VERSION')" 2>/dev/null; then
  echo "devkit_env: $VENV has nuscenes-devkit $DEVKIT_VERSION"
  exit 0
fi
if [ -e "$VENV" ] && [ ! -f "$VENV/pyvenv.cfg" ]; then
  echo "devkit_env: $VENV exists and is no virtual environment; remove it or set DEVKIT_VENV" >&2
  exit 2
fi
rm -rf "$VENV"
"$PY" -m venv "$VENV"
"$VENV/bin/pip" install -q --upgrade pip
"$VENV/bin/pip" install -q "nuscenes-devkit==$DEVKIT_VERSION"
echo "devkit_env: done ($VENV: nuscenes-devkit $DEVKIT_VERSION, numpy $("$VENV/bin/python" -c 'import numpy; print(numpy.__version__)'))"
