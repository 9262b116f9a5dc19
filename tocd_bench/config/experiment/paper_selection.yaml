# @package _global_
# Paper, Fig. "selected JSCC symbols": DTCP-1 on JSCC-VIB sending only its l highest-energy
# symbols (l = 168, 336, ..., 1008 and all 1024), OFDM at 20 dB, on the paper's sections.
# By hand (a +preset after the +experiment, whose choices it overrides):
#   tocd-bench run -m +experiment=paper_selection +preset=dtcp1 codec.selected=168,504,1024
defaults:
  - override /eval: paper
  - override /channel: ofdm
channel:
  snr_db: 20.0
