#!/usr/bin/env bash
# The hostile inputs of the hardening work, made full size, each command timed with its peak
# memory: decompression bombs, a recording with an hour-long gap, tracker timestamps of
# nanoseconds since the epoch and beyond, a pickle nested 100,000 deep, model configurations
# asking 1000 DDIM steps or a noise of 1e308, a BVH joint chain 100,000 deep, positions of
# 1e22 m. Every case must end in under a second or two, in bounded memory, with a clear error
# or a bounded result. Needs the main build (build/). Before the second hardening pass (issue
# 38) the deep pickle crashed import-official (rc 139), the 1000 steps took infer of 60 frames
# past 90 s, the deep chain took render 53 s and view 63 s, and the noise wrote NaN.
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
write("second.csv", [i / 60 for i in range(60)])
rows[0][1] = "1e22"  # the head 1e22 m along x
write("far.csv", [i / 60 for i in range(60)])

import io, json, os
# The released checkpoints' layout, the first one a pickle nested 100,000 deep.
os.makedirs(f"{work}/official/upper_vqvae", exist_ok=True)
with zipfile.ZipFile(f"{work}/official/upper_vqvae/best.pth.tar", "w") as z:
    z.writestr("archive/data.pkl", b"\x80\x02]" + b"\x85" * 100_000 + b".")
    z.writestr("archive/version", "3\n")
# The shipped model with a configuration no real model has.
with zipfile.ZipFile("models/sage-small.sage") as src:
    for name, field, value in [("steps1000", "inference_steps", 1000), ("sigma1e308", "init_noise_sigma", 1e308)]:
        with zipfile.ZipFile(f"{work}/{name}.sage", "w") as dst:
            for item in src.infolist():
                data = src.read(item)
                if item.filename == "config.npy":
                    config = json.loads(str(np.load(io.BytesIO(data))))
                    config["model"]["diffusion"][field] = value
                    out = io.BytesIO()
                    np.save(out, np.array(json.dumps(config)))
                    data = out.getvalue()
                dst.writestr(item.filename, data)
# A joint chain 100,000 deep, one frame.
depth = 100_000
with open(f"{work}/chain.bvh", "w") as f:
    f.write("HIERARCHY\nROOT j0\n")
    for i in range(depth):
        f.write((f"JOINT j{i}\n" if i else "") + "{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n")
    f.write("End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * depth)
    f.write("MOTION\nFrames: 1\nFrame Time: 0.0166667\n" + "0 " * depth + "\n")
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
measure "prepare bvh bomb.bvh.gz" "$SAGE" prepare bvh --input "$WORK/bvh_in" --output "$WORK/prepared"
measure "render bomb.bvh.gz" "$SAGE" render "$WORK/bomb.bvh.gz" -o "$WORK/bomb.png"
measure "infer gap.csv (3600 s gap)" "$SAGE" -q infer --model "$MODEL" --input "$WORK/gap.csv" --output "$WORK/gap.npy"
measure "replay epoch_ns.csv (1.7e18)" "$REPLAY" "$MODEL" "$WORK/epoch_ns.csv" "$WORK/ns.csv"
measure "replay epoch_s.csv (1.7e9 s)" "$REPLAY" "$MODEL" "$WORK/epoch_s.csv" "$WORK/s.csv"
measure "replay huge_time.csv (1e300 s)" "$REPLAY" "$MODEL" "$WORK/huge_time.csv" "$WORK/huge.csv"
measure "import-official pickle 100,000 deep" "$SAGE" import-official "$WORK/official" -o "$WORK/official.sage"
measure "infer 1 s, config of 1000 steps" "$SAGE" -q infer --model "$WORK/steps1000.sage" --input "$WORK/second.csv" --output "$WORK/steps.npy"
measure "infer 1 s, init_noise_sigma 1e308" "$SAGE" -q infer --model "$WORK/sigma1e308.sage" --input "$WORK/second.csv" --output "$WORK/sigma.npy"
measure "render chain.bvh (100,000 deep)" "$SAGE" render "$WORK/chain.bvh" -o "$WORK/chain.png"
measure "view chain.bvh (100,000 deep)" "$SAGE" view "$WORK/chain.bvh" -o "$WORK/chain.html"
measure "infer far.csv (head at 1e22 m)" "$SAGE" -q infer --model "$MODEL" --input "$WORK/far.csv" --output "$WORK/far.npy"
measure "calibrate --seconds 1e308" "$SAGE" calibrate "$WORK/second.csv" -o "$WORK/body.json" --seconds 1e308
