#!/usr/bin/env bash
# VNN-COMP calling convention: run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS_FILE TIMEOUT
# Writes sat (with the counterexample), unsat, timeout or unknown to RESULTS_FILE, as the competition's
# scripts read it (nnverify check --vnncomp-result; see docs/cli.md).
set -uo pipefail
[ "$1" = "v1" ] || { echo "expected version string v1, got $1" >&2; exit 1; }
ONNX=$3
VNNLIB=$4
RESULT=$5
TIMEOUT=$6
HERE=$(cd "$(dirname "$0")" && pwd)
NNVERIFY=${NNVERIFY:-"$HERE/../.venv/bin/nnverify"}
ONNX=$("$HERE/unpack.sh" "$ONNX") || { echo unknown > "$RESULT"; exit 0; }
# leave a second for start-up and writing the result; the search stops itself at its timeout. alpha
# (optimised ReLU slopes): 100 s against 155 s for crown on the 186 ACAS Xu instances (docs/benchmarks.md)
BUDGET=$(python3 -c "print(max(float('$TIMEOUT') - 1.0, 1.0))")
"$NNVERIFY" check "$ONNX" "$VNNLIB" --decide --method alpha --quiet --timeout "$BUDGET" --vnncomp-result "$RESULT"
status=$?
# 0 unsat, 1 sat, 3 unknown/timeout: the result file says which; anything else is an error
if [ $status -ne 0 ] && [ $status -ne 1 ] && [ $status -ne 3 ]; then
    echo unknown > "$RESULT"
fi
exit 0
