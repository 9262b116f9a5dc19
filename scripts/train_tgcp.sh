#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/checkpoints/tgcp.pt):
#   1. collect the expert dataset (data/train, data/val);
#   2. behaviour cloning from scratch: runs/tgcp_bc (~28 min on 2 cores);
#   3. one DAgger round: that model drives the training towns while the expert labels every
#      slot (data/dagger_a at the default controller, data/dagger_b braking later), two
#      collections side by side (~20 min);
#   4. fine-tune the BC model on the expert and on-policy sets together: runs/tgcp;
#   5. install the weights and their recipe.
# Same commit + seeds give the same expert datasets (content hashes in the recipe); training
# is seeded (float rounding in multi-threaded kernels can still differ across machines, and
# with it the on-policy sets).
#   bash scripts/train_tgcp.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/collect_expert_data.sh
tb=.venv/bin/tocd-bench
[ -f runs/tgcp_bc/model.pt ] ||
  $tb train agent=tgcp train.data=data/train train.val_data=data/val \
    train.epochs=2 train.val_every=1000 train.val_batches=60 train.log_every=50 \
    train.out=runs/tgcp_bc
dagger() {  # name seed extra-driver-settings
  [ -f "data/$1/manifest.json" ] ||
    $tb collect collect.episodes=50 collect.max_slots=1000 collect.seed="$2" \
      collect.out="data/$1" "collect.dagger.driver={name:tgcp,checkpoint:runs/tgcp_bc/model.pt$3}" \
      progress=false
}
dagger dagger_a 2 "" & a=$!
dagger dagger_b 3 ",brake_speed:0.2" & b=$!
wait $a
wait $b
FINETUNE
.venv/bin/python scripts/install_checkpoint.py runs/tgcp plugins/agents/checkpoints/tgcp.pt \
  scripts/train_tgcp.sh
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png
