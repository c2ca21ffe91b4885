# Table 2 of the paper (SGM against HP-GAN and Two-Stage GAN, all conditioned on the same scene
# context) on the synthetic benchmark, trained and evaluated like Table 1.
#   sgm-sweep sweeps/ablation_table1.yaml                      # first: Table 1 (its CSGN, M+D, M+D+P+C)
#   sgm-sweep sweeps/baselines_table2.yaml                     # then the two baselines x 3 seeds
#   sgm-sweep sweeps/baselines_table2.yaml protocol=gpu        # the paper's settings (Table 1 with protocol=gpu first)
# Rows: two_stage and hp_gan are the baselines (model.arch, sgm/models/baselines.py), trained here;
# CSGN, "CSGN + M" and "CSGN + M + G" are Table 1's trials (report.include: the same protocol and
# evaluation, checked): the paper's "CSGN + M" is Table 1's M+D row (its Table 2 numbers, 32.1 ave,
# are Table 1's M+D) and "CSGN + M + G" (G: the geometry-aware critics, P + C) is the full model
# M+D+P+C (27.6 ave). Two workers on one machine share the study: start the same command twice
# (OMP_NUM_THREADS=1 each on a 2-core machine).
name: baselines_table2
description: Table 2 comparison (Two-Stage GAN, HP-GAN, CSGN, CSGN+M, CSGN+M+G) on the synthetic benchmark
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - sample_sheet=false
grid:
  ablation: [two_stage, hp_gan]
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
    train: [~experiment=cpu_budget, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5, bootstrap.replicates: 200}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  labels: {csgn: CSGN, md: CSGN + M (M+D), mdpc: CSGN + M + G (M+D+P+C)}
  include:   # Table 1's trials of the shared rows (the same protocol and evaluation, checked)
    - {sweep: sweeps/ablation_table1.yaml, rows: [csgn, md, mdpc]}
  claims:    # the paper's Table 2 on GTA-IM (Motion FID ave)
    - {name: "SGM vs Two-Stage GAN", a: mdpc, b: two_stage, metric: fid_ave, paper: [27.6, 193.2]}
    - {name: "SGM vs HP-GAN", a: mdpc, b: hp_gan, metric: fid_ave, paper: [27.6, 174.4]}
    - {name: "HP-GAN vs Two-Stage GAN", a: hp_gan, b: two_stage, metric: fid_ave, paper: [174.4, 193.2]}
    - {name: "CSGN vs HP-GAN", a: csgn, b: hp_gan, metric: fid_ave, paper: [118.6, 174.4]}
    - {name: "CSGN + M vs CSGN", a: md, b: csgn, metric: fid_ave, paper: [32.1, 118.6]}
    - {name: "CSGN + M + G vs CSGN + M", a: mdpc, b: md, metric: fid_ave, paper: [27.6, 32.1]}
  out: docs/results/synth_table2.md
  notes: docs/results/synth_table2_notes.md
