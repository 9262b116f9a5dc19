#!/usr/bin/env bash
# The expert datasets every shipped model trains on (skipped when already collected):
# data/train, 200 episodes x 1000 slots in the training towns (~5 min on 2 cores, 9 GB; the
# JSCC codecs, JSCC-VIB with DTCP);
# data/s4_train_{0,100,200,300}, 4 x 300 episodes x 1000 slots in the training towns, one
# slot in four kept, raw frames (~15 min two at a time, 22 GB; TGCP);
# data/val, 16 episodes x 600 slots in the held-out test towns (seed 1).
#   bash scripts/recipes/collect_expert_data.sh [train] [s4] [val]   # default: all three
set -euo pipefail
cd "$(dirname "$0")/../.."
bash scripts/setup.sh
tb=.venv/bin/tocd-bench
sets=" ${*:-train s4 val} "
if [[ $sets == *" train "* ]]; then
  [ -f data/train/manifest.json ] ||
    $tb collect collect.episodes=200 collect.max_slots=1000 collect.out=data/train
fi
expert_set() {  # seed
  [ -f "data/s4_train_$1/manifest.json" ] ||
    $tb collect collect.episodes=300 collect.max_slots=1000 collect.seed="$1" \
      collect.slot_stride=4 collect.image_encoding=raw collect.out="data/s4_train_$1" progress=false
}
if [[ $sets == *" s4 "* ]]; then
  expert_set 0 & a=$!
  expert_set 100 & b=$!
  wait $a
  wait $b
  expert_set 200 & a=$!
  expert_set 300 & b=$!
  wait $a
  wait $b
fi
if [[ $sets == *" val "* ]]; then
  [ -f data/val/manifest.json ] ||
    $tb collect collect.episodes=16 collect.max_slots=600 collect.seed=1 \
      'collect.towns=[test_town05,test_town06,test_town07,test_town08]' 'collect.routes=[0,4]' \
      collect.out=data/val
fi
