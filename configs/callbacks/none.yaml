# No callbacks beyond the built-in ones (checkpoints, max_batches, the quick evaluation), which
# train() always adds. Other files of this group add Lightning callbacks from config; choose one
# or several: callbacks=lr_monitor, 'callbacks=[lr_monitor,early_stopping]'; or add your own:
#   +callbacks.<name>._target_=<module.Class> +callbacks.<name>.<arg>=<value>
# Each entry is a name -> Hydra _target_ mapping (sgm/training/callbacks.py builds it with
# hydra.utils.instantiate).
