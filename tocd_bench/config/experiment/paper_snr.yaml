# @package _global_
# Paper, Fig. "SNR": driving score against the OFDM channel's SNR, the classical codecs at
# the paper's ratios (JPEG 0.232, JPEG2000 0.251, BPG 0.183), the JSCC codecs at their own,
# on the paper's sections. By hand:
#   tocd-bench run -m +experiment=paper_snr codec=bpg codec.target_ratio=0.183 \
#     channel.snr_db=0,5,10,15,20
defaults:
  - override /eval: paper
  - override /channel: ofdm
  - override /agent: tgcp
