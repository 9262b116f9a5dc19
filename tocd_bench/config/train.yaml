# Primary config of `tocd-bench train` (fit a plugin's model on a collected dataset).
# Keys, types and defaults are in tocd_bench/config/schema.py (TrainRunConfig); the
# plugin kind trained is train.target (default: the trainable plugin chosen on the
# command line, `train codec=jscc_ae`, else the agent). Outputs go to the job's run
# dir unless train.out=PATH.
defaults:
  - train_schema
  - world: pymunk_town
  - codec: raw
  - channel: ideal
  - agent: tgcp
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/train-${now:%H-%M-%S-%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/train-${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  # the record holds the resolved config and overrides; Hydra's .hydra/ copy would be
  # written before the job locks its folder (a second run would overwrite the first's)
  output_subdir: null
