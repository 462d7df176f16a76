#!/usr/bin/env bash
# Print the path of an ONNX file to read: the file itself, or a decompressed copy of a .onnx.gz
# (VNN-COMP ships them compressed) in a cache folder beside this script. (.vnnlib.gz is read as it is.)
set -euo pipefail
case "$1" in
    *.gz)
        CACHE="$(cd "$(dirname "$0")" && pwd)/.cache"
        mkdir -p "$CACHE"
        OUT="$CACHE/$(basename "$1" .gz)"
        [ "$OUT" -nt "$1" ] || gunzip -c "$1" > "$OUT"
        echo "$OUT";;
    *) echo "$1";;
esac
