# Lightning's LearningRateMonitor: the optimisers' learning rates as lr-Adam ... (needs a logger:
# logger=wandb, the default, or logger=csv).
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
