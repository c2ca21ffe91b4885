# Lightning's ModelCheckpoint on a monitored metric: keeps <run_dir>/checkpoints/best/ with the
# checkpoint of the lowest val/fid_ave so far (beside last.ckpt, final.ckpt and the numbered ones).
best_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints/best
  filename: "batch{step:06d}-fid{val/fid_ave:.2f}"
  auto_insert_metric_name: false
  monitor: val/fid_ave
  mode: min
  save_top_k: 1
