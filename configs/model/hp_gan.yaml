# HP-GAN (Barsoum et al. 2018), the Table 2 baseline: a sequence-to-sequence recurrent generator
# (sgm.models.baselines.HPGANGenerator) with the SGM defaults for everything it shares (scene
# encoder, critics, losses, optimiser, EMA, recipe). Its row is ablation=hp_gan, which selects
# this model and one critic over the whole sequence. Widths left null follow the SGM sizes, so
# that experiment configs (cpu_budget) shrink this model with the others.
defaults:
  - sgm
  - _self_
arch: hp_gan
hp_gan:
  hidden: null             # GRU width of encoder and decoder (null: 2 x joint_hidden)
  layers: 2                # stacked decoder GRU cells
  embed: null              # condition embedding (null: hidden of the SGM generators)
  latent_dim: null         # z ~ N(0, I), one vector per sample (null: latent_channels)
