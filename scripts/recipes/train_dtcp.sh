#!/usr/bin/env bash
# Recipe of the shipped JSCC-VIB + DTCP pair (plugins/agents/dtcp/checkpoints/dtcp.pt and
# plugins/codecs/checkpoints/jscc_vib.pt), trained jointly (paper Algorithm 1) over the
# OFDM channel (SNR drawn per batch from codec.train_snr_db, the selected symbols l per batch
# from codec.train_selected):
#   1. behaviour cloning on the expert frames of data/train, warm-started from the shipped
#      TGCP (everything but the front end) and JSCC-AE (the vehicle's encoder): runs/dtcp_bc
#      (3600 steps, ~43 min on 2 cores), installed there as the pair that drives in 2;
#   2. DAgger: the BC pair drives the training towns over its own link (OFDM at 20 dB, and at
#      5 dB for a wider spread of states) while the expert labels every slot, two on-policy
#      sets of 100 episodes, one slot in two, side by side; then the BC pair is fine-tuned on
#      the expert and on-policy sets together: runs/dtcp (1100 steps, ~15 min), installed
#      with its recipe (the codec's part as the companion checkpoint).
# Collection is timed apart. Training is seeded.
#   bash scripts/recipes/train_dtcp.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
bash scripts/recipes/collect_expert_data.sh train val
tb=.venv/bin/tocd-bench
pair=(agent=dtcp codec=jscc_vib channel=ofdm train.val_data=data/val train.ema_decay=0.999
      train.val_every=500 train.val_batches=10 train.log_every=25)
[ -f runs/dtcp_bc/model.pt ] ||
  $tb train "${pair[@]}" train.data=data/train \
    agent.init_tgcp=plugins/agents/tgcp/checkpoints/tgcp.pt \
    codec.init=plugins/codecs/checkpoints/jscc_ae.pt train.max_steps=3600 train.lr=3e-4 \
    train.warmup_steps=100 train.out=runs/dtcp_bc train.install=runs/dtcp_bc/dtcp.pt \
    +train.install_companions.codec=runs/dtcp_bc/jscc_vib.pt

dagger() {  # name seed snr: 100 episodes x 1000 slots, one slot in two
  [ -f "data/$1/manifest.json" ] ||
    $tb collect collect.episodes=100 collect.max_slots=1000 collect.seed="$2" \
      collect.slot_stride=2 collect.image_encoding=raw collect.out="data/$1" \
      "collect.dagger.driver={name:dtcp,threads:1,checkpoint:runs/dtcp_bc/dtcp.pt}" \
      "collect.dagger.codec={name:jscc_vib,threads:1,checkpoint:runs/dtcp_bc/jscc_vib.pt}" \
      "collect.dagger.channel={name:ofdm,snr_db:$3}" progress=false
}
dagger dagger_vib_a 2 20 & a=$!
dagger dagger_vib_b 3 5 & b=$!
wait $a
wait $b
[ -f runs/dtcp/model.pt ] ||
  $tb train "${pair[@]}" "train.data=[data/train,data/dagger_vib_a,data/dagger_vib_b]" \
    train.init=runs/dtcp_bc/model.pt train.max_steps=1100 train.lr=1e-4 \
    train.warmup_steps=50 train.out=runs/dtcp \
    train.install=plugins/agents/dtcp/checkpoints/dtcp.pt \
    +train.install_companions.codec=plugins/codecs/checkpoints/jscc_vib.pt
mkdir -p docs/dtcp
cp runs/dtcp_bc/curves.png docs/dtcp/curves_bc.png
cp runs/dtcp/curves.png docs/dtcp/curves.png
