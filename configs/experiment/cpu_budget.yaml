# @package _global_
# The README's main job: the full model (mdpc) on the default synthetic benchmark, CPU, ~15 min.
defaults:
  - override /ablation: mdpc
trainer:
  max_time: "00:00:15:00"
  val_check_interval: 200
  check_val_every_n_epoch: null
  limit_val_batches: 4
data:
  root: data/synth_default
  batch_size: 32
  crop_size: 64
