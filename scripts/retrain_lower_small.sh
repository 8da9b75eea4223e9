#!/usr/bin/env bash
# The lower body of models/sage-small.sage retrained from scratch on all the prepared data
# (Bandai-Namco datasets 1 and 2 and the CMU take, with mirrored, reversed and bent copies): the
# lower VQ-VAE (18 epochs) and the lower diffusion model (16) start fresh (`train all --fresh`),
# the decoder is fine-tuned from the shipped model on the new lower latents (6 epochs on the
# VQ-VAEs' latents, 4 on the diffusion models' samples); the upper networks stay the shipped ones.
# About 40 minutes on an idle 2-core machine with AVX512-BF16. The candidate is judged on the
# validation split against the shipped model (models/sage-small-training/HISTORY.md).
#   scripts/retrain_lower_small.sh [DATA_DIR] [RUN_DIR] [extra sage train all options, e.g. --resume]
#   (defaults: work/bandai-v2, as scripts/finetune_small.sh prepares it; work/legs1)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-work/bandai-v2}
RUN=${2:-work/legs1}
shift $(( $# < 2 ? $# : 2 ))
SAGE=${SAGE:-./build/sage}

[ "$SAGE" = ./build/sage ] && ./scripts/build.sh --target sage >/dev/null
"$SAGE" train all --config configs/sage-small-fast.json --init models/sage-small.sage \
  --data "$DATA" --run "$RUN" "$@" \
  --stages vqvae-lower,diffusion-lower,decoder --fresh vqvae-lower,diffusion-lower \
  --set augment.bent_copies=1 --set 'augment.crouch_metres=[0,0.06]' \
  --set augment.mirror=true --set augment.reverse_locomotion=true \
  --set vqvae.windows_per_sequence=8 \
  --set decoder.epochs=10 --set decoder.decoder_only_epochs=10 --set decoder.encoded_latent_epochs=6 \
  --set decoder.lr=2e-4 --set 'decoder.milestones=[8]' --set decoder.gamma=0.3 --set decoder.hand_weight=5 \
  --data-note "Trained on Bandai-Namco-Research-Motiondataset-1 and -2 (Bandai Namco Research Inc., CC BY-NC 4.0; see models/LICENSE) and CMU Graphics Lab motion capture (subject 131)"
echo "candidate: $RUN/model.sage"
