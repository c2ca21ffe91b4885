# Table 2 row: Two-Stage GAN (Cai et al. 2018) conditioned on the same scene context:
# model=two_stage's spatial + temporal generators, the sequence critic and (model.critic.frame)
# a per-frame pose critic. No M, D, P, C.
defaults:
  - override /model@_global_.model: two_stage
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
arch: two_stage
separate: false
depth: false
projection: false
context: false
motion_critic: true
