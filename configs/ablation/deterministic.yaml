# Fig. 7's deterministic predictor (the role of Cao et al. 2020): model=deterministic, trained by
# regression from the same inputs (scene crop + initial pose). No critic; no D.
defaults:
  - override /model@_global_.model: deterministic
name: ${ablation_name:}   # the row name follows the flags (sgm/ablation.py)
arch: deterministic
separate: false
depth: false
projection: false
context: false
motion_critic: false
