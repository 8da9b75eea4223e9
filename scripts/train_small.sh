#!/usr/bin/env bash
# Reproduces models/sage-small.sage: prepares the Bandai-Namco BVH files with whole styles held
# out (one style for validation, one for test), then trains every stage of the sage-small preset.
#   scripts/train_small.sh [DATA_DIR] [WORK_DIR]   (defaults: ../shared/data/bandai-namco-2, work/)
# Resumable: run it again after an interruption and it continues where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../shared/data/bandai-namco-2}
WORK=${2:-work}
SAGE=./build/sage

./scripts/build.sh --target sage >/dev/null
# Style = the part of `dataset-2_{content}_{style}_{id}.bvh.gz` before the take id.
"$SAGE" prepare bvh --in "$DATA" --out "$WORK/bandai" \
  --group-regex '_([a-z]+)_[0-9]+[.]' --val-fraction 0.143 --test-fraction 0.143 --seed 0

resume=()
[ -f "$WORK/run-small/config.json" ] && resume=(--resume)
"$SAGE" train all --config sage-small --data "$WORK/bandai" --run "$WORK/run-small" "${resume[@]}" \
  --data-note "Trained on Bandai-Namco-Research-Motiondataset-2 (Bandai Namco Research Inc., CC BY-NC 4.0); see models/LICENSE"
echo "model: $WORK/run-small/model.sage"
