# sgm-train: train SGM (paper Sec. 3-4.2). Compose with groups, e.g.
#   sgm-train data.root=data/synth_default ablation=mdp debug=fdr
defaults:
  - hydra: default
  - data: synth
  - model: sgm
  - ablation: mdpc
  - trainer: cpu
  - logger: wandb
  - callbacks: none
  - _self_
  - experiment: null
  - debug: null

seed: 0
name: ${ablation.name}
run_dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
max_batches: null        # stop after this many generator steps (batches); trainer.max_steps counts n_critic+1 per batch
overwrite: false         # true: a run_dir holding another run is emptied of its outputs first (else refused)
ckpt_path: null          # resume from this checkpoint ("last" = <run_dir>/checkpoints/last.ckpt)
init_from: null          # start from this checkpoint's weights only (fresh optimisers, counters): fine-tuning
sample_sheet: true       # after training: samples on test windows -> <run_dir>/samples/final.png
val_samples: 3           # K motions per validation window (diversity and the image log)
checkpoint_every: 200    # also keep checkpoints/batch_000200.ckpt ... every this many batches (null: off)
last_checkpoint_minutes: 5  # also write checkpoints/last.ckpt every this many minutes of training, so a kill
                         # loses at most that (0: after every batch; null: only at epoch ends and on SIGTERM/SIGINT)
quick_eval:              # at every validation: Motion FID, non-collision, diversity on fixed val windows
  windows: 128           # 0: off
  num_samples: 3
  reference_windows: 1000  # training windows of the Motion FID reference
  bundle_path: null      # default <data.root>/erd/erd_bundle.pt (no bundle: no val/fid_ave)
  amp: auto              # ERD features under bf16 where the CPU runs it natively, else float32 (bf16, null: force)
group: null              # wandb group (sweeps set it; default: the run's own, <name>-<wandb id>)
callbacks: {}            # Lightning callbacks from config: callbacks=lr_monitor, +callbacks.<name>._target_=...

hydra:
  run:
    dir: ${run_dir}
  sweep:                 # sgm-train -m ablation=md,mdp: one run dir per job, <dir>/<job number>_<name>
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${name}
  output_subdir: .hydra
