#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/checkpoints/tgcp.pt): collect the
# expert dataset, train, install the weights and their recipe. Same commit + seeds give the
# same datasets (content hashes in the recipe); training is seeded (float rounding in
# multi-threaded kernels can still differ across machines).
#   bash scripts/train_tgcp.sh            # ~5 min collecting + ~28 min training on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/collect_expert_data.sh
.venv/bin/tocd-bench train agent=tgcp train.data=data/train train.val_data=data/val \
  train.epochs=2 train.val_every=1000 train.val_batches=60 train.log_every=50 \
  train.out=runs/tgcp
.venv/bin/python scripts/install_checkpoint.py runs/tgcp plugins/agents/checkpoints/tgcp.pt \
  scripts/train_tgcp.sh
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png
