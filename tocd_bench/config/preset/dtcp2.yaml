# @package _global_
# DTCP-2 (paper Sec. "Compensate Perceived E2E Delay"): the 504 strongest JSCC-VIB symbols;
# predicted commands when turning and delta >= delta_T = 10.
# One override sets the codec's symbols and the agent's rule: +preset=dtcp2
defaults:
  - override /codec: jscc_vib
  - override /agent: dtcp
codec:
  selected: 504
agent:
  delta_t: 10.0
  predict_straight: false
