# Tables 3 and 4 of the paper on PROX: every row pre-trained on GTA-IM and fine-tuned on PROX from
# its own pre-trained weights (init_from: weights only, fresh optimisers and counters; GTA19 ->
# PROX16 on the 16 joints both share).
#   Table 3 (Motion FID): two_stage, hp_gan (the baselines), csgn (CSGN), md (CSGN + M, as in
#     sweeps/baselines_table2.yaml) and mdpc (CSGN + M + G).
#   Table 4 (non-collision with and without P, C): md (neither), mdp (P), mdc (C), mdpc (P + C).
# Where each protocol takes its pre-trained weights (the same model sizes in both stages, else
# init_from stops with the tensor whose shape differs):
#   cpu:  Table 1's and Table 2's trials (sweeps/ablation_table1.yaml, sweeps/baselines_table2.yaml:
#         every row and seed, 250 batches on the synthetic default benchmark); run those first.
#   tiny, gpu: sweeps/prox_pretrain.yaml under the same protocol.
# Synthetic pair (the CPU protocol; needs the prox_like benchmark and its ERD bundle):
#   sgm-data source=synth preset=prox_like out=data/synth_prox_like
#   sgm-eval task=train_erd data.root=data/synth_prox_like
#   sgm-sweep sweeps/prox_tables.yaml                  # twice, one thread each, on a 2-core machine
# Real data (data/gta_im and data/prox from sgm-data, each with its ERD bundle):
#   sgm-sweep sweeps/prox_pretrain.yaml protocol=gpu data.root=data/gta_im
#   sgm-sweep sweeps/prox_tables.yaml protocol=gpu data.root=data/prox
name: prox_tables
description: Tables 3/4 -- fine-tuning on PROX (synthetic prox_like) from each row's pre-trained weights
base:
  - experiment=cpu_budget
  - data.root=data/synth_prox_like
  - sample_sheet=false
grid:
  ablation: [two_stage, hp_gan, csgn, md, mdp, mdc, mdpc]
  seed: [0, 1, 2]
objective: {metric: test/fid_ave, direction: minimize}
protocol: cpu
protocols:
  cpu:
    description: fine-tuning from Tables 1/2's trials, 80 generator steps (a third of their 250) at the cpu_budget sizes
    train: [max_batches=80, trainer.max_time=null, trainer.val_check_interval=40, trainer.limit_val_batches=2,
            # *_table[12] = ablation_table1 and baselines_table2; init_from needs exactly one match
            "init_from='runs/sweeps/*_table[12]/trials/t*-${ablation.name}-seed${seed}/checkpoints/final.ckpt'"]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000, bootstrap.replicates: 200}
    trial_budget_s: 900
  tiny:
    description: a smoke run of the whole path (minutes on 1 core; numbers mean nothing)
    train: [max_batches=3, trainer.max_time=null, trainer.val_check_interval=3, trainer.limit_val_batches=1,
            quick_eval.windows=0, checkpoint_every=null,  # prox_pretrain's tiny protocol: its own study
            "init_from='runs/sweeps/prox_pretrain-tiny/trials/t*-${ablation.name}-seed${seed}/checkpoints/final.ckpt'"]
    eval: {splits: [test], max_windows: 12, num_samples: 2, reference_windows: 100}
    trial_budget_s: 900
  gpu:
    description: the paper's fine-tuning at its settings (150 epochs, full-size networks, 128 px crops)
    train: [~experiment=cpu_budget, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32,
            "init_from='runs/sweeps/prox_pretrain/trials/t*-${ablation.name}-seed${seed}/checkpoints/final.ckpt'"]
    eval: {splits: [test], max_windows: 1000, num_samples: 5, bootstrap.replicates: 200}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  labels: {csgn: CSGN, md: CSGN + M (M+D), mdpc: CSGN + M + G (M+D+P+C)}
  out: docs/results/synth_prox_tables.md
  notes: docs/results/synth_prox_tables_notes.md
  claims:    # the paper's Table 3 (Motion FID ave) and Table 4 (non-collision ave) on PROX
    - {name: "Table 3: SGM vs Two-Stage GAN", a: mdpc, b: two_stage, metric: fid_ave, paper: [54.6, 276.9]}
    - {name: "Table 3: SGM vs HP-GAN", a: mdpc, b: hp_gan, metric: fid_ave, paper: [54.6, 230.6]}
    - {name: "Table 3: HP-GAN vs Two-Stage GAN", a: hp_gan, b: two_stage, metric: fid_ave, paper: [230.6, 276.9]}
    - {name: "Table 3: CSGN vs HP-GAN", a: csgn, b: hp_gan, metric: fid_ave, paper: [161.6, 230.6]}
    - {name: "Table 3: CSGN + M vs CSGN", a: md, b: csgn, metric: fid_ave, paper: [58.7, 161.6]}
    - {name: "Table 3: CSGN + M + G vs CSGN + M", a: mdpc, b: md, metric: fid_ave, paper: [54.6, 58.7]}
    # Table 4's middle row (0.770) has one of P, C; the text does not say which: no paper numbers here
    - {name: "Table 4: P: projection critic", a: mdp, b: md, metric: nc_ave, paper: null}
    - {name: "Table 4: C: context critic", a: mdc, b: md, metric: nc_ave, paper: null}
    - {name: "Table 4: P + C: both scene critics", a: mdpc, b: md, metric: nc_ave, paper: [0.792, 0.742]}
    - {name: "Table 4: P + C (exact geometry)", a: mdpc, b: md, metric: exact_collision, paper: null}
  scene_aware: [md, mdp, mdc, mdpc]
