# @package _global_
# Paper, Fig. "bandwidth compression ratio": classical codecs fitted frame by frame to a
# bandwidth compression ratio l_z / l_x (codec.target_ratio), TGCP driving what they decode,
# over OFDM at 20 dB, on the paper's sections. tocd-bench reproduce sweeps each codec over
# its own grid of ratios (tocd_bench/experiments/paper.py); by hand:
#   tocd-bench run -m +experiment=paper_bandwidth codec=jpeg codec.target_ratio=0.1,0.2,0.4
defaults:
  - override /eval: paper
  - override /channel: ofdm
  - override /agent: tgcp
channel:
  snr_db: 20.0
