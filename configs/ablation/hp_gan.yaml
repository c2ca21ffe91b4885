# Table 2 row: HP-GAN (Barsoum et al. 2018) conditioned on the same scene context: model=hp_gan's
# recurrent generator and one critic over the whole sequence (as the csgn row's). No M, D, P, C.
defaults:
  - override /model@_global_.model: hp_gan
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
arch: hp_gan
separate: false
depth: false
projection: false
context: false
motion_critic: true
