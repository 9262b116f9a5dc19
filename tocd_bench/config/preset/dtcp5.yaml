# @package _global_
# DTCP-5 (paper Sec. "Compensate Perceived E2E Delay"): all 1024 symbols; predicted commands
# in every situation, turning or not.
# One override sets the codec's symbols and the agent's rule: +preset=dtcp5
defaults:
  - override /codec: jscc_vib
  - override /agent: dtcp
codec:
  selected: 1024
agent:
  delta_t: 0.0
  predict_straight: true
