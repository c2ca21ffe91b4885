# Sizes of the networks; alpha and the GP sigmas follow the paper's notation. The recipe options
# (noise, zero_out, pose_param, ema, critic.*, loss.gp_every / context_frames / diversity_*) were
# chosen by the probes of docs/results/probes.md; the paper's plain form is noise=stem
# zero_out=false pose_param=free ema.decay=0 critic.antialias=false critic.pose_rich=false
# loss.gp_every=1 loss.context_frames=null loss.diversity_weight=0.
arch: sgm                  # sgm | hp_gan | two_stage | deterministic (the baselines: model/<arch>.yaml,
                           # chosen by their rows ablation=hp_gan | two_stage | deterministic)
feat_dim: 256
scene_encoder:
  pretrained_path: null    # a local torchvision resnet18 ImageNet state dict (never downloaded)
  decoder_width: 32
  trunk_bf16: false        # the ResNet trunk under bf16 autocast: true, false, or auto (where the CPU
                           # runs bf16 natively, AVX512: 4x faster convs; AVX2 only: 20x slower)
latent_channels: 32
T0: 4                      # latent length; T = T0 * 2^K must equal window_length - 1
K: 4
upsample: linear           # x2 in time: linear (interpolate + conv) | transpose (kernel-4 deconvolution, which
                           # starts with frame-to-frame zigzags the critics did not remove in a CPU budget)
noise: every               # where the GP latent enters the generators: every block (resampled) | stem (paper)
zero_out: true             # zero-initialised output heads: samples start standing still in the initial pose
pose_param: fk             # fk: bone directions, lengths of the initial pose (a departure) | free: joints (paper)
ema:
  decay: 0.99              # > 0: an EMA copy of encoder + generators draws every sample outside training
  warmup: 10               # after n batches the copy moves by d = min(decay, (1 + n) / (warmup + n)): a short
                           # memory at first; it reaches decay at n = (warmup * decay - 1) / (1 - decay), batch
                           # 890 for 0.99, 4,490 for 0.998 (so a higher decay does nothing in a shorter run);
                           # 1: decay from the first batch
  start: 0                 # > 0: the copy restarts from the live weights after this batch and n counts
                           # from there, so it averages nothing from before (e.g. before a schedule ends)
hidden: 128
joint_hidden: 160          # the one-stage (CSGN) generator: about the two-stage parameter budget
alpha: 0.06                # max |velocity| per axis, metres/frame (0.06 m x 30 fps = 1.8 m/s)
sigma_min: 0.5             # GP kernel exp(-|t1-t2| / (2 sigma_c^2)); sigmas log-spaced over channels
sigma_max: 4.0
critic_hidden: 64
critic:
  antialias: true          # blur-pooled temporal downsampling in every critic (no stride-2 aliasing)
  pose_rich: true          # D_pose also reads joint velocities, bone-length changes and the root velocity
  pose_hidden: null         # D_pose width (null: critic_hidden)
  motion_hidden: null       # the csgn row's single motion critic (null: 2 x critic_hidden, D_traj + D_pose)
  proj_depth: false        # beyond the paper: D_proj also reads, at each projected joint, the estimated scene depth
                           # there minus the joint's depth (needs ablation.depth; off in the paper's rows)
  frame: false             # a per-frame pose critic beside the others (the Two-Stage GAN baseline's spatial critic)
  frame_hidden: null       # its width (null: 2 x critic_hidden)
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
  weights: {traj: 1.0, pose: 1.0, proj: 1.0, context: 1.0, motion: 1.0, frame: 1.0}
  gp_every: 4              # lazy penalty: every k-th critic step, weighted by k (StyleGAN2); 1 = every step
  context_frames: 16       # the context critic reads this many evenly spaced frames (random phase); null = all
  diversity_weight: 1.0    # > 0: mode-seeking term, two samples for half the conditions (module.diversity_loss)
  diversity_tau: 0.5       # its clip (metres of mean joint distance between the two samples)
  path_diversity_weight: 0.0  # > 0: the same term on the root trajectories alone (the bodies left to the critics)
scene_terms:               # beyond the paper (issue 20, sgm.training.scene_terms): all off in the paper's rows
  clearance_weight: 0.0    # > 0: hinge on joints closer than `margin` to an obstacle of the condition depth map
  margin: 0.1              # metres
  radius: 0.05             # a joint at height h reads the obstacles that reach h - radius (the bone radius)
  clearance_moves: all     # all: the hinge moves every joint; path: the poses are held (detached), it moves the path
  clearance_body_frames: 0 # with clearance_moves=path: on the first this many generated frames the hinge moves
                           # the body too (a path that starts beside a box cannot step away from it in time)
  path_terms_train: all    # trajectory_generator: clearance (path), pace and reach train that generator's own weights,
                           # not the scene encoder / bird's-eye CNN it shares with the pose generator (a second pass;
                           # a probe: round 9 of docs/results/scene_probes.md, worse bodies and more collisions)
  floor_weight: 0.0        # > 0: the lowest joint of each frame between floor_low and floor_high above the floor
  floor_low: 0.06          # metres (the data's lowest joints: 0.073-0.088 m in 98 % of the synthetic frames)
  floor_high: 0.10
  skate_weight: 0.0        # > 0: hinge on the horizontal speed of ankles in contact with the floor (foot skating)
  skate_height: 0.13       # metres: an ankle lower than this is in contact (the data's ankles stand 0.073-0.088 m high)
  skate_speed: 0.25        # m/s a foot in contact may slide before it costs (sgm-eval's skating threshold)
  pace_weight: 0.0         # > 0: 1-D Wasserstein distance between generated and real mean root speeds along the floor
  reach_weight: 0.0        # > 0: the same between generated and real net displacements along the floor
  jitter_weight: 0.0       # > 0: per joint and frame, the same between generated and real acceleration magnitudes
  negatives: 0.0           # share of the scene critics' (proj, context) fakes replaced by real motions of the
                           # same windows turned by a yaw >= negatives_min_yaw about the start root
  negatives_min_yaw: 90.0  # degrees
  judge_weight: 0.0        # > 0: a scene judge (a projection critic of its own) trained only on real motions against
                           # their turned copies (logistic loss, never a generated one); the generator takes
                           # judge_weight * softplus(-judge(fake)) (sgm.training.module.SGMModule.judge_objective)
  ground_frame: false      # true: trajectory velocities along the floor's axes, the vertical one x vertical_scale
  vertical_scale: 0.1
  ground_heading: false    # true (with ground_frame): the horizontal axes face the way the initial pose does, forward
                           # and left of it, and the bird's-eye patch turns with them (sgm.metrics.heading: in the
                           # camera's axes the paths ignored the heading, 24-36 % starting forwards against 92 %)
  bev_input: false         # true: the obstacle field around the start root, through a small CNN, joins the scene feature
  bev_patch: {size: 32, span: 2.4, height: 0.3}  # cells, half side (m), the height (m) of the field it reads
  bev: {cell: 0.1, size: 96, dz: 0.05, levels: 37, floor_tol: 0.05, ceiling: 1.9, thickness: 0.4,
        signed: false}  # sgm.data.ground; signed: negative inside obstacles (a hinge then pushes deep joints out)
weight_schedules:          # beyond the paper: [[batch, factor], ...] scales a weight by a factor piecewise linear in the
                           # batches seen (sgm.training.schedules), e.g. clearance: [[800, 1.0], [1000, 3.0]]; null: fixed
  diversity: null          # loss.diversity_weight
  path_diversity: null     # loss.path_diversity_weight
  frame: null              # loss.weights.frame: the per-frame pose critic's (with critic.frame=true)
  clearance: null          # scene_terms.clearance_weight, and so on
  floor: null
  skate: null
  pace: null
  reach: null
  jitter: null
  clearance_body: null     # scene_terms.clearance_body_frames (the factor rounded to whole frames)
  lr: null                 # optim.lr: the generators' and encoder's learning rate, set before each step
  lr_critic: null          # optim.lr_critic (optim.lr where that is null): the critics'
optim:
  lr: 2.0e-4               # generators + encoder
  lr_critic: null          # critics (null: lr)
  betas: [0.5, 0.999]
  n_critic: 2
  critic_warmup: 0         # batches at the start in which only the critics train (with D the encoder's berHu too):
                           # beyond the paper, for the scene critics to learn scene_terms.negatives before judging
