# @package _global_
# Paper, Fig. "delay": driving score against the end-to-end delay delta [slots] of
# DTCP-1..5 (on JSCC-VIB) and of BPG at 0.183 driven by TGCP, OFDM at 20 dB, on the paper's
# sections. The paper gives only delta; here it is split over the two ways of the link:
# delay.uplink = delta - delta // 2, delay.downlink = delta // 2 (encode, agent and control
# at 0), so the edge sees a frame delta - delta // 2 slots old and its command acts
# delta // 2 slots after it is sent. Override delay.* for another split. By hand:
#   tocd-bench run -m +experiment=paper_delay codec=bpg codec.target_ratio=0.183 \
#     agent=tgcp delay.uplink=1,2,3 delay.downlink=1
#   tocd-bench run -m +experiment=paper_delay +preset=dtcp1,dtcp4 delay.uplink=10 \
#     delay.downlink=10
defaults:
  - override /eval: paper
  - override /channel: ofdm
channel:
  snr_db: 20.0
