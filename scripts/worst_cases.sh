#!/usr/bin/env bash
# The hostile inputs of the hardening work, made full size, each command timed with its peak
# memory: decompression bombs, a recording with an hour-long gap, tracker timestamps of
# nanoseconds since the epoch and beyond. Every case must end in under a second or two, in
# bounded memory, with a clear error or a bounded result. Needs the main build (build/).
#   scripts/worst_cases.sh [WORK_DIR]   (default: a temporary folder, removed at the end)
set -euo pipefail
cd "$(dirname "$0")/.."
SAGE=./build/sage
REPLAY=./build/sage_replay
MODEL=models/sage-small.sage
WORK=${1:-$(mktemp -d)}
[ -z "${1:-}" ] && trap 'rm -rf "$WORK"' EXIT
mkdir -p "$WORK"

/usr/bin/python3 - "$WORK" <<'PY'
import gzip, sys, zipfile, numpy as np
work = sys.argv[1]
# npz bomb: a 600 MB float32 array of zeros, deflated to about 0.6 MB (entries stop at 512 MiB).
n = 150_000_000
header = np.lib.format.header_data_from_array_1_0(np.zeros(1, "<f4"))
header["shape"] = (n,)
with zipfile.ZipFile(f"{work}/bomb.npz", "w", zipfile.ZIP_DEFLATED) as z:
    with z.open("poses.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        chunk = bytes(1 << 24)
        for _ in range(n * 4 // len(chunk)):
            f.write(chunk)
# BVH bomb: a valid hierarchy, then 200 MB of motion rows, gzipped (inflation stops at 128 MiB).
hierarchy = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 20 0
  }
}
MOTION
Frames: 20000000
Frame Time: 0.0333333
"""
row = b"0 90 0 0 0 0\n"
with gzip.open(f"{work}/bomb.bvh.gz", "wb", compresslevel=9) as f:
    f.write(hierarchy.encode())
    block = row * (1 << 16)
    for _ in range(200_000_000 // len(block)):
        f.write(block)
# Recordings from the example: one with an hour-long gap after its first second, one with
# timestamps of seconds since the epoch written in nanoseconds, one starting at 1e300 s.
lines = open("examples/walk-elderly.csv").read().splitlines()
head = [l for l in lines if l.startswith("#") or l.startswith("timestamp")]
rows = [l.split(",") for l in lines if l and l[0].isdigit()][:240]
def write(name, times):
    with open(f"{work}/{name}", "w") as f:
        f.write("\n".join(head) + "\n")
        for t, r in zip(times, rows):
            f.write(",".join([repr(t)] + r[1:]) + "\n")
write("gap.csv", [i / 60 + (3600.0 if i >= 60 else 0.0) for i in range(len(rows))])
write("epoch_ns.csv", [1.7e18 + i * 16_666_667.0 for i in range(len(rows))])
write("epoch_s.csv", [1.7e9 + i / 60 for i in range(len(rows))])
write("huge_time.csv", [1e300 * (1 + i * 1e-10) for i in range(len(rows))])
PY

printf '%-34s %8s %10s  %s\n' case seconds "peak MB" "exit and last line"
measure() {  # label, command...
  local label=$1; shift
  local rc
  set +e
  /usr/bin/time -o "$WORK/time.txt" -f '%e %M' "$@" >"$WORK/out.log" 2>&1
  rc=$?
  set -e
  local out seconds kb
  out=$(tail -1 "$WORK/time.txt")
  seconds=${out%% *} kb=${out##* }
  printf '%-34s %8s %10d  exit %d: %s\n' "$label" "$seconds" $((kb / 1024)) "$rc" \
    "$(grep -v '^\s*$' "$WORK/out.log" | tail -1 | cut -c1-110)"
}
measure "sage version (the binary alone)" "$SAGE" version
measure "inspect bomb.npz (600 MB entry)" "$SAGE" inspect "$WORK/bomb.npz"
measure "inspect bomb.bvh.gz (200 MB)" "$SAGE" inspect "$WORK/bomb.bvh.gz"
mkdir -p "$WORK/bvh_in" && cp "$WORK/bomb.bvh.gz" "$WORK/bvh_in/"
measure "prepare bvh bomb.bvh.gz" "$SAGE" prepare bvh --in "$WORK/bvh_in" --out "$WORK/prepared"
measure "render bomb.bvh.gz" "$SAGE" render "$WORK/bomb.bvh.gz" -o "$WORK/bomb.png"
measure "infer gap.csv (3600 s gap)" "$SAGE" -q infer --model "$MODEL" --input "$WORK/gap.csv" --output "$WORK/gap.npy"
measure "replay epoch_ns.csv (1.7e18)" "$REPLAY" "$MODEL" "$WORK/epoch_ns.csv" "$WORK/ns.csv"
measure "replay epoch_s.csv (1.7e9 s)" "$REPLAY" "$MODEL" "$WORK/epoch_s.csv" "$WORK/s.csv"
measure "replay huge_time.csv (1e300 s)" "$REPLAY" "$MODEL" "$WORK/huge_time.csv" "$WORK/huge.csv"
