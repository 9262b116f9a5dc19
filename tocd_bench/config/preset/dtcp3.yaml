# @package _global_
# DTCP-3 (paper Sec. "Compensate Perceived E2E Delay"): all 1024 symbols; predicted commands
# whenever turning (delta_T = 0).
# One override sets the codec's symbols and the agent's rule: +preset=dtcp3
defaults:
  - override /codec: jscc_vib
  - override /agent: dtcp
codec:
  selected: 1024
agent:
  delta_t: 0.0
  predict_straight: false
