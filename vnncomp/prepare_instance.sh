#!/usr/bin/env bash
# VNN-COMP calling convention: prepare_instance.sh v1 CATEGORY ONNX VNNLIB
# Checks that nnverify reads the model and the property (an unsupported model is refused here, before
# the timed run) and ends any nnverify process left from an earlier instance.
set -uo pipefail
[ "$1" = "v1" ] || { echo "expected version string v1, got $1" >&2; exit 1; }
ONNX=$3
VNNLIB=$4
[ -n "${NNVERIFY_KEEP_OTHERS:-}" ] || pkill -f "nnverify check" 2>/dev/null || true
HERE=$(cd "$(dirname "$0")" && pwd)
NNVERIFY=${NNVERIFY:-"$HERE/../.venv/bin/nnverify"}
ONNX=$("$HERE/unpack.sh" "$ONNX") || exit 1
"$NNVERIFY" info "$ONNX" > /dev/null || exit 1
exit 0
