#!/usr/bin/env bash
# Recipe of the shipped deep-JSCC checkpoints (plugins/codecs/checkpoints/jscc_ae.pt and
# jscc_vae.pt): the expert frames of scripts/recipes/collect_expert_data.sh, each codec trained
# over the OFDM channel (SNR drawn per batch from codec.train_snr_db), then installed with
# its recipe (train.install). Training is seeded.
#   bash scripts/recipes/train_jscc.sh [jscc_ae|jscc_vae ...]   # 19 (AE) and 22 (VAE) min on 2 cores
set -euo pipefail
cd "$(dirname "$0")/../.."
bash scripts/recipes/collect_expert_data.sh train val
mkdir -p docs/jscc
for codec in "${@:-jscc_ae jscc_vae}"; do
  for name in $codec; do
    .venv/bin/tocd-bench train "codec=$name" channel=ofdm train.data=data/train \
      train.val_data=data/val train.max_steps=2800 train.lr=1e-3 train.val_every=500 \
      train.val_batches=10 train.log_every=25 "train.out=runs/$name" \
      "train.install=plugins/codecs/checkpoints/$name.pt"
    cp "runs/$name/curves.png" "docs/jscc/${name}_curves.png"
  done
done
