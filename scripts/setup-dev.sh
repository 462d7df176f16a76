#!/usr/bin/env bash
# Set up a development environment from scratch: a virtual environment in .venv, torch 2.13.0 (CPU
# build) when torch is missing there, and nnverify installed in editable mode with its test extras
# (and the ray and vnnlib extras, for tests/test_ray.py and tests/test_vnnlib2.py).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    .venv/bin/python -m pip install -q torch==2.13.0
fi
.venv/bin/python -m pip install -q -e ".[test,torch,retraction,ray,vnnlib]"
