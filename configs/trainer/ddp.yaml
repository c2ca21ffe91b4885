defaults:
  - gpu
  - _self_
devices: 2
strategy: ddp_find_unused_parameters_true   # critics and generators idle in alternate steps
