# @package _global_
# One batch through training and validation; no checkpoints, dummy loggers (Lightning).
trainer:
  fast_dev_run: true
sample_sheet: false
data:
  batch_size: 4
