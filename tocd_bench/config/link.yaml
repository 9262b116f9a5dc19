# Primary config of `tocd-bench link` (link-level mode: codec x channel on rendered
# frames, no closed loop). Keys, types and defaults are in tocd_bench/config/schema.py
# (LinkRunConfig); plugin groups come from the plugins' dataclass configs.
defaults:
  - link_schema
  - world: pymunk_town
  - codec: jpeg
  - channel: ofdm
  - agent: expert
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/link-${now:%H-%M-%S-%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/link-${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  # the record holds the resolved config and overrides; Hydra's .hydra/ copy would be
  # written before the job locks its folder (a second run would overwrite the first's)
  output_subdir: null
