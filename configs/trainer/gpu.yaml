defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
precision: bf16-mixed      # not 16-mixed: Lightning does not scale autograd.grad (gradient penalty)
limit_val_batches: 32
