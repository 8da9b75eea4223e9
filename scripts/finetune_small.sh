#!/usr/bin/env bash
# The second step of models/sage-small.sage: from the model scripts/train_small.sh writes (the
# base run), fine-tunes both diffusion models for more epochs (a warm restart of their learning
# rate), then the decoder (decoder-only, then jointly with both diffusion models) and the
# refiner on them, keeping the VQ-VAEs (about 53 minutes on 2 cores); then a second round of
# the same from that model at half the learning rate, without the refiner (about 36 minutes);
# then the decoder alone, first 60 epochs on the VQ-VAEs' latents of the true motion
# (decoder.encoded_latent_epochs: no sampling, so four times the windows per epoch at a fraction
# of the cost), then 6 epochs on the diffusion models' samples, then 2 epochs jointly with both
# diffusion models (about 43 minutes); then a fourth round, 50 more encoded epochs and 6
# sampled ones (about 40 minutes on an idle machine); then a fifth, the decoder on bent copies of
# the training sequences (train.augment: stooped postures the training styles never show), 30
# encoded epochs and 6 sampled ones (about 45 minutes); then a sixth, both diffusion models on the
# bent copies too and 4 more sampled decoder epochs (about 23 minutes); then a seventh of the
# same, with 3 blocks in each DiT (configs/sage-small-fast.json) started from the sixth's first 3
# and 2 DDIM steps (62 minutes on a 2-core first-generation Zen EPYC without AVX512-BF16); then
# an eighth, the lower diffusion model and the decoder on bent copies that also crouch by up to
# 3 cm (train.augment.crouch_metres; under 3 minutes on 2 cores with AVX512-BF16); then a ninth
# of the same from it, crouched by up to 6 cm with the decoder's hand loss weighted.
#   scripts/finetune_small.sh [BASE_MODEL] [DATA_DIR] [WORK_DIR]
#   (defaults: work/run-small/model.sage, work/bandai, work/)
# Resumable: run it again after an interruption and it continues where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${1:-work/run-small/model.sage}
DATA=${2:-work/bandai}
WORK=${3:-work}
SAGE=./build/sage

./scripts/build.sh --target sage >/dev/null
NOTE="Trained on Bandai-Namco-Research-Motiondataset-2 (Bandai Namco Research Inc., CC BY-NC 4.0; see models/LICENSE) and CMU Graphics Lab motion capture (subject 131)"

# [CONFIG=PRESET] round RUN INIT STAGES [--set KEY=VALUE ...]: one `sage train all` of PRESET
# (default sage-small) from INIT into $WORK/RUN, resumed where an earlier call stopped.
round() {
  local run=$1 init=$2 stages=$3
  shift 3
  local resume=()
  [ -f "$WORK/$run/config.json" ] && resume=(--resume)
  "$SAGE" train all --config "${CONFIG:-sage-small}" --init "$init" --data "$DATA" --run "$WORK/$run" "${resume[@]}" \
    --stages "$stages" "$@" --data-note "$NOTE"
}

round finetune-small "$BASE" diffusion-upper,diffusion-lower,decoder,refiner \
  --set diffusion_upper.epochs=36 --set diffusion_upper.lr=2e-4 --set 'diffusion_upper.milestones=[24,31]' \
  --set diffusion_lower.epochs=24 --set diffusion_lower.lr=2e-4 --set 'diffusion_lower.milestones=[16,21]' \
  --set decoder.epochs=12 --set decoder.decoder_only_epochs=6 --set decoder.lr=1e-4 --set decoder.finetune_lr=5e-5 \
  --set refiner.epochs=6 --set refiner.sequences=400 --set refiner.crops_per_sequence=4 --set refiner.input_noise=0.002
round finetune-small-2 "$WORK/finetune-small/model.sage" diffusion-upper,diffusion-lower,decoder \
  --set diffusion_upper.epochs=30 --set diffusion_upper.lr=1e-4 --set 'diffusion_upper.milestones=[20,26]' \
  --set diffusion_lower.epochs=20 --set diffusion_lower.lr=1e-4 --set 'diffusion_lower.milestones=[14,18]' \
  --set decoder.epochs=8 --set decoder.decoder_only_epochs=6 --set decoder.lr=1e-4 --set decoder.finetune_lr=5e-5
# The third round: the decoder alone, on encoded latents, then sampled ones, then jointly.
round finetune-small-3 "$WORK/finetune-small-2/model.sage" decoder \
  --set decoder.epochs=60 --set decoder.decoder_only_epochs=60 --set decoder.encoded_latent_epochs=60 \
  --set decoder.windows_per_sequence=20 --set 'decoder.milestones=[45]' --set decoder.gamma=0.3
round finetune-small-4 "$WORK/finetune-small-3/model.sage" decoder \
  --set decoder.epochs=6 --set decoder.decoder_only_epochs=6 --set decoder.lr=1e-4 \
  --set 'decoder.milestones=[4]' --set decoder.gamma=0.3
round finetune-small-5 "$WORK/finetune-small-4/model.sage" decoder \
  --set decoder.epochs=2 --set decoder.decoder_only_epochs=0 --set decoder.finetune_lr=5e-5
# The fourth round: 50 more encoded-latent epochs (a warm restart), then 6 sampled ones (2 joint
# epochs after them raised Lower PE, models/sage-small-training/HISTORY.md, so the round stops there).
round finetune-small-6 "$WORK/finetune-small-5/model.sage" decoder \
  --set decoder.epochs=50 --set decoder.decoder_only_epochs=50 --set decoder.encoded_latent_epochs=50 \
  --set decoder.windows_per_sequence=20 --set decoder.lr=2e-4 --set 'decoder.milestones=[35]' --set decoder.gamma=0.3
round finetune-small-7 "$WORK/finetune-small-6/model.sage" decoder \
  --set decoder.epochs=6 --set decoder.decoder_only_epochs=6 --set decoder.lr=1e-4 \
  --set 'decoder.milestones=[4]' --set decoder.gamma=0.3
# The fifth round: the decoder on the training sequences and one bent copy of each (spine -5 to
# 15 degrees, neck 0 to 30 forward, the head turning 0-100% of it back), encoded then sampled.
round finetune-small-8 "$WORK/finetune-small-7/model.sage" decoder \
  --set augment.bent_copies=1 \
  --set decoder.epochs=30 --set decoder.decoder_only_epochs=30 --set decoder.encoded_latent_epochs=30 \
  --set decoder.windows_per_sequence=10 --set decoder.lr=1e-4 --set 'decoder.milestones=[20]' --set decoder.gamma=0.3
round finetune-small-9 "$WORK/finetune-small-8/model.sage" decoder \
  --set augment.bent_copies=1 \
  --set decoder.epochs=6 --set decoder.decoder_only_epochs=6 --set decoder.lr=1e-4 \
  --set 'decoder.milestones=[4]' --set decoder.gamma=0.3
# The sixth round: both diffusion models on the bent copies too (8 epochs each, lr 1e-4, x0.3
# at 6), then 4 sampled decoder epochs on their latents (lr 5e-5, x0.3 at 3).
round finetune-small-10 "$WORK/finetune-small-9/model.sage" diffusion-upper,diffusion-lower,decoder \
  --set augment.bent_copies=1 \
  --set diffusion_upper.epochs=8 --set diffusion_upper.lr=1e-4 --set 'diffusion_upper.milestones=[6]' --set diffusion_upper.gamma=0.3 \
  --set diffusion_lower.epochs=8 --set diffusion_lower.lr=1e-4 --set 'diffusion_lower.milestones=[6]' --set diffusion_lower.gamma=0.3 \
  --set decoder.epochs=4 --set decoder.decoder_only_epochs=4 --set decoder.encoded_latent_epochs=0 --set decoder.lr=5e-5 \
  --set 'decoder.milestones=[3]' --set decoder.gamma=0.3
# The seventh round (configs/sage-small-fast.json): 3 blocks in each DiT where sage-small has 4,
# started from the first 3 of the sixth round's (the last block dropped), both diffusion models on
# the copies again (8 epochs each, lr 2e-4, x0.3 at 6), then 4 sampled decoder epochs (lr 5e-5, x0.3
# at 3) on their 2-step samples.
CONFIG=configs/sage-small-fast.json round finetune-small-11 "$WORK/finetune-small-10/model.sage" \
  diffusion-upper,diffusion-lower,decoder --set augment.bent_copies=1 \
  --set diffusion_upper.epochs=8 --set diffusion_upper.lr=2e-4 --set 'diffusion_upper.milestones=[6]' --set diffusion_upper.gamma=0.3 \
  --set diffusion_lower.epochs=8 --set diffusion_lower.lr=2e-4 --set 'diffusion_lower.milestones=[6]' --set diffusion_lower.gamma=0.3 \
  --set decoder.epochs=4 --set decoder.decoder_only_epochs=4 --set decoder.encoded_latent_epochs=0 --set decoder.lr=5e-5 \
  --set 'decoder.milestones=[3]' --set decoder.gamma=0.3
CONFIG=configs/sage-small-fast.json round finetune-small-12 "$WORK/finetune-small-11/model.sage" \
  diffusion-lower,decoder --set augment.bent_copies=1 --set 'augment.crouch_metres=[0,0.03]' \
  --set diffusion_lower.epochs=4 --set diffusion_lower.lr=1e-4 --set 'diffusion_lower.milestones=[3]' --set diffusion_lower.gamma=0.3 \
  --set decoder.epochs=3 --set decoder.decoder_only_epochs=3 --set decoder.encoded_latent_epochs=0 --set decoder.lr=5e-5 \
  --set 'decoder.milestones=[2]' --set decoder.gamma=0.3
CONFIG=configs/sage-small-fast.json round finetune-small-13 "$WORK/finetune-small-12/model.sage" \
  diffusion-lower,decoder --set augment.bent_copies=1 --set 'augment.crouch_metres=[0,0.06]' \
  --set diffusion_lower.epochs=4 --set diffusion_lower.lr=1e-4 --set 'diffusion_lower.milestones=[3]' --set diffusion_lower.gamma=0.3 \
  --set decoder.epochs=3 --set decoder.decoder_only_epochs=3 --set decoder.encoded_latent_epochs=0 --set decoder.lr=5e-5 \
  --set 'decoder.milestones=[2]' --set decoder.gamma=0.3 --set decoder.hand_weight=5
# The tenth round: the motion of Bandai-Namco dataset 1 beside dataset 2 (side steps, walking
# backwards, bows; prepared with its own held-out splits: every walk-left take, the waving takes,
# and the "sad" and "tired" styles beside "elderly" and "exhausted"), and two more copies of
# each training sequence: mirrored, and for locomotion played backwards.
DATA1=${DATA1:-../shared/data}
"$SAGE" prepare bvh --input "$DATA1/bandai-namco-2" "$DATA1/bandai-namco-1" "$DATA1/cmu" --output "$WORK/bandai-v2" \
  --val-fraction 0 --test-fraction 0 --split lateral=dataset-1_walk-left_ --split 'content=_wave-|dataset-1_bye' \
  --split 'validation=_elderly_|_sad_' --split 'test=_exhausted_|_tired_'
NOTE="Trained on Bandai-Namco-Research-Motiondataset-1 and -2 (Bandai Namco Research Inc., CC BY-NC 4.0; see models/LICENSE) and CMU Graphics Lab motion capture (subject 131)"
DATA="$WORK/bandai-v2" CONFIG=configs/sage-small-fast.json round finetune-small-14 "$WORK/finetune-small-13/model.sage" \
  diffusion-lower,decoder --set augment.bent_copies=1 --set 'augment.crouch_metres=[0,0.06]' \
  --set augment.mirror=true --set augment.reverse_locomotion=true \
  --set diffusion_lower.epochs=4 --set diffusion_lower.lr=1e-4 --set 'diffusion_lower.milestones=[3]' --set diffusion_lower.gamma=0.3 \
  --set decoder.epochs=3 --set decoder.decoder_only_epochs=3 --set decoder.encoded_latent_epochs=0 --set decoder.lr=5e-5 \
  --set 'decoder.milestones=[2]' --set decoder.gamma=0.3 --set decoder.hand_weight=5
echo "model: $WORK/finetune-small-14/model.sage"
