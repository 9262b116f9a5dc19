# @package _global_
# Paper, Fig. "selected JSCC symbols": DTCP-1 on JSCC-VIB sending only its l highest-energy
# symbols (l = 168, 336, ..., 1008 and all 1024), OFDM at 20 dB, on the paper's sections.
# Its points need the jscc_vib codec and the dtcp1 agent; tocd-bench reproduce shows them
# as not available until those plugins exist.
defaults:
  - override /eval: paper
  - override /channel: ofdm
channel:
  snr_db: 20.0
