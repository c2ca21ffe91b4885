# @package _global_
# A few real steps with logging and checkpoints (what fast_dev_run disables).
trainer:
  max_epochs: 1
  limit_train_batches: 4
  limit_val_batches: 2
  log_every_n_steps: 1
data:
  batch_size: 4
