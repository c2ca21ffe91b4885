# Table 1 of the paper (ablations M / D / P / C) on the synthetic benchmark: six rows x seeds.
#   sgm-sweep sweeps/ablation_table1.yaml                      # the CPU protocol (about 75 min, 2 workers)
#   sgm-sweep sweeps/ablation_table1.yaml protocol=equal_time  # every row the same training time instead
#   sgm-sweep sweeps/ablation_table1.yaml protocol=cpu_long    # 4 rows until val FID is flat (6-9 h)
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
  cpu_long:
    # The rows the claims hinge on, trained until the validation curve is flat. The rule: a quick
    # validation every 100 batches; stop when 3 in a row (300 batches) have not lowered the best
    # val/fid_ave by more than 0.5 (Lightning's EarlyStopping), at the latest after 1500 batches;
    # evaluate the final checkpoint. Budget on 2 cores, two one-thread workers: about 3.4 s a batch
    # for mdpc, so 12 trials of 800-1500 batches take 6-9 hours (runs as its own study,
    # ablation_table1-cpu_long; Ctrl-C and re-running the command resumes each trial from its last.ckpt).
    description: CSGN, M, M+D and the full model trained until val Motion FID is flat (at most 1500 batches)
    grid: {ablation: [csgn, m, md, mdpc]}
    train: [max_batches=1500, trainer.max_time=null, trainer.val_check_interval=100, trainer.limit_val_batches=2,
            callbacks=early_stopping, callbacks.early_stopping.patience=3, callbacks.early_stopping.min_delta=0.5]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000, bootstrap.replicates: 200}
    trial_budget_s: 6000
  gpu:
    description: the paper's settings (150 epochs, full-size networks, 128 px crops, K = 5, 1000 windows)
    train: [~experiment=cpu_budget, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5, bootstrap.replicates: 200}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  out: docs/results/synth_table1.md
  notes: docs/results/synth_table1_notes.md
  # The paper's claims (Table 1 on GTA-IM): row a against row b, the paper's two numbers (null: not
  # reported). The verdict reads the interval of the paired difference (sgm/sweep/stats.py).
  claims:
    - {name: "M: separate trajectory and pose generators", a: m, b: csgn, metric: fid_ave, paper: [33.1, 118.6]}
    - {name: "M: separate trajectory and pose generators", a: m, b: csgn, metric: nc_ave, paper: [0.891, null]}
    - {name: "D: depth supervision", a: md, b: m, metric: fid_ave, paper: [32.1, 33.1]}
    - {name: "D: depth supervision", a: md, b: m, metric: nc_ave, paper: [0.902, 0.891]}
    - {name: "P: projection critic", a: mdp, b: md, metric: fid_ave, paper: [30.8, 32.1]}
    - {name: "P: projection critic", a: mdp, b: md, metric: nc_ave, paper: [0.923, 0.902]}
    - {name: "C: context critic", a: mdc, b: md, metric: fid_ave, paper: [28.7, 32.1]}
    - {name: "C: context critic", a: mdc, b: md, metric: nc_ave, paper: [0.938, 0.902]}
    - {name: "P+C: both scene critics", a: mdpc, b: md, metric: fid_ave, paper: [27.6, 32.1]}
    - {name: "P+C: both scene critics", a: mdpc, b: md, metric: nc_ave, paper: [0.943, 0.902]}
    - {name: "P+C: both scene critics (exact geometry)", a: mdpc, b: md, metric: exact_collision, paper: null}
    - {name: "full model vs CSGN", a: mdpc, b: csgn, metric: fid_ave, paper: [27.6, 118.6]}
    - {name: "full model vs CSGN", a: mdpc, b: csgn, metric: nc_ave, paper: [0.943, null]}
  # rows whose non-collision and exact collision are set against the scene-agnostic reference rows
  scene_aware: [md, mdp, mdc, mdpc]
