accelerator: cpu
devices: 1
precision: 32-true         # CPUs: bf16 helps only the ResNet trunk; see model.scene_encoder.trunk_bf16
max_epochs: 150            # the paper's; CPU runs are bounded by max_time instead
max_time: null             # e.g. "00:00:15:00"
max_steps: -1
limit_train_batches: null
limit_val_batches: 8
val_check_interval: null
check_val_every_n_epoch: 1
log_every_n_steps: 10
num_sanity_val_steps: 0
enable_progress_bar: true
deterministic: false
fast_dev_run: false
