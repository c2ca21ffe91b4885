# sgm-eval: evaluate a checkpoint (task=eval) or train the ERD feature extractors (task=train_erd).
#   sgm-eval task=train_erd data.root=data/synth_default
#   sgm-eval ckpt=runs/mdpc/<time>/checkpoints/final.ckpt data.root=data/synth_default
task: eval
ckpt: null
name: null               # the row's label in the table (default: the checkpoint's ablation)
out: null                # default: <run dir of ckpt>/eval
data:
  root: data/synth_default
  window_step: ckpt     # ckpt: the checkpoint's training data.window_step; a number overrides it on purpose
  crop_px: ckpt         # ckpt: the checkpoint's training data.crop_px; null (full image) or pixels override it
splits: [test, test_view]
num_samples: 5           # K motions per test window
max_windows: 1000        # windows per split (the paper samples 10,000 frames on GTA-IM)
reference_windows: 4000  # real training windows: the Motion FID reference distribution
batch_size: 32
seed: 0
progress: true
threads: 1               # torch threads of the main thread (sampling, counts); null: leave as set
feature_thread: true     # ERD features in a second thread, beside sampling (one thread each)
cache_reference: true    # keep the reference's feature sums beside the ERD bundle (keyed by data, bundle, settings)
controls:                # does the model use the scene? its own samples as rows (sgm/metrics/controls.py)
  rows: [turned, other_view]  # turned by a random yaw about the start; same latents, another view's image. []: off
bootstrap:               # confidence intervals over test sequences (sgm/metrics/bootstrap.py)
  replicates: 0          # 0: off; sweeps use 200
  folds: 20              # whole sequences are dealt into this many folds (fewer when fewer sequences); a replicate draws folds with replacement
  level: 0.95
wandb:                   # the evaluation as a wandb run (job_type eval) in the training run's group (sgm-eval only)
  enabled: true          # false: log nothing
  offline: true          # no network: the run is written to <out>/wandb/offline-run-*; wandb sync it later
  project: null          # default: the training run's project (recorded in the checkpoint), else sgm
  group: null            # default: the training run's group (recorded in the checkpoint)
html: false              # also write <out>/html/index.html: a static page with the tables, plots and samples
html_samples: 4          # conditions animated on that page (the model and GT side by side)
collision:
  radii_mm: [30, 45, 60]
  thresholds: [40, 60, 80, 100]
  stride: 1              # keep every stride-th depth pixel in each direction
  workers: 2             # threads counting different point clouds at once (the counts do not depend on it)
quality:                 # what users see (sgm/metrics/motion_quality.py, exact_collision.py)
  contact_height_m: 0.05   # a foot is in contact when its ankle, minus ankle_offset_m, is this close to the floor
  ankle_offset_m: 0.08     # height of the ankle joint above the sole
  skating_speed_m_s: 0.25  # a supporting foot in contact skates above this horizontal speed
  support_tie_m: 0.01      # the supporting foot: the lower ankle, or both when within this of each other
  below_floor_tol_m: 0.02  # a motion is below the floor when a joint is lower than this under it
  bone_radius_m: 0.045     # exact collision (stored geometry only): bone capsule radius
multimodal:              # GT APD of the real futures of similar starts (sgm/metrics/multimodal.py)
  enabled: true
  start_radius_m: 0.5      # start roots within this (world frame, same scene)
  pose_threshold_m: 0.1    # and initial root-relative poses within this mean joint distance
  exclude_overlapping: true  # leave out windows of the same sequence that overlap in time
  same_view: false         # also require the same camera
  max_futures: 64          # larger sets are subsampled (seeded)
references:              # scene-agnostic rows from the real test motions (sgm/metrics/reference_rows.py)
  rows: [straight_walk, random_yaw, standing_still, frozen_limbs]
  fid: true
  non_collision: true
erd:
  path: null             # default: <data.root>/erd/erd_bundle.pt
  amp: auto              # bf16 autocast where the CPU runs it natively (AVX512), else float32; Motion FID within 0.1 %
  lengths: [16, 32, 64]
  epochs: 10
  workers: 2             # threads the extractors train on, taking turns step by step (the weights do not depend on it)

defaults:
  - hydra: default
  - _self_
  - override hydra/job_logging: stdout
