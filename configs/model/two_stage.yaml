# Two-Stage GAN (Cai et al. 2018), the Table 2 baseline: a temporal generator (GRU) emits one
# latent per frame and a spatial generator (an MLP shared by all frames) maps each to a pose and
# root velocity (sgm.models.baselines.TwoStageGenerator). Trained jointly (not stage after stage)
# against the sequence critic of its row (ablation=two_stage, which selects this model) and a
# per-frame pose critic, the spatial stage's. Widths left null follow the SGM sizes.
defaults:
  - sgm
  - _self_
arch: two_stage
two_stage:
  hidden: null             # temporal GRU width (null: 2 x joint_hidden)
  latent_dim: null         # z ~ N(0, I), one vector per sample (null: latent_channels)
  frame_latent_dim: null   # the per-frame latent the temporal stage emits (null: 2 x latent_dim)
  spatial_hidden: null     # spatial MLP width (null: 2 x hidden)
  spatial_layers: 3
  embed: null              # condition embedding (null: hidden of the SGM generators)
critic:
  frame: true
