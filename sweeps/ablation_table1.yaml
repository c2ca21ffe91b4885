# Table 1 of the paper (ablations M / D / P / C) on the synthetic benchmark: six rows x seeds.
#   sgm-sweep sweeps/ablation_table1.yaml                      # the CPU protocol (about 75 min, 2 workers)
#   sgm-sweep sweeps/ablation_table1.yaml protocol=equal_time  # every row the same training time instead
#   sgm-sweep sweeps/ablation_table1.yaml protocol=gpu         # the paper's settings
# Two workers on one machine share the study: start the same command twice (OMP_NUM_THREADS=1
# each on a 2-core machine). The report (mean and 95 % interval over seeds and test windows, and
# the paper's claims as paired comparisons) is written when the grid is done.
name: ablation_table1
description: Table 1 ablations (CSGN, M, M+D, M+D+P, M+D+C, M+D+P+C) on the synthetic benchmark
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - sample_sheet=false
grid:
  ablation: [csgn, m, md, mdp, mdc, mdpc]
  seed: [0, 1, 2]
objective: {metric: test/fid_ave, direction: minimize}
protocol: cpu
protocols:
  cpu:
    description: every row the same number of generator steps (not the same time) at the cpu_budget sizes
    train: [max_batches=250, trainer.max_time=null, trainer.val_check_interval=125, trainer.limit_val_batches=2]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000, bootstrap.replicates: 200}
    trial_budget_s: 1500
  equal_time:
    description: every row the same training time (7 minutes on one thread), whatever its cost per batch
    train: [max_batches=null, trainer.max_time="00:00:07:00", trainer.val_check_interval=125,
            trainer.limit_val_batches=2]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000, bootstrap.replicates: 200}
    trial_budget_s: 1500
  gpu:
    description: the paper's settings (150 epochs, full-size networks, 128 px crops, K = 5, 1000 windows)
    train: [experiment=null, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5, bootstrap.replicates: 200}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  out: docs/results/synth_table1.md
  notes: docs/results/synth_table1_notes.md
