#!/usr/bin/env bash
# VNN-COMP calling convention: install_tool.sh v1 — the project's own set-up (a virtual environment in
# ../.venv with nnverify installed; torch is not needed for ONNX models).
set -euo pipefail
[ "$1" = "v1" ] || { echo "expected version string v1, got $1" >&2; exit 1; }
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/pip install -q -e .
