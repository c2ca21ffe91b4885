# sgm-eval: evaluate a checkpoint (task=eval) or train the ERD feature extractors (task=train_erd).
#   sgm-eval task=train_erd data.root=data/synth_default
#   sgm-eval ckpt=runs/mdpc/<time>/checkpoints/final.ckpt data.root=data/synth_default
task: eval
ckpt: null
name: null               # the row's label in the table (default: the checkpoint's ablation)
out: null                # default: <run dir of ckpt>/eval
data:
  root: data/synth_default
  window_step: 5
  crop_px: null
splits: [test, test_view]
num_samples: 5           # K motions per test window
max_windows: 1000        # windows per split (the paper samples 10,000 frames on GTA-IM)
reference_windows: 4000  # real training windows: the Motion FID reference distribution
batch_size: 32
seed: 0
progress: true
collision:
  radii_mm: [30, 45, 60]
  thresholds: [40, 60, 80, 100]
  stride: 1              # keep every stride-th depth pixel in each direction
erd:
  path: null             # default: <data.root>/erd/erd_bundle.pt
  lengths: [16, 32, 64]
  epochs: 10

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false

defaults:
  - _self_
  - override hydra/job_logging: stdout
