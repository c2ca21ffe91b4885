# sgm-train: train SGM (paper Sec. 3-4.2). Compose with groups, e.g.
#   sgm-train data.root=data/synth_default ablation=mdp debug=fdr
defaults:
  - data: synth
  - model: sgm
  - ablation: mdpc
  - trainer: cpu
  - logger: wandb
  - _self_
  - experiment: null
  - debug: null

seed: 0
name: ${ablation.name}
run_dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
max_batches: null        # stop after this many generator steps (batches); trainer.max_steps counts n_critic+1 per batch
ckpt_path: null          # resume from this checkpoint ("last" = <run_dir>/checkpoints/last.ckpt)
sample_sheet: true       # after training: samples on test windows -> <run_dir>/samples/final.png
val_samples: 3           # K motions per validation window (diversity and the image log)
group: null              # wandb group (sweeps set it)

hydra:
  run:
    dir: ${run_dir}
  output_subdir: .hydra
  job:
    chdir: false
