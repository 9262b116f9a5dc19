# eval=paper: the paper's protocol, the road sections where TGCP drives a perfect score
# (paper, Experimental Setup), each driven in every weather, `repetitions` times.
# Written by `tocd-bench select-sections` (tocd-bench select-sections eval.workers=2); `selection` records how: the rule,
# the reference plugins and their versions (the agent's includes its checkpoint hash),
# every candidate with its scores. Do not edit by hand: run the command again.
sections:
- {town: test_town05, route: 0, start: 0.0, end: 45.0}
- {town: test_town05, route: 0, start: 45.0, end: 111.5}
- {town: test_town05, route: 0, start: 181.9, end: 244.9}
- {town: test_town05, route: 1, start: 273.2, end: 333.6}
- {town: test_town05, route: 1, start: 333.6, end: 405.5}
- {town: test_town05, route: 2, start: 138.9, end: 195.9}
- {town: test_town05, route: 2, start: 195.9, end: 409.7}
- {town: test_town05, route: 3, start: 266.9, end: 336.4}
weathers: [ClearNoon, CloudySunset, SoftRainDawn, HardRainNight]
repetitions: 3
seed: 0
selection:
  command: tocd-bench select-sections eval.workers=2
  rule: one-junction sections of the test towns' fixed routes (lane middle to lane middle) where the reference agent scores 100 in every weather and repetition; the
    kept sections of the first test towns, in order, that together reach 600 m, 2 junction turns and 1 traffic light
  enough: {length_m: 600.0, turns: 2, lights: 1}
  met: true
  reference:
    world: {name: pymunk_town, version: '1'}
    codec: {name: raw, version: src-33f1f341e25c}
    channel: {name: ideal, version: src-d3cce670491f}
    agent: {name: tgcp, version: 4+51cad3f0fd4f}
  delay: {encode: 0, uplink: 0, agent: 0, downlink: 0, control: 0}
  towns: [test_town05]
  totals: {length_m: 647.1, turns: 7, lights: 8}
  candidates:
  - {town: test_town05, route: 0, start: 0.0, end: 45.0, turn: right, lights: 1, length_m: 45.0, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 0, start: 45.0, end: 111.5, turn: right, lights: 1, length_m: 66.5, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 0, start: 111.5, end: 181.9, turn: left, lights: 1, length_m: 70.4, episodes: 12, min_ds: 69.0, mean_ds: 95.04, kept: false}
  - {town: test_town05, route: 0, start: 181.9, end: 244.9, turn: left, lights: 1, length_m: 63.0, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 0, start: 244.9, end: 347.9, turn: straight, lights: 1, length_m: 103.0, episodes: 12, min_ds: 50.0, mean_ds: 95.83, kept: false}
  - {town: test_town05, route: 0, start: 347.9, end: 531.8, turn: left, lights: 1, length_m: 183.9, episodes: 12, min_ds: 53.37, mean_ds: 92.78, kept: false}
  - {town: test_town05, route: 1, start: 0.0, end: 194.3, turn: right, lights: 1, length_m: 194.3, episodes: 12, min_ds: 44.84, mean_ds: 95.4, kept: false}
  - {town: test_town05, route: 1, start: 194.3, end: 273.2, turn: left, lights: 1, length_m: 78.9, episodes: 12, min_ds: 60.0, mean_ds: 96.67, kept: false}
  - {town: test_town05, route: 1, start: 273.2, end: 333.6, turn: right, lights: 1, length_m: 60.4, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 1, start: 333.6, end: 405.5, turn: straight, lights: 1, length_m: 71.9, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 2, start: 0.0, end: 68.9, turn: left, lights: 1, length_m: 68.9, episodes: 12, min_ds: 45.21, mean_ds: 95.43, kept: false}
  - {town: test_town05, route: 2, start: 68.9, end: 138.9, turn: straight, lights: 1, length_m: 70.0, episodes: 12, min_ds: 59.1, mean_ds: 96.59, kept: false}
  - {town: test_town05, route: 2, start: 138.9, end: 195.9, turn: right, lights: 1, length_m: 57.0, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 2, start: 195.9, end: 409.7, turn: left, lights: 1, length_m: 213.8, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 3, start: 0.0, end: 135.0, turn: left, lights: 1, length_m: 135.0, episodes: 12, min_ds: 50.0, mean_ds: 91.67, kept: false}
  - {town: test_town05, route: 3, start: 135.0, end: 266.9, turn: straight, lights: 1, length_m: 131.9, episodes: 12, min_ds: 98.46, mean_ds: 99.49, kept: false}
  - {town: test_town05, route: 3, start: 266.9, end: 336.4, turn: left, lights: 1, length_m: 69.5, episodes: 12, min_ds: 100.0, mean_ds: 100.0, kept: true}
  - {town: test_town05, route: 3, start: 336.4, end: 402.9, turn: right, lights: 1, length_m: 66.5, episodes: 12, min_ds: 23.99, mean_ds: 87.4, kept: false}
  - {town: test_town05, route: 3, start: 402.9, end: 491.8, turn: left, lights: 1, length_m: 88.9, episodes: 12, min_ds: 50.0, mean_ds: 95.83, kept: false}
