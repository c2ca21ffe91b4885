# Stage 1 of Tables 3 and 4: pre-train every row on GTA-IM (here: its synthetic stand-in), before
# sweeps/prox_tables.yaml fine-tunes each row on PROX (here: the synthetic prox_like benchmark).
#   sgm-sweep sweeps/prox_pretrain.yaml                               # CPU protocol
#   sgm-sweep sweeps/prox_pretrain.yaml protocol=gpu data.root=data/gta_im   # real data
# Trial folders are runs/sweeps/prox_pretrain/trials/t<NNN>-<ablation>-seed<S>; the fine-tuning
# sweep finds its row's checkpoint there by ablation and seed.
name: prox_pretrain
description: Tables 3/4 stage 1 -- pre-training on GTA-IM (synthetic default benchmark), one run per row and seed
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - sample_sheet=false
grid:
  ablation: [csgn, m, md, mdp, mdc, mdpc]
  seed: [0]
objective: {metric: test/fid_ave, direction: minimize}
protocol: cpu
protocols:
  cpu:
    description: every row the same number of generator steps at the cpu_budget sizes
    train: [max_batches=240, trainer.max_time=null, trainer.val_check_interval=80, trainer.limit_val_batches=2]
    eval: {splits: [test], max_windows: 200, num_samples: 3, reference_windows: 2000}
    trial_budget_s: 1500
  tiny:
    description: a smoke run of the whole path (minutes on 1 core; numbers mean nothing)
    train: [max_batches=6, trainer.max_time=null, trainer.val_check_interval=3, trainer.limit_val_batches=1,
            quick_eval.windows=0, checkpoint_every=null]
    eval: {splits: [test], max_windows: 12, num_samples: 2, reference_windows: 100}
    trial_budget_s: 900
  gpu:
    description: the paper's settings (150 epochs, full-size networks, 128 px crops)
    train: [experiment=null, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  out: docs/results/synth_prox_pretrain.md
