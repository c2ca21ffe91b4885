# @package _global_
# The README's main job: the full model (mdpc) on the default synthetic benchmark on a 2-core
# CPU in about 15 minutes. Networks are narrower than the paper-scale defaults, the crop is
# 64 px, batches of 32 with one critic step per generator step (more windows per second than
# 16 x 2 at the same quality in docs/results/probes.md), and only the ResNet trunk runs in bf16,
# where the CPU runs bf16 natively (auto: on an AVX2-only CPU bf16 convolutions are 20x slower).
defaults:
  - override /ablation: mdpc
model:
  feat_dim: 128
  latent_channels: 16
  hidden: 64
  joint_hidden: 80
  critic_hidden: 32
  scene_encoder:
    trunk_bf16: auto
  optim:
    n_critic: 1
trainer:
  max_time: "00:00:15:00"
  val_check_interval: 100
  check_val_every_n_epoch: null
  limit_val_batches: 4
data:
  root: data/synth_default
  batch_size: 32
  crop_size: 64
