# Table 2 of the paper (SGM against HP-GAN and Two-Stage GAN, all conditioned on the same scene
# context) on the synthetic benchmark: five rows x seeds, trained and evaluated like Table 1.
#   sgm-sweep sweeps/baselines_table2.yaml                     # the CPU protocol (2 cores)
#   sgm-sweep sweeps/baselines_table2.yaml protocol=gpu        # the paper's settings
# Rows: two_stage and hp_gan are the baselines (model.arch, sgm/models/baselines.py); the paper's
# "CSGN + M" is Table 1's M+D row (its Table 2 numbers, 32.1 ave, are Table 1's M+D) and
# "CSGN + M + G" (G: the geometry-aware critics, P + C) is the full model M+D+P+C (27.6 ave).
# Two workers on one machine share the study: start the same command twice (OMP_NUM_THREADS=1
# each on a 2-core machine). The protocols are Table 1's (sweeps/ablation_table1.yaml), except that
# protocol=gpu drops the CPU experiment with ~experiment=cpu_budget (experiment=null does not compose).
name: baselines_table2
description: Table 2 comparison (Two-Stage GAN, HP-GAN, CSGN, CSGN+M, CSGN+M+G) on the synthetic benchmark
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - sample_sheet=false
grid:
  ablation: [two_stage, hp_gan, csgn, md, mdpc]
  seed: [0, 1, 2]
objective: {metric: test/fid_ave, direction: minimize}
protocol: cpu
protocols:
  cpu:
    description: every row the same number of generator steps (not the same time) at the cpu_budget sizes
    train: [max_batches=240, trainer.max_time=null, trainer.val_check_interval=80, trainer.limit_val_batches=2]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000}
    trial_budget_s: 1500
  gpu:
    description: the paper's settings (150 epochs, full-size networks, 128 px crops, K = 5, 1000 windows)
    train: [~experiment=cpu_budget, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  labels: {csgn: CSGN, md: CSGN + M (M+D), mdpc: CSGN + M + G (M+D+P+C)}
  out: docs/results/synth_table2.md
  notes: docs/results/synth_table2_notes.md
