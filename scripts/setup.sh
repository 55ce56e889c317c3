#!/usr/bin/env bash
# Sets everything up on a fresh machine: a virtual environment in .venv with torch, numpy, OpenCV
# and the test tools, and the Rust core compiled (release) and installed in editable mode.
# Needs Python >= 3.11 and a Rust toolchain (cargo). Safe to run again: it only updates.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($PYTHON --version)"
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
echo "setup: installing dependencies and building the Rust core (first run: several minutes, torch is large)"
.venv/bin/python -m pip install --quiet --editable ".[test]"
# The tests run rtmlib's real loading code on made-up models. rtmlib requires opencv-python and
# opencv-contrib-python, which would install a second and third cv2 over opencv-python-headless
# (they share one folder): its own needs (numpy, onnxruntime, tqdm) are already here.
.venv/bin/python -m pip install --quiet --no-deps "rtmlib>=0.0.13"
.venv/bin/python -c "import fastervoxelpose, fastervoxelpose._core; print('setup: fastervoxelpose', fastervoxelpose.__version__, 'ready')"
