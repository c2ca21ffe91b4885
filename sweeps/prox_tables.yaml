# Tables 3 and 4 of the paper on PROX: every row pre-trained on GTA-IM (sweeps/prox_pretrain.yaml,
# run it first) and fine-tuned on PROX from those weights (init_from: weights only, fresh
# optimisers and counters; GTA19 -> PROX16 on the 16 joints both share).
#   Table 3 (Motion FID): csgn (CSGN), m (CSGN + M), mdpc (CSGN + M + G). The Two-Stage and
#     HP-GAN baselines join the grid as ablation options once they exist as configs.
#   Table 4 (non-collision with and without P, C): md (neither), mdp (P), mdc (C), mdpc (P + C).
# Synthetic pair (the CPU protocol; needs the prox_like benchmark and its ERD bundle):
#   sgm-data source=synth preset=prox_like out=data/synth_prox_like
#   sgm-eval task=train_erd data.root=data/synth_prox_like
#   sgm-sweep sweeps/prox_pretrain.yaml && sgm-sweep sweeps/prox_tables.yaml
# Real data (data/gta_im and data/prox from sgm-data, each with its ERD bundle):
#   sgm-sweep sweeps/prox_pretrain.yaml protocol=gpu data.root=data/gta_im
#   sgm-sweep sweeps/prox_tables.yaml protocol=gpu data.root=data/prox
# The protocol of both sweeps must match (the same model sizes), else init_from stops with the
# tensor whose shape differs. The `tiny` protocol is a smoke run of the whole path.
name: prox_tables
description: Tables 3/4 stage 2 -- fine-tuning on PROX (synthetic prox_like) from each row's pre-trained weights
base:
  - experiment=cpu_budget
  - data.root=data/synth_prox_like
  - sample_sheet=false
  - "init_from='runs/sweeps/prox_pretrain/trials/t*-${ablation.name}-seed${seed}/checkpoints/final.ckpt'"
grid:
  ablation: [csgn, m, md, mdp, mdc, mdpc]
  seed: [0]
objective: {metric: test/fid_ave, direction: minimize}
protocol: cpu
protocols:
  cpu:
    description: fine-tuning, a third of the pre-training's generator steps at the cpu_budget sizes
    train: [max_batches=80, trainer.max_time=null, trainer.val_check_interval=40, trainer.limit_val_batches=2]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000}
    trial_budget_s: 900
  tiny:
    description: a smoke run of the whole path (minutes on 1 core; numbers mean nothing)
    train: [max_batches=3, trainer.max_time=null, trainer.val_check_interval=3, trainer.limit_val_batches=1,
            quick_eval.windows=0, checkpoint_every=null]
    eval: {splits: [test], max_windows: 12, num_samples: 2, reference_windows: 100}
    trial_budget_s: 900
  gpu:
    description: the paper's fine-tuning at its settings (150 epochs, full-size networks, 128 px crops)
    train: [experiment=null, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test], max_windows: 1000, num_samples: 5}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  out: docs/results/synth_prox_tables.md
