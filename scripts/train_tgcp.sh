#!/usr/bin/env bash
# Recipe of the shipped TGCP checkpoint (plugins/agents/checkpoints/tgcp.pt):
#   1. collect the expert datasets: four sets of 300 episodes, one slot in four kept
#      (data/s4_train_{0,100,200,300}, ~15 min two at a time, 22 GB), and data/val;
#   2. behaviour cloning from scratch, the light facts (light_distance, light_stop, lead_gap)
#      learnt from the encoder map with the trunk, the weights averaged (EMA 0.999):
#      runs/tgcp_bc (7000 steps, ~19 min on 2 cores);
#   3. DAgger round 1: the BC model drives the training towns while the expert labels every
#      slot, two on-policy sets of 100 episodes, one slot in two, side by side (~7 min), then
#      the BC model is fine-tuned on the expert and on-policy sets together: runs/tgcp_dagger1
#      (3800 steps, ~10 min);
#   4. DAgger round 2: the same with the round-1 model driving: runs/tgcp (2500 steps, ~6 min);
#   5. the gap guard's head: the expert drives close behind cars (four close-gap sets, ~8 min),
#      and a head on the frozen round-2 encoder map learns the lead car's gap from them, the
#      expert sets and the round-2 sets, with the slots far from a car thinned to 10 %:
#      runs/tgcp_gap (1500 steps of 64, ~4 min; no other weight changes);
#   6. join the heads, the trunk's own for the light facts and stage 5's for lead_gap
#      (runs/tgcp_heads);
#   7. the green start's go at the stop line: the joined model drives (two on-policy sets of
#      25 episodes, seeds 12 and 13, ~2 min), and scripts/calibrate_go.py writes into it the
#      light head's level that tells a green from a red where the car stands at the line
#      (agent.go_stop_p); then install the weights and their recipe (each stage's datasets,
#      by content hash).
# Training (stages 2-5) took 39.4 min of optimiser time on 2 AVX2 EPYC cores at 2445 MHz
# (docs/learning, "The same, with DAgger 2 at 2500 steps"); collection is timed apart.
# The drivers of each round differ in one controller setting, for a wider spread of states.
# Same commit + seeds give the same expert datasets on one kind of CPU; training is seeded
# (float rounding in multi-threaded kernels can still differ across machines, and with it
# the on-policy sets).
#   bash scripts/train_tgcp.sh
# A variant of the recipe: a tag, then overrides added to every train stage. Its stages and
# on-policy sets go to runs/TAG_* and data/TAG_*, and nothing is installed:
#   bash scripts/train_tgcp.sh TAG train.ema_decay=null &&
#     tocd-bench run agent=tgcp agent.checkpoint=runs/TAG_tgcp_heads/model.pt eval.workers=2
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/collect_expert_data.sh
tb=.venv/bin/tocd-bench
tag=${1:+${1}_}
shift $(($# > 0 ? 1 : 0))
common=(train.val_batches=60 train.log_every=50
        'agent.net.affordances=[light_distance,light_stop,lead_gap]'
        agent.net.affordance_source=map agent.affordance_scales.light_distance=30
        agent.affordance_scales.lead_gap=10 train.ema_decay=0.999 "$@")
expert=data/s4_train_0,data/s4_train_100,data/s4_train_200,data/s4_train_300

dagger() {  # name seed driver-settings episodes slot-stride
  [ -f "data/$tag$1/manifest.json" ] ||
    $tb collect collect.episodes="$4" collect.max_slots=1000 collect.seed="$2" \
      collect.slot_stride="$5" collect.image_encoding=raw collect.out="data/$tag$1" \
      "collect.dagger.driver={name:tgcp,$3}" progress=false
}
round() {  # name-a seed-a settings-a name-b seed-b settings-b episodes slot-stride: side by side
  dagger "$1" "$2" "$3" "$7" "$8" & local a=$!
  dagger "$4" "$5" "$6" "$7" "$8" & local b=$!
  wait $a
  wait $b
}

r=runs/$tag d=data/$tag
[ -f ${r}tgcp_bc/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert]" train.val_data=data/val "${common[@]}" \
    train.epochs=2 train.max_steps=7000 train.val_every=1000 train.out=${r}tgcp_bc

round dagger_a 2 "checkpoint:${r}tgcp_bc/model.pt" \
      dagger_b 3 "checkpoint:${r}tgcp_bc/model.pt,brake_speed:0.2" 100 2
[ -f ${r}tgcp_dagger1/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert,${d}dagger_a,${d}dagger_b]" train.val_data=data/val \
    "${common[@]}" train.init=${r}tgcp_bc/model.pt train.max_steps=3800 train.lr=2e-4 \
    train.warmup_steps=100 train.val_every=500 train.out=${r}tgcp_dagger1

round dagger2_a 4 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.6" \
      dagger2_b 5 "checkpoint:${r}tgcp_dagger1/model.pt,lambda_c:0.5" 100 2
[ -f ${r}tgcp/model.pt ] ||
  $tb train agent=tgcp "train.data=[$expert,${d}dagger_a,${d}dagger_b,${d}dagger2_a,${d}dagger2_b]" \
    train.val_data=data/val "${common[@]}" train.init=${r}tgcp_dagger1/model.pt \
    train.max_steps=2500 train.lr=1e-4 train.warmup_steps=50 train.val_every=500 \
    train.out=${r}tgcp

set_of() {  # name seed driver [overrides]: 50 episodes x 1000 slots, labelled by the expert
  [ -f "data/$1/manifest.json" ] ||
    $tb collect collect.episodes=50 collect.max_slots=1000 collect.seed="$2" "${@:4}" \
      collect.image_encoding=raw collect.out="data/$1" "collect.dagger.driver=$3" progress=false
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
    "train.data=[$expert,${d}dagger2_a,${d}dagger2_b,data/close_a,data/close_b,data/close_c,data/close_d]" \
    train.val_data=data/val "${common[@]}" train.init=${r}tgcp/model.pt \
    agent.train_head_only=true agent.standstill_keep=1 agent.far_keep=0.1 \
    train.batch_size=64 train.max_steps=1500 train.lr=1e-3 train.warmup_steps=50 \
    train.val_every=500 train.out=${r}tgcp_gap
.venv/bin/python scripts/join_fact_heads.py ${r}tgcp_heads \
  ${r}tgcp:light_distance,light_stop ${r}tgcp_gap:lead_gap
round calib_12 12 "checkpoint:${r}tgcp_heads/model.pt" \
      calib_13 13 "checkpoint:${r}tgcp_heads/model.pt" 25 1
.venv/bin/python scripts/calibrate_go.py ${r}tgcp_heads/model.pt ${d}calib_12 ${d}calib_13 --write
[ -n "$tag" ] && exit 0
.venv/bin/python scripts/install_checkpoint.py runs/tgcp_heads \
  plugins/agents/checkpoints/tgcp.pt scripts/train_tgcp.sh
cp runs/tgcp_bc/curves.png docs/learning/tgcp_bc_curves.png
cp runs/tgcp_dagger1/curves.png docs/learning/tgcp_dagger1_curves.png
cp runs/tgcp/curves.png docs/learning/tgcp_curves.png
cp runs/tgcp_gap/curves.png docs/learning/tgcp_gap_curves.png
