# @package _global_
# DTCP-4 (paper Sec. "Compensate Perceived E2E Delay"): all 1024 symbols; never a predicted
# command (l_p = 0, delta_T = infinity).
# One override sets the codec's symbols and the agent's rule: +preset=dtcp4
defaults:
  - override /codec: jscc_vib
  - override /agent: dtcp
codec:
  selected: 1024
agent:
  delta_t: .inf
  predict_straight: false
