# Tune alpha (speed scale), the GP sigma_c bounds and the context crop size of the full model.
#   sgm-sweep sweeps/hparams.yaml                   # 20 TPE trials, the CPU protocol
#   sgm-sweep sweeps/hparams.yaml storage=postgresql://user@host/db   # on N machines, same command
# Tuning reads the validation split only; test is for reporting. Objective: minimise Motion FID
# ave of the final checkpoint's evaluation on the val split, subject to a non-collision ratio of at
# least 0.8 there (TPE's constraint handling: infeasible trials are never "best"). Pruning: the
# median rule on the quick validation's Motion FID (val/fid_ave) after 60 batches. Then evaluate
# the chosen trial and a run at the defaults once on test, side by side, over >= 3 seeds each
# (one draw per setting ranks seeds, not settings: docs/results/synth_hparams_notes.md):
#   sgm-eval ckpt=runs/sweeps/hparams/trials/<best>/checkpoints/final.ckpt splits=[test] bootstrap.replicates=200
#   python benchmarks/seed_groups_table.py tuned=<run dirs by seed> defaults=<run dirs by seed> --base defaults
# Measured (2026-12-21, 24 trials, 48.6 min on 2 cores): at 150 batches seeds of one setting spread
# by ~20 val Motion FID, more than these parameters move it; the tuned values did not beat the defaults.
name: hparams
description: alpha, sigma_c bounds and context crop size of M+D+P+C
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - ablation=mdpc
  - sample_sheet=false
space:
  model.alpha: {type: float, low: 0.02, high: 0.12, log: true}
  model.sigma_min: {type: float, low: 0.25, high: 1.5, log: true}
  model.sigma_max: {type: float, low: 2.0, high: 8.0, log: true}
  model.context.crop_size: {type: categorical, choices: [8, 16, 32]}
objective:
  metric: val/fid_ave
  direction: minimize
  constraints: [{metric: val/nc_ave, min: 0.8}]
trials: 20
sampler: {name: tpe, seed: 0, n_startup_trials: 6}
pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 60, monitor: val/fid_ave}
report:
  out: docs/results/synth_hparams.md
  notes: docs/results/synth_hparams_notes.md   # the test-split comparison of the chosen trial and the defaults
protocol: cpu
protocols:
  cpu:
    train: [max_batches=150, trainer.max_time=null, trainer.val_check_interval=30, trainer.limit_val_batches=2]
    eval: {splits: [val], max_windows: 200, num_samples: 3, reference_windows: 2000}
    trial_budget_s: 1500
  gpu:
    train: [experiment=null, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [val], max_windows: 1000, num_samples: 5}
    trial_budget_s: 86400
