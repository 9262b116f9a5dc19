# @package _global_
# DTCP-1 (paper Sec. "Compensate Perceived E2E Delay"): all 1024 JSCC-VIB symbols; predicted
# commands when turning and delta >= delta_T = 10.
# One override sets the codec's symbols and the agent's rule: +preset=dtcp1
defaults:
  - override /codec: jscc_vib
  - override /agent: dtcp
codec:
  selected: 1024
agent:
  delta_t: 10.0
  predict_straight: false
