# Primary config of `tocd-bench collect` (expert dataset for behaviour cloning). Keys,
# types and defaults are in tocd_bench/config/schema.py (CollectRunConfig); plugin
# groups come from the plugins' dataclass configs. The dataset goes to the job's run
# dir unless collect.out=PATH.
defaults:
  - collect_schema
  - world: pymunk_town
  - codec: raw
  - channel: ideal
  - agent: expert
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/collect-${now:%H-%M-%S-%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/collect-${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  # the record holds the resolved config and overrides; Hydra's .hydra/ copy would be
  # written before the job locks its folder (a second run would overwrite the first's)
  output_subdir: null
