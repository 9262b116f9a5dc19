# The paper's numbers and claims about its four figures (Sec. "Evaluation on CARLA"), as
# data: tocd-bench reproduce puts `values` beside its own and gives each claim a verdict
# from the records (tocd_bench/experiments/claims.py). A check compares the driving score
# of `series` at x = `at` (or at every measured x in `over: [lo, hi]`) with `value` by
# `op`; `gap` compares the difference of two series at `at`; `saving` is the bandwidth
# saved at DS >= 90 against the best classical codec.

values:  # the figures' points the paper's text gives [DS]
  snr:
    DTCP-1: {5: 59.78, 0: 49.29}
  selection:
    DTCP-1: {1008: 89.28, 504: 80.81, 168: 52.15}

claims:
  - id: bandwidth-saving
    experiment: bandwidth
    section: Constrained Bandwidth Compression Ratio
    text: At DS 90, DTCP needs at least 99.19 % less bandwidth than the classical codecs.
    checks:
      - {saving: DTCP-1, against: [JPEG, JPEG2000, BPG], at_ds: 90, op: ">=", value: 0.9919}
  - id: bandwidth-starved
    experiment: bandwidth
    section: Constrained Bandwidth Compression Ratio
    text: Below a ratio of 0.05 the classical codecs drive no better than 20.
    checks:
      - {series: [JPEG, JPEG2000, BPG], over: [0, 0.05], op: "<=", value: 20}
  - id: snr-10db
    experiment: snr
    section: Noisy Fading Channel
    text: At 10 dB, JPEG, JPEG2000 and BPG score below 72 while DTCP stays above 89.
    checks:
      - {series: [JPEG, JPEG2000, BPG], at: 10, op: "<", value: 72}
      - {series: [DTCP-1], at: 10, op: ">", value: 89}
  - id: snr-low
    experiment: snr
    section: Noisy Fading Channel
    text: At 5 dB the classical codecs score below 21, at 0 dB below 2; DTCP stays above 49.
    checks:
      - {series: [JPEG, JPEG2000, BPG], at: 5, op: "<", value: 21}
      - {series: [JPEG, JPEG2000, BPG], at: 0, op: "<", value: 2}
      - {series: [DTCP-1], over: [0, 5], op: ">", value: 49}
  - id: snr-reconstruction-jscc
    experiment: snr
    section: Noisy Fading Channel
    text: JSCC-AE and JSCC-VAE score below 20 at every SNR.
    checks:
      - {series: [JSCC-AE, JSCC-VAE], over: [0, 20], op: "<", value: 20}
  - id: selection-504
    experiment: selection
    section: Selection of JSCC symbols
    text: DTCP-1 keeps a score above 80 sending only its 504 strongest symbols.
    checks:
      - {series: [DTCP-1], at: 504, op: ">", value: 80}
  - id: delay-dtcp5
    experiment: delay
    section: Compensate Perceived E2E Delay
    text: DTCP-5 (always predicting) falls below 61 at a delay of 2 slots.
    checks:
      - {series: [DTCP-5], at: 2, op: "<", value: 61}
  - id: delay-dtcp4-holds
    experiment: delay
    section: Compensate Perceived E2E Delay
    text: DTCP-4 (no prediction) stays above 80 below 10 slots of delay.
    checks:
      - {series: [DTCP-4], over: [0, 9], op: ">", value: 80}
  - id: delay-dtcp1-vs-dtcp4-and-bpg
    experiment: delay
    section: Compensate Perceived E2E Delay
    text: At 16, 18 and 20 slots DTCP-1 beats DTCP-4 by 20.39, 35.78, 26.95 points and BPG by
      21.38, 35.69, 31.59.
    checks:
      - {gap: [DTCP-1, DTCP-4], at: 16, op: ">", value: 0, paper: 20.39}
      - {gap: [DTCP-1, DTCP-4], at: 18, op: ">", value: 0, paper: 35.78}
      - {gap: [DTCP-1, DTCP-4], at: 20, op: ">", value: 0, paper: 26.95}
      - {gap: [DTCP-1, BPG], at: 16, op: ">", value: 0, paper: 21.38}
      - {gap: [DTCP-1, BPG], at: 18, op: ">", value: 0, paper: 35.69}
      - {gap: [DTCP-1, BPG], at: 20, op: ">", value: 0, paper: 31.59}
