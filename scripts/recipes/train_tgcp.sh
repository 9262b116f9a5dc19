#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/tgcp/checkpoints/tgcp.pt):
#   1. collect the expert datasets: four sets of 300 episodes, one slot in four kept
#      (data/s4_train_{0,100,200,300}, ~15 min two at a time, 22 GB), and data/val;
#   2. behaviour cloning from scratch, the light facts (light_distance, light_stop, lead_gap)
#      learnt from the encoder map as auxiliary targets, the weights averaged (EMA 0.999):
#      runs/tgcp_bc (7000 steps, ~19 min on 2 cores);
#   3. DAgger round 1: the BC model drives the training towns while the expert labels every
#      slot, two on-policy sets of 100 episodes, one slot in two, side by side (~7 min), then
#      the BC model is fine-tuned on the expert and on-policy sets together: runs/tgcp_dagger1
#      (3800 steps, ~10 min);
#   4. DAgger round 2: the same with the round-1 model driving: runs/tgcp (2500 steps, ~6 min),
#      installed with its recipe (train.install): the auxiliary head, which nothing drives
#      on, is left out of the installed file.
# Training took 35.5 min of optimiser time on 2 AVX2 EPYC cores at 2445 MHz (docs/learning);
# collection is timed apart. The drivers of each round differ in one controller setting, for
# a wider spread of states. Same commit + seeds give the same expert datasets on one kind of
# CPU; training is seeded (float rounding in multi-threaded kernels can still differ across
# machines, and with it the on-policy sets).
#   bash scripts/recipes/train_tgcp.sh
# A variant of the recipe: a tag, then overrides added to every train stage. Its stages and
# on-policy sets go to runs/TAG_* and data/TAG_*, and nothing is installed:
#   bash scripts/recipes/train_tgcp.sh TAG train.ema_decay=null &&
#     tocd-bench run agent=tgcp agent.checkpoint=runs/TAG_tgcp/model.pt eval.workers=2
set -euo pipefail
cd "$(dirname "$0")/../.."
bash scripts/recipes/collect_expert_data.sh
tb=.venv/bin/tocd-bench
tag=${1:+${1}_}
shift $(($# > 0 ? 1 : 0))
common=(train.val_batches=60 train.log_every=50
        'agent.net.affordances=[light_distance,light_stop,lead_gap]'
        agent.net.affordance_source=map agent.affordance_scales.light_distance=30
        agent.affordance_scales.lead_gap=10 train.ema_decay=0.999 "$@")
expert=data/s4_train_0,data/s4_train_100,data/s4_train_200,data/s4_train_300

dagger() {  # name seed driver-settings: 100 episodes x 1000 slots, one slot in two
  [ -f "data/$tag$1/manifest.json" ] ||
    $tb collect collect.episodes=100 collect.max_slots=1000 collect.seed="$2" \
      collect.slot_stride=2 collect.image_encoding=raw collect.out="data/$tag$1" \
      "collect.dagger.driver={name:tgcp,$3}" progress=false
}
round() {  # name-a seed-a settings-a name-b seed-b settings-b: side by side
  dagger "$1" "$2" "$3" & local a=$!
  dagger "$4" "$5" "$6" & local b=$!
  wait $a
  wait $b
}

r=runs/$tag d=data/$tag
[ -f ${r}tgcp_bc/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert]" train.val_data=data/val "${common[@]}" \
    train.epochs=2 train.max_steps=7000 train.val_every=1000 train.out=${r}tgcp_bc

round dagger_a 2 "checkpoint:${r}tgcp_bc/model.pt" \
      dagger_b 3 "checkpoint:${r}tgcp_bc/model.pt,brake_speed:0.2"
[ -f ${r}tgcp_dagger1/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert,${d}dagger_a,${d}dagger_b]" train.val_data=data/val \
    "${common[@]}" train.init=${r}tgcp_bc/model.pt train.max_steps=3800 train.lr=2e-4 \
    train.warmup_steps=100 train.val_every=500 train.out=${r}tgcp_dagger1

round dagger2_a 4 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.6" \
      dagger2_b 5 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.5"
install=()
[ -n "$tag" ] || install=(train.install=plugins/agents/tgcp/checkpoints/tgcp.pt)
[ -f ${r}tgcp/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert,${d}dagger_a,${d}dagger_b,${d}dagger2_a,${d}dagger2_b]" \
    train.val_data=data/val "${common[@]}" train.init=${r}tgcp_dagger1/model.pt \
    train.max_steps=2500 train.lr=1e-4 train.warmup_steps=50 train.val_every=500 \
    train.out=${r}tgcp "${install[@]}"
[ -n "$tag" ] && exit 0
cp runs/tgcp_bc/curves.png docs/learning/tgcp_bc_curves.png
cp runs/tgcp_dagger1/curves.png docs/learning/tgcp_dagger1_curves.png
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png
