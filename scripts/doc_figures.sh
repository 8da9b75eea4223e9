#!/usr/bin/env bash
# Measures afresh, on this machine and build, each figure the documentation states about the
# library, the model file and the replay example, and prints it beside where it is stated, so
# that the documents can be kept true (a figure that moved is updated there by hand).
#   scripts/doc_figures.sh [--body-fit]
#   --body-fit: also scripts/measure_body_fit.sh (docs/streaming.md, "The user's body"; minutes,
#               needs ../shared/data/bandai-namco-2)
# Needs build/libsage.so and build/sage_replay (cmake --build build --target sage_shared sage_replay).
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD:-build}
MODEL=models/sage-small.sage
RECORDING=examples/walk-elderly.csv
lib=$(readlink -f "$BUILD/libsage.so")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

mb() { awk -v b="$1" 'BEGIN { printf "%.2f MB", b / 1e6 }'; }
figure() { printf '%-58s %s\n' "$1" "$2"; }

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), $(nproc) cores;" \
  "CPU features the backends use: $(grep -m1 -o -w -E 'avx512_bf16|avx512f|avx2' /proc/cpuinfo | sort -u | tr '\n' ' ')"
echo

# README "Embedding it", docs/streaming.md "Deployment".
cp "$lib" "$work/libsage.so"
strip --strip-unneeded "$work/libsage.so"
figure "libsage.so as built / stripped" "$(mb "$(stat -c %s "$lib")") / $(mb "$(stat -c %s "$work/libsage.so")")"
arm64=${SAGE_ARM64_BUILD_DIR:-build-arm64}/libsage.so  # scripts/arm64.sh's build, where there is one
if [[ -e $arm64 ]]; then
  cp "$(readlink -f "$arm64")" "$work/libsage-arm64.so"
  aarch64-linux-gnu-strip --strip-unneeded "$work/libsage-arm64.so"
  figure "arm64 libsage.so as built / stripped" \
    "$(mb "$(stat -c %s "$(readlink -f "$arm64")")") / $(mb "$(stat -c %s "$work/libsage-arm64.so")")"
else
  figure "arm64 libsage.so" "not built here (scripts/arm64.sh)"
fi
needed=$(readelf -d "$lib" | sed -n 's/.*Shared library: \[\(.*\)\]/\1/p' | tr '\n' ' ')
figure "libsage.so needs (readelf -d: NEEDED)" "$needed"
if grep -q -E 'torch|c10' <<<"$needed"; then
  figure "LibTorch in libsage.so" "LINKED (the docs say it is not)"
else
  figure "LibTorch in libsage.so (bindings/unity/README.md)" "none"
fi
symbols=$(nm -D --defined-only "$lib" | awk '{print $3}')
figure "exported symbols / sage_* C functions" \
  "$(wc -l <<<"$symbols") / $(grep -c '^sage_' <<<"$symbols")"
figure "$MODEL" "$(mb "$(stat -c %s "$MODEL")")"

# docs/streaming.md "The example": three replays of the example recording, one thread.
for run in 1 2 3; do
  OMP_NUM_THREADS=1 "$BUILD/sage_replay" "$MODEL" "$RECORDING" "$work/replay.bvh" |
    sed -n 's/^push latency: median \([0-9.]*\) ms, p99 \([0-9.]*\) ms/\1 \2/p' >>"$work/latency"
done
figure "sage_replay of the example: push median (3 runs)" "$(awk '{print $1}' "$work/latency" | sort -n | tr '\n' ' ')ms"
figure "sage_replay of the example: push p99 (3 runs)" "$(awk '{print $2}' "$work/latency" | sort -n | tr '\n' ' ')ms"

if [[ ${1:-} == --body-fit ]]; then
  echo
  echo "body fit (docs/streaming.md, \"The user's body\"):"
  ./scripts/measure_body_fit.sh "$MODEL" ../shared/data/bandai-namco-2 "$work/body-fit"
fi
