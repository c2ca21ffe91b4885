# Lightning's EarlyStopping on the quick evaluation's Motion FID (val/fid_ave, logged at every
# validation when the dataset's ERD bundle exists: sgm-eval task=train_erd). patience counts
# validations, i.e. trainer.val_check_interval batches each.
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/fid_ave
  mode: min
  patience: 3
  min_delta: 0.0          # an improvement smaller than this does not count (FID units)
  check_on_train_epoch_end: false
