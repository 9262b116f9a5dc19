#!/usr/bin/env bash
# Issue protocol of the JSCC closed loop: TGCP driving on JSCC-AE / JSCC-VAE reconstructions
# over OFDM at 0, 5, 10, 15 and 20 dB, each point the default test protocol (4 test towns x
# 4 routes x 4 weathers x 3 repetitions = 192 episodes; JSCC-AE at 0 dB took 78 min on
# 2 cores). Each point is its own run in runs/loop_jscc_protocol/CODEC_SNR; a point whose
# record is complete is skipped and a stopped one goes on from its finished episodes
# (partial/), so the script can be stopped and started again.
# Endpoints first: 0 and 20 dB for both codecs, then 10, 5, 15. Points named as arguments
# (CODEC_SNR, e.g. jscc_vae_0) run alone, in the order given.
#   bash scripts/recipes/loop_jscc.sh && tocd-bench table runs/loop_jscc_protocol --by codec,channel.snr_db
set -euo pipefail
cd "$(dirname "$0")/../.."
points=("$@")
if [ ${#points[@]} -eq 0 ]; then
  for snr in 0 20 10 5 15; do
    for codec in jscc_ae jscc_vae; do points+=("${codec}_${snr}"); done
  done
fi
for point in "${points[@]}"; do
  codec=${point%_*}
  snr=${point##*_}
  out="runs/loop_jscc_protocol/${point}"
  if [ -f "$out/record.json" ] &&
     .venv/bin/python -c "import json,sys; sys.exit(json.load(open('$out/record.json'))['status'] != 'ok')"
  then
    continue
  fi
  .venv/bin/tocd-bench run agent=tgcp "codec=$codec" channel=ofdm "channel.snr_db=$snr" \
    eval.workers=2 progress=false "hydra.run.dir=$out"
done
