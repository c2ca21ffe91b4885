kind: wandb
offline: true             # no network: `wandb sync <run_dir>/wandb/offline-run-*` later
project: sgm
job_type: train           # the sweep driver sets sweep-trial
tags: []                  # added to the automatic ones: the ablation, the data root's name, the sweep group
