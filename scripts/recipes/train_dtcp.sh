#!/usr/bin/env bash
# Recipe of the shipped JSCC-VIB + DTCP pair (plugins/agents/dtcp/checkpoints/dtcp.pt and
# plugins/codecs/checkpoints/jscc_vib.pt): trained jointly (paper Algorithm 1) over the
# OFDM channel (SNR drawn per batch from codec.train_snr_db, the selected symbols l per batch
# from codec.train_selected) on the expert frames of data/train, warm-started from the
# shipped TGCP (everything but the front end) and JSCC-AE (the vehicle's encoder), then
# installed with its recipe. Training is seeded.
#   bash scripts/recipes/train_dtcp.sh [STEPS]
set -euo pipefail
cd "$(dirname "$0")/../.."
bash scripts/recipes/collect_expert_data.sh train val
mkdir -p docs/dtcp
.venv/bin/tocd-bench train agent=dtcp codec=jscc_vib channel=ofdm train.data=data/train \
  train.val_data=data/val agent.init_tgcp=plugins/agents/tgcp/checkpoints/tgcp.pt \
  agent.init_jscc=plugins/codecs/checkpoints/jscc_ae.pt "train.max_steps=${1:-2000}" \
  train.lr=3e-4 train.warmup_steps=100 train.ema_decay=0.999 train.val_every=500 \
  train.val_batches=10 train.log_every=25 train.out=runs/dtcp \
  train.install=plugins/agents/dtcp/checkpoints/dtcp.pt \
  +train.install_companions.codec=plugins/codecs/checkpoints/jscc_vib.pt
cp runs/dtcp/curves.png docs/dtcp/curves.png
