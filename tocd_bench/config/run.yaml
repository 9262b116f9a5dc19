# Primary config of `tocd-bench run`. Keys, types and defaults are in
# tocd_bench/config/schema.py; plugin groups (world, codec, channel, agent)
# come from the plugins' dataclass configs in Hydra's ConfigStore.
defaults:
  - run_schema
  - world: pymunk_town
  - codec: raw
  - channel: ideal
  - agent: expert
  - eval: default
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  # the record holds the resolved config and overrides; Hydra's .hydra/ copy would be
  # written before the job locks its folder (a second run would overwrite the first's)
  output_subdir: null
