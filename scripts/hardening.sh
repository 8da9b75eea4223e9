#!/usr/bin/env bash
# The parsers under AddressSanitizer + UndefinedBehaviorSanitizer (clang, build-fuzz/): their
# unit tests, then each libFuzzer target for a fixed time from seeds made of the project's own
# files (and those fuzz/make_fuzz_seeds.cpp writes: a tiny model file, over-deep pickles). Fails
# on any test failure, crash, leak, timeout (5 s per input) or allocation over 256 MB.
#   scripts/hardening.sh [SECONDS_PER_TARGET]   (default 20; findings land in build-fuzz/findings/)
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_TARGET=${1:-20}
BUILD=${SAGE_FUZZ_BUILD_DIR:-build-fuzz}
./scripts/setup.sh
if [ ! -f "$BUILD/build.ninja" ]; then
  cmake -S fuzz -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ >/dev/null
fi
cmake --build "$BUILD" -j "$(nproc)"

# LibTorch's own allocations at exit are not ours; the container-overflow check needs every
# library instrumented.
export ASAN_OPTIONS=detect_container_overflow=0:abort_on_error=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
"$BUILD/sanitized_tests" --gtest_brief=1

seeds="$BUILD/seeds"
rm -rf "$seeds" && mkdir -p "$seeds"/{bvh,npy,zip,recording,checkpoint,model_config,model_file,train_config}
cp configs/*.json "$seeds/model_config/"
cp configs/*.json "$seeds/train_config/"
printf '{"train": {"decoder": {"epochs": 4}}, "set": ["vqvae.lr=2e-4", "refiner.milestones=[4,8]", "precision=fp32"]}' > "$seeds/train_config/overrides.json"
"$BUILD/make_fuzz_seeds" "$seeds" >/dev/null
head -c 3000 examples/walk-elderly.csv > "$seeds/recording/csv"
printf '\x01{"frame": "openxr", "frames": [{"t": 0, "head": {"position": [0, 1.6, 0], "orientation": [0, 0, 0, 1]}, "left": {"position": [-0.3, 1.1, 0], "orientation": [0, 0, 0, 1]}, "right": {"position": [0.3, 1.1, 0], "orientation": [0, 0, 0, 1]}}, {"t": 0.0166, "head": {"position": [0, 1.6, 0], "orientation": [0, 0, 0, 1]}, "left": {"position": [-0.3, 1.1, 0], "orientation": [0, 0, 0, 1]}, "right": {"position": [0.3, 1.1, 0], "orientation": [0, 0, 0, 1]}}]}' > "$seeds/recording/json"
cat > "$seeds/bvh/small.bvh" <<'BVH'
HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 20 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 10 0 0
1 90 0 5 0 0 20 0 5
BVH
/usr/bin/python3 - "$seeds" <<'PY'
import io, sys, zipfile
import numpy as np, torch
seeds = sys.argv[1]
np.save(f"{seeds}/npy/f4.npy", np.arange(12, dtype="<f4").reshape(3, 4))
np.save(f"{seeds}/npy/f8_fortran.npy", np.asfortranarray(np.arange(6.0).reshape(2, 3)))
np.save(f"{seeds}/npy/string.npy", np.array("sage"))
np.save(f"{seeds}/npy/i8_be.npy", np.arange(4, dtype=">i8"))
np.savez(f"{seeds}/zip/stored.npz", a=np.ones((2, 3), "<f4"), fps=np.array(60.0))
np.savez_compressed(f"{seeds}/zip/deflated.npz", poses=np.zeros((4, 66)), gender=np.array("neutral"))
torch.save({"w": torch.arange(6.0).view(2, 3), "b": torch.ones(3)[1:]}, f"{seeds}/checkpoint/state.pt")
torch.save({"state_dict": {"x": torch.zeros(2, dtype=torch.float16)}}, f"{seeds}/checkpoint/nested.pt")
PY

mkdir -p "$BUILD/findings"
run_target() {  # name
  local name=$1 corpus="$BUILD/corpus/$1" max_len=65536
  [ "$name" = model_file ] && max_len=$((4 * $(stat -c %s "$seeds/model_file/tiny.sage")))
  mkdir -p "$corpus"
  if ! "$BUILD/fuzz_$name" "$corpus" "$seeds/$name" -max_total_time="$SECONDS_PER_TARGET" \
      -timeout=5 -rss_limit_mb=2048 -malloc_limit_mb=256 -max_len=$max_len -print_final_stats=1 \
      -artifact_prefix="$BUILD/findings/$name-" > "$BUILD/fuzz_$name.log" 2>&1; then
    echo "hardening: fuzz_$name found a problem:"; tail -40 "$BUILD/fuzz_$name.log"; return 1
  fi
  echo "hardening: fuzz_$name: $(grep -o 'stat::number_of_executed_units: [0-9]*' "$BUILD/fuzz_$name.log" | grep -o '[0-9]*$') inputs, $(grep -o 'cov: [0-9]*' "$BUILD/fuzz_$name.log" | tail -1), no findings"
}
# Two at a time (one per core), nothing else running beside them.
status=0
targets=(bvh npy zip recording checkpoint model_config model_file train_config)
for ((i = 0; i < ${#targets[@]}; i += 2)); do
  run_target "${targets[i]}" & a=$!
  run_target "${targets[i + 1]}" & b=$!
  wait $a || status=1
  wait $b || status=1
done
exit $status
