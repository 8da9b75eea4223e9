#!/usr/bin/env bash
# The base run of models/sage-small.sage: prepares the Bandai-Namco BVH files (and the CMU take)
# with whole motion kinds and whole styles held out, then trains every stage of the sage-small
# preset; scripts/finetune_small.sh then fine-tunes its model into the shipped one.
#   scripts/train_small.sh [DATA_DIR] [WORK_DIR]   (defaults: ../shared/data, work/)
# Splits (first matching rule wins):
#   content     every wave-* take, all styles: motion kinds never seen in training
#   validation  the "elderly" style of the other kinds: a style never seen in training
#   test        the "exhausted" style of the other kinds
#   train       the rest (5 styles x 7 kinds, and the CMU take)
# Resumable: run it again after an interruption and it continues where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../shared/data}
WORK=${2:-work}
SAGE=./build/sage

./scripts/build.sh --target sage >/dev/null
"$SAGE" prepare bvh --input "$DATA/bandai-namco-2" "$DATA/cmu" --output "$WORK/bandai" \
  --val-fraction 0 --test-fraction 0 \
  --split content=_wave- --split validation=_elderly_ --split test=_exhausted_

resume=()
[ -f "$WORK/run-small/config.json" ] && resume=(--resume)
"$SAGE" train all --config sage-small --data "$WORK/bandai" --run "$WORK/run-small" "${resume[@]}" \
  --data-note "Trained on Bandai-Namco-Research-Motiondataset-2 (Bandai Namco Research Inc., CC BY-NC 4.0; see models/LICENSE) and CMU Graphics Lab motion capture (subject 131)"
echo "model: $WORK/run-small/model.sage"
