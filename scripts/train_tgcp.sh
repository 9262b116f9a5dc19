#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/checkpoints/tgcp.pt):
#   1. collect the expert dataset (data/train, data/val);
#   2. behaviour cloning from scratch: runs/tgcp_bc (8754 steps, ~28 min on 2 cores);
#   3. DAgger round 1: the BC model drives the training towns while the expert labels every
#      slot, two on-policy sets collected side by side (~6 min), then the BC model is
#      fine-tuned on the expert and on-policy sets together: runs/tgcp_dagger1 (4500 steps,
#      ~13 min);
#   4. DAgger round 2: the same with the round-1 model driving: runs/tgcp (1000 steps, ~3 min);
#   5. the light guard's scene-fact head: the round-2 model drives (two more on-policy sets),
#      and a head on its frozen encoder map learns the expert's light and lead facts:
#      runs/tgcp_guard (2000 steps of 64, ~7 min; no other weight changes);
#   6. the gap guard's head: the expert drives close behind cars (four close-gap sets, the
#      default expert labelling, ~5 min), and a second head on the same frozen map learns
#      from them and the stage-5 sets, with the slots far from a car thinned to 10 %:
#      runs/tgcp_gap (one epoch, 1496 steps of 64, ~5 min);
#   7. join the two heads, stage 5's for the light facts and stage 6's for lead_gap, on the
#      round-2 trunk (runs/tgcp_heads);
#   8. the green start's go at the stop line: the joined model drives (two on-policy sets of
#      25 episodes, seeds 12 and 13, ~4 min), and scripts/calibrate_go.py writes into it the
#      light head's level that tells a green from a red where the car stands at the line
#      (agent.go_stop_p; under 1 min of reading); then install the weights and their recipe
#      (each stage's datasets, by content hash).
# The drivers of each round differ in one controller setting, for a wider spread of states.
# Same commit + seeds give the same expert datasets; training is seeded (float rounding in
# multi-threaded kernels can still differ across machines, and with it the on-policy sets).
#   bash scripts/train_tgcp.sh
# A variant of the recipe: a tag, then overrides added to every train stage. Its stages and
# on-policy sets go to runs/TAG_* and data/TAG_*, and nothing is installed:
#   bash scripts/train_tgcp.sh TAG 'agent.net.affordances=[light_stop]' &&
#     tocd-bench run agent=tgcp agent.checkpoint=runs/TAG_tgcp/model.pt eval.workers=2
# e.g. the whole recipe in bf16 (37.6-38.4 min of optimiser steps on 2 Zen 4 cores; the fp32 one
# took 56.1 min, measured on two machines;
# it drove worse in both its runs, DS 75.0 and 55.6, docs/learning "The recipe in bf16"):
#   bash scripts/train_tgcp.sh bf16 train.precision=bf16
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/collect_expert_data.sh
tb=.venv/bin/tocd-bench
tag=${1:+${1}_}
shift $(($# > 0 ? 1 : 0))
common=(train.val_batches=60 train.log_every=50 "$@")

dagger() {  # name seed driver-settings [episodes]
  [ -f "data/$tag$1/manifest.json" ] ||
    $tb collect collect.episodes="${4:-50}" collect.max_slots=1000 collect.seed="$2" \
      collect.out="data/$tag$1" "collect.dagger.driver={name:tgcp,$3}" progress=false
}
round() {  # name-a seed-a settings-a name-b seed-b settings-b [episodes]: side by side
  dagger "$1" "$2" "$3" "${7:-50}" & local a=$!
  dagger "$4" "$5" "$6" "${7:-50}" & local b=$!
  wait $a
  wait $b
}

r=runs/$tag d=data/$tag
[ -f ${r}tgcp_bc/model.pt ] ||
  $tb train agent=tgcp train.data=data/train train.val_data=data/val "${common[@]}" train.epochs=2 \
    train.val_every=1000 train.out=${r}tgcp_bc

round dagger_a 2 "checkpoint:${r}tgcp_bc/model.pt" \
      dagger_b 3 "checkpoint:${r}tgcp_bc/model.pt,brake_speed:0.2"
[ -f ${r}tgcp_dagger1/model.pt ] ||
  $tb train agent=tgcp "train.data=[data/train,${d}dagger_a,${d}dagger_b]" train.val_data=data/val "${common[@]}" \
    train.init=${r}tgcp_bc/model.pt train.max_steps=4500 train.lr=2e-4 \
    train.warmup_steps=100 train.val_every=500 train.out=${r}tgcp_dagger1

round dagger2_a 4 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.6" \
      dagger2_b 5 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.5"
[ -f ${r}tgcp/model.pt ] ||
  $tb train agent=tgcp \
    "train.data=[data/train,${d}dagger_a,${d}dagger_b,${d}dagger2_a,${d}dagger2_b]" \
    train.val_data=data/val "${common[@]}" train.init=${r}tgcp_dagger1/model.pt train.max_steps=1000 \
    train.lr=1e-4 train.warmup_steps=50 train.val_every=500 train.out=${r}tgcp

round guard_a 6 "checkpoint:${r}tgcp/model.pt" \
      guard_b 7 "checkpoint:${r}tgcp/model.pt,brake_speed:0.2"
head=(train.init=${r}tgcp/model.pt agent.train_head_only=true agent.standstill_keep=1
      'agent.net.affordances=[light_distance,light_stop,lead_gap]'
      agent.net.affordance_source=map agent.affordance_scales.light_distance=30
      agent.affordance_scales.lead_gap=10 train.batch_size=64 train.max_steps=2000
      train.lr=1e-3 train.warmup_steps=50 train.val_every=500)
[ -f ${r}tgcp_guard/model.pt ] ||
  $tb train agent=tgcp "train.data=[data/train,${d}guard_a,${d}guard_b]" train.val_data=data/val "${common[@]}" \
    "${head[@]}" train.out=${r}tgcp_guard

set_of() {  # name seed driver [overrides]: 50 episodes x 1000 slots, labelled by the expert
  [ -f "data/$1/manifest.json" ] ||
    $tb collect collect.episodes=50 collect.max_slots=1000 collect.seed="$2" "${@:4}" \
      collect.out="data/$1" "collect.dagger.driver=$3" progress=false
}
set_of close_a 8 '{name:expert,min_gap:0.5,time_gap:0.4}' & a=$!
set_of close_b 9 '{name:expert,min_gap:1.2,time_gap:0.6}' & b=$!
wait $a
wait $b
set_of close_c 10 '{name:expert,min_gap:0.5,time_gap:0.4}' world.n_vehicles=60 & a=$!
set_of close_d 11 '{name:expert,min_gap:1.2,time_gap:0.6}' world.n_vehicles=60 & b=$!
wait $a
wait $b
[ -f ${r}tgcp_gap/model.pt ] ||
  $tb train agent=tgcp \
    "train.data=[data/train,${d}guard_a,${d}guard_b,data/close_a,data/close_b,data/close_c,data/close_d]" \
    train.val_data=data/val "${common[@]}" "${head[@]}" agent.far_keep=0.1 train.out=${r}tgcp_gap
.venv/bin/python scripts/join_fact_heads.py ${r}tgcp_heads \
  ${r}tgcp_guard:light_distance,light_stop ${r}tgcp_gap:lead_gap
round calib_12 12 "checkpoint:${r}tgcp_heads/model.pt" \
      calib_13 13 "checkpoint:${r}tgcp_heads/model.pt" 25
.venv/bin/python scripts/calibrate_go.py ${r}tgcp_heads/model.pt ${d}calib_12 ${d}calib_13 --write
[ -n "$tag" ] && exit 0
.venv/bin/python scripts/install_checkpoint.py runs/tgcp_heads \
  plugins/agents/checkpoints/tgcp.pt scripts/train_tgcp.sh
cp runs/tgcp_bc/curves.png docs/learning/tgcp_bc_curves.png
cp runs/tgcp_dagger1/curves.png docs/learning/tgcp_dagger1_curves.png
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png
cp runs/tgcp_guard/curves.png docs/learning/tgcp_guard_curves.png
cp runs/tgcp_gap/curves.png docs/learning/tgcp_gap_curves.png
