# Sizes of the networks; alpha and the GP sigmas follow the paper's notation.
feat_dim: 256
scene_encoder:
  pretrained_path: null    # a local torchvision resnet18 ImageNet state dict (never downloaded)
  decoder_width: 32
  trunk_bf16: false        # run only the ResNet trunk under bf16 autocast (4x faster convs on CPUs)
latent_channels: 32
T0: 4                      # latent length; T = T0 * 2^K must equal window_length - 1
K: 4
upsample: linear           # x2 in time: linear (interpolate + conv) | transpose (kernel-4 deconvolution, which
                           # starts with frame-to-frame zigzags the critics did not remove in a CPU budget)
hidden: 128
joint_hidden: 160          # the one-stage (CSGN) generator: about the two-stage parameter budget
alpha: 0.06                # max |velocity| per axis, metres/frame (0.06 m x 30 fps = 1.8 m/s)
sigma_min: 0.5             # GP kernel exp(-|t1-t2| / (2 sigma_c^2)); sigmas log-spaced over channels
sigma_max: 4.0
critic_hidden: 64
traj_vel_scale: 0.02       # D_traj reads velocities / this (metres/frame; 0.02 m/frame = 0.6 m/s -> 1)
context:
  crop_size: null          # Hc = Wc; null = a quarter of data.crop_size
  ref_depth: 4.0           # the window spans crop_size pixels at this depth (paper: Hc / d_t)
  window_m: null           # or a fixed physical window width in metres
loss:
  gp_weight: 10.0          # lambda
  gp_target: 0.1           # gamma ("gradient regression target")
  gp_scale_by_target: false  # false: lambda * E[(|grad| - gamma)^2] (literal); true: lambda / gamma^2 * (...)
  drift: 0.001             # eps * E[D(real)^2] keeps critic outputs near 0
  berhu_weight: 1.0
  weights: {traj: 1.0, pose: 1.0, proj: 1.0, context: 1.0}
optim:
  lr: 2.0e-4
  betas: [0.5, 0.999]
  n_critic: 2
