#!/usr/bin/env bash
# Set up gcr on a fresh machine: system renderer libraries, a virtual environment, the package.
# Idempotent: re-running only installs what is missing.  Usage: bash scripts/setup.sh
#   GCR_VENV=path       where to make the virtual environment (default .venv)
#   GCR_PYTHON=python3  interpreter to build it from (Python >= 3.11)
#   GCR_TORCH=spec      torch requirement to install first (default torch==2.13.0, the CPU build);
#                       on a GPU machine use e.g. GCR_TORCH="torch>=2.4,<2.15" with your CUDA index.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${GCR_VENV:-.venv}
PY=${GCR_PYTHON:-python3}
TORCH=${GCR_TORCH:-torch==2.13.0}
SYS_PKGS="libosmesa6 libegl-mesa0 libegl1 libgl1-mesa-dri"

# 1. Headless OpenGL for MuJoCo (OSMesa / EGL software rendering).
missing=""
if command -v dpkg-query >/dev/null 2>&1; then
  for p in $SYS_PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
fi
if [ -n "$missing" ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing system libraries for headless rendering:$missing"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "setup: rendering needs system libraries that are missing:$missing"
    echo "setup: run:  sudo apt-get install -y$missing"
    echo "setup: (continuing; physics-only use works without them)"
  fi
fi

# 2. Virtual environment.
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -c 'import sys; assert sys.version_info >= (3, 11), "gcr needs Python >= 3.11"'
  "$PY" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
export PIP_DISABLE_PIP_VERSION_CHECK=1

# 3. torch first, pinned, so the package's torch range is met without a multi-GB CUDA download.
if ! "$VENV/bin/python" -c 'import torch' >/dev/null 2>&1; then
  $PIP install -q "$TORCH"
fi

# 4. The package with its test extras.
$PIP install -q -e ".[test]"

# 5. franky-sim, the libfranka protocol over MuJoCo, for the Franka backend's tests: a venv of its own
#    (it needs numpy 2 and mujoco 4), started as a separate process like a real arm; pyzmq for the cube cell
#    (src/gcr/robots/franka_cell.py) that runs on it. GCR_FRANKY_SIM=0 skips it.
SIM_VENV=${GCR_FRANKY_SIM_VENV:-.venv-franky-sim}
if [ "${GCR_FRANKY_SIM:-1}" != "0" ] && ! "$SIM_VENV/bin/python" -c "import franky_sim, zmq" 2>/dev/null; then
  echo "setup: installing franky-sim into $SIM_VENV (the Franka tests' simulated arm)"
  [ -x "$SIM_VENV/bin/python" ] || "$PY" -m venv "$SIM_VENV"
  "$SIM_VENV/bin/python" -m pip install -q "franky-sim==1.0.4" "pyzmq>=25"
fi
echo "setup: ready ($("$VENV/bin/python" -c 'import gcr, torch, mujoco; print(f"gcr {gcr.__version__}, torch {torch.__version__}, mujoco {mujoco.__version__}")'))"
