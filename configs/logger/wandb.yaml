kind: wandb
offline: true             # no network: `wandb sync <run_dir>/wandb/offline-run-*` later
project: sgm
