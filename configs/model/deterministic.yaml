# The deterministic predictor of the paper's Fig. 7 (the role of Cao et al. 2020): SGM's
# trajectory and pose networks with the latent held at 0 (sgm.models.baselines.
# DeterministicPredictor), trained by regression to the ground-truth future; no critic. Its row is
# ablation=deterministic (which selects this model); every sample of a condition is the same.
defaults:
  - sgm
  - _self_
arch: deterministic
deterministic:
  hidden: null             # width of both networks (null: hidden)
loss:
  regression:
    kind: l1               # l1: mean absolute coordinate error summed over x, y, z | l2: squared distance
    traj_weight: 1.0       # the trajectory relative to the start root
    pose_weight: 1.0       # the root-relative poses
