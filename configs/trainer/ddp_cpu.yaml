# Two CPU processes with gloo: the multi-process path, testable without a GPU.
defaults:
  - cpu
  - _self_
devices: 2
strategy: ddp_find_unused_parameters_true
precision: 32-true
