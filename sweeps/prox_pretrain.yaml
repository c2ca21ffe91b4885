# Stage 1 of Tables 3 and 4: pre-train every row on GTA-IM, before sweeps/prox_tables.yaml
# fine-tunes each row on PROX.
#   sgm-sweep sweeps/prox_pretrain.yaml data.root=data/gta_im        # the paper's settings (GPU)
#   sgm-sweep sweeps/prox_pretrain.yaml protocol=tiny                # a smoke run of the path
# On the CPU, stage 1 is Tables 1 and 2 (sweeps/ablation_table1.yaml, sweeps/baselines_table2.yaml:
# the same rows and seeds at 250 batches): `sgm-sweep sweeps/prox_tables.yaml` (protocol=cpu)
# fine-tunes their trials, so this sweep has no cpu protocol.
# Trial folders are runs/sweeps/prox_pretrain/trials/t<NNN>-<ablation>-seed<S> (protocol=tiny: its
# own study, runs/sweeps/prox_pretrain-tiny/); the fine-tuning sweep finds its row's checkpoint
# there by ablation and seed.
name: prox_pretrain
description: Tables 3/4 stage 1 -- pre-training on GTA-IM, one run per row and seed
base:
  - experiment=cpu_budget
  - data.root=data/synth_default
  - sample_sheet=false
grid:
  ablation: [two_stage, hp_gan, csgn, md, mdp, mdc, mdpc]
  seed: [0, 1, 2]
objective: {metric: test/fid_ave, direction: minimize}
protocol: gpu
protocols:
  tiny:
    description: a smoke run of the whole path (minutes on 1 core; numbers mean nothing)
    train: [max_batches=6, trainer.max_time=null, trainer.val_check_interval=3, trainer.limit_val_batches=1,
            quick_eval.windows=0, checkpoint_every=null]
    eval: {splits: [test], max_windows: 12, num_samples: 2, reference_windows: 100}
    trial_budget_s: 900
  gpu:
    description: the paper's settings (150 epochs, full-size networks, 128 px crops)
    train: [~experiment=cpu_budget, trainer=gpu, trainer.max_epochs=150, data.crop_size=128, data.batch_size=32]
    eval: {splits: [test, test_view], max_windows: 1000, num_samples: 5}
    trial_budget_s: 86400
report:
  group_by: [ablation]
  out: docs/results/synth_prox_pretrain.md
