#!/usr/bin/env bash
# How well the placed body fits users of other sizes (docs/streaming.md, "The user's body"):
# validation takes of the Bandai-Namco data prepared at 0.9, 1.0 and 1.1 times their size,
# each calibrated on its first 2 seconds (sage calibrate) and inferred with and without that
# body (sage infer --body). Prints, per take and size, where the feet end up (the lower foot
# joint's median height; the ground truth's beside it) and how far the head and wrists are from
# their tracked points (IK on, as shipped).
#   scripts/measure_body_fit.sh [MODEL] [BVH_DIR] [WORK_DIR]
#   (defaults: models/sage-small.sage, ../shared/data/bandai-namco-2, work/body-fit)
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-models/sage-small.sage}
BVH=${2:-../shared/data/bandai-namco-2}
WORK=${3:-work/body-fit}
SAGE=./build/sage
./scripts/build.sh --target sage >/dev/null

TAKES=(dataset-2_walk_elderly_001 dataset-2_run_elderly_001 dataset-2_walk-turn-left_elderly_001
       dataset-2_raise-up-both-hands_elderly_002)
files=()
for t in "${TAKES[@]}"; do files+=("$BVH/$t.bvh.gz"); done

printf '%-42s %5s  %-22s %-22s %s\n' take size "feet, model body (cm)" "feet, --body (cm)" \
  "truth (cm)  body scale  head/wrists with --body (mm)"
for size in 0.9 1.0 1.1; do
  out="$WORK/size-$size"
  # Bandai-Namco's BVH is in centimetres: --scale 0.01 is the people as recorded.
  "$SAGE" -q prepare bvh --input "${files[@]}" --output "$out" --scale "$(awk "BEGIN {print $size / 100}")" \
    --val-fraction 0 --test-fraction 0 >/dev/null
  for t in "${TAKES[@]}"; do
    seq="$out/$t.npz"
    "$SAGE" calibrate "$seq" --model "$MODEL" --seconds 2 -o "$out/$t.body.json" >/dev/null
    plain=$("$SAGE" infer --model "$MODEL" --input "$seq" --output "$out/$t.plain.npz")
    fitted=$("$SAGE" infer --model "$MODEL" --input "$seq" --output "$out/$t.fitted.npz" \
      --body "$out/$t.body.json")
    feet() { sed -n 's/^feet: the lower foot joint \([-0-9.]*\) cm.*/\1/p' <<<"$1"; }
    points=$(sed -n 's/^tracked points: head \([0-9.]*\) mm, left wrist \([0-9.]*\) mm, right wrist \([0-9.]*\) mm.*/\1 \/ \2 \/ \3/p' <<<"$fitted")
    scale=$(sed -n 's/.*"scale": \([0-9.]*\).*/\1/p' "$out/$t.body.json")
    truth=$(/usr/bin/python3 -c "
import numpy as np, sys
z = np.load(sys.argv[1])['joints_world'][:, [10, 11], 2]
print('%.1f' % (100 * np.median(z.min(axis=1))))" "$seq")
    printf '%-42s %5s  %-22s %-22s %-11s %-11.3f %s\n' "$t" "$size" "$(feet "$plain")" \
      "$(feet "$fitted")" "$truth" "$scale" "$points"
  done
done
