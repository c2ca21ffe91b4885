"""The recipe options of docs/results/probes.md: noise paths, zero-initialised heads, FK poses,
blur-pooled critics, the rich pose / motion critics, EMA, the mode-seeking term, lazy penalty,
context frame subsets, numbered checkpoints and the quick validation metrics."""

import json

import pytest
import torch

from sgm.models import JointGenerator, MotionCritic, PoseCritic, PoseGenerator, TrajectoryCritic, TrajectoryGenerator
from sgm.models.generators import forward_kinematics, latent_at
from sgm.models.graph import STGraphBlock, blur_pool_time
from sgm.training.module import Motion, diversity_loss
from sgm.skeleton import GTA19
from sgm.training.train import make_datamodule, make_module, train
from helpers import compose_cfg

COND, SMALL = 40, dict(latent_channels=8, T0=4, K=4, hidden=16)


def _init_pose(n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(n, GTA19.num_joints, 3, generator=g) * 0.3
    return p - p[:, GTA19.root:GTA19.root + 1]


# ---- generators ---------------------------------------------------------------------------------
def test_latent_at_resamples_and_keeps_endpoints():
    z = torch.randn(3, 4, 4)
    up = latent_at(z, 16)
    assert up.shape == (3, 4, 16)
    assert torch.allclose(up[..., 0], z[..., 0]) and torch.allclose(up[..., -1], z[..., -1])
    assert latent_at(z, 4) is z


@pytest.mark.parametrize("noise", ["stem", "every"])
def test_noise_paths_reach_every_block(noise):
    """With noise='every' a latent change that leaves the stem's input alone still moves the
    output through the later blocks; either way the latent fixes the sample."""
    torch.manual_seed(0)
    g = TrajectoryGenerator(COND, noise=noise, **SMALL)
    cond = torch.randn(2, COND)
    z = g.sample_latent(2)
    a, b = g(cond, latent=z).velocities, g(cond, latent=z.clone()).velocities
    assert torch.equal(a, b)
    first_block_in = g.blocks[0][0].conv.in_channels
    assert first_block_in == 2 * 16 + (8 if noise == "every" else 0)
    # gradient of the output w.r.t. the latent through a block's own input (not only the stem)
    zz = z.clone().requires_grad_(True)
    g.stem.requires_grad_(False)
    g.stem[0].weight.data.zero_()
    g.stem[0].bias.data.zero_()
    out = g(cond, latent=zz).velocities.sum()
    grad = torch.autograd.grad(out, zz, allow_unused=True)[0]
    if noise == "every":
        assert grad is not None and grad.abs().sum() > 0
    else:
        assert grad is None or grad.abs().sum() == 0


def test_pose_generator_every_block_noise_changes_shapes_and_samples():
    g = PoseGenerator(COND, GTA19, noise="every", **SMALL)
    init = _init_pose()
    cond, traj = torch.randn(2, COND), torch.cumsum(torch.randn(2, 64, 3) * 0.01, 1)
    p1 = g(cond, traj, init, generator=torch.Generator().manual_seed(1)).poses
    p2 = g(cond, traj, init, generator=torch.Generator().manual_seed(2)).poses
    assert p1.shape == (2, 64, 19, 3) and not torch.allclose(p1, p2)


def test_zero_init_heads_start_still_in_the_initial_pose():
    init = _init_pose()
    cond = torch.randn(2, COND)
    t = TrajectoryGenerator(COND, zero_out=True, **SMALL)(cond)
    assert torch.count_nonzero(t.velocities) == 0
    traj = torch.cumsum(torch.randn(2, 64, 3) * 0.01, 1)
    p = PoseGenerator(COND, GTA19, zero_out=True, **SMALL)(cond, traj, init).poses
    assert torch.allclose(p, init[:, None].expand_as(p), atol=1e-6)
    j = JointGenerator(COND, GTA19, zero_out=True, **SMALL)(cond, init)
    assert torch.count_nonzero(j.velocities) == 0 and torch.allclose(j.poses, init[:, None].expand_as(j.poses), atol=1e-6)


def test_forward_kinematics_keeps_bone_lengths_and_directions():
    init = _init_pose()
    raw = torch.randn(2, 5, 19, 3)
    out = forward_kinematics(raw, init, GTA19)
    b = torch.as_tensor(GTA19.bones)
    L0 = (init[:, b[:, 1]] - init[:, b[:, 0]]).norm(dim=-1)
    L = (out[:, :, b[:, 1]] - out[:, :, b[:, 0]]).norm(dim=-1)
    assert torch.allclose(L, L0[:, None].expand_as(L), atol=1e-5)
    d_out = out[:, :, b[:, 1]] - out[:, :, b[:, 0]]
    d_raw = raw[:, :, b[:, 1]] - raw[:, :, b[:, 0]]
    cos = torch.nn.functional.cosine_similarity(d_out, d_raw, dim=-1)
    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-5)
    assert torch.count_nonzero(out[:, :, GTA19.root]) == 0
    # the initial pose goes through unchanged
    assert torch.allclose(forward_kinematics(init[:, None], init, GTA19)[:, 0], init, atol=1e-5)


def test_fk_pose_generator_has_constant_bones():
    init = _init_pose()
    g = PoseGenerator(COND, GTA19, pose_param="fk", **SMALL)
    p = g(torch.randn(2, COND), torch.zeros(2, 64, 3), init).poses.detach()
    b = torch.as_tensor(GTA19.bones)
    L = (p[:, :, b[:, 1]] - p[:, :, b[:, 0]]).norm(dim=-1)
    assert float(L.std(dim=1).max()) < 1e-5
    with pytest.raises(ValueError, match="pose_param must be one of"):
        PoseGenerator(COND, GTA19, pose_param="quat", **SMALL)


# ---- critics --------------------------------------------------------------------------------------
def test_blur_pool_removes_alternation_a_strided_read_keeps():
    t = torch.arange(64, dtype=torch.float32)
    alt = (-1.0) ** t  # a frame-to-frame zigzag
    x = alt.view(1, 1, 64)
    assert x[..., ::2].abs().min() == 1  # a stride-2 read sees a constant 1: aliased
    y = blur_pool_time(x)
    assert y.shape == (1, 1, 32)
    assert y[..., 1:].abs().max() < 1e-6  # [1, 2, 1] / 4 kills the Nyquist frequency
    ramp = t.view(1, 1, 64, 1)
    assert torch.allclose(blur_pool_time(ramp)[0, 0, 1:, 0], t[2::2])  # a ramp passes unchanged
    odd = blur_pool_time(torch.randn(2, 3, 33, 4))
    assert odd.shape == (2, 3, 17, 4)


def test_antialiased_critics_keep_output_shapes():
    adj = torch.zeros(3, 3, dtype=torch.bool)
    blk = STGraphBlock(4, 8, adj.numpy(), temporal_stride=2, antialias=True)
    assert blk(torch.randn(2, 4, 64, 3)).shape == (2, 8, 32, 3)
    tc = TrajectoryCritic(8, hidden=16, antialias=True)
    assert tc(torch.randn(3, 64, 3) * 0.01, torch.randn(3, 8)).shape == (3,)


def test_rich_pose_critic_sees_bone_length_changes():
    """Features: a bone stretched by 4 cm shows up as (|b| - |b0|) / bone_scale = 2 there."""
    init = _init_pose(1)
    poses = init[:, None].repeat(1, 64, 1, 1)
    child = int(GTA19.bones[3, 1])
    parent = GTA19.parents[child]
    d = poses[:, 10, child] - poses[:, 10, parent]
    poses[:, 10, child] = poses[:, 10, parent] + d * (1 + 0.04 / d.norm())
    D = PoseCritic(GTA19, 8, hidden=16, rich=True, bone_scale=0.02)
    f = D.features(poses, init, torch.zeros(1, 64, 3))
    assert f.shape == (1, 64, 19, 13)
    assert torch.isclose(f[0, 10, child, 9], torch.tensor(2.0), atol=1e-4)
    assert f[0, 20, :, 9].abs().max() < 1e-5
    assert D(poses, init, torch.randn(1, 8), torch.zeros(1, 64, 3)).shape == (1,)
    with pytest.raises(ValueError, match="root velocities"):
        D(poses, init, torch.randn(1, 8))


def test_motion_critic_reads_the_trajectory():
    init = _init_pose()
    D = MotionCritic(GTA19, 8, hidden=16)
    poses = init[:, None].repeat(1, 64, 1, 1)
    v = torch.full((2, 64, 3), 0.02)
    s1 = D(poses, init, torch.zeros(2, 8), v, torch.cumsum(v, 1))
    s2 = D(poses, init, torch.zeros(2, 8), v, torch.cumsum(v, 1) + 1.0)
    assert s1.shape == (2,) and not torch.allclose(s1, s2)


# ---- the training step ------------------------------------------------------------------------------
def test_diversity_loss_gradient_pushes_the_two_samples_apart():
    torch.manual_seed(0)
    traj = (torch.randn(4, 8, 3) * 0.05).requires_grad_(True)  # rows (2b, 2b + 1) share a condition
    poses = torch.zeros(4, 8, 19, 3)
    loss = diversity_loss(Motion(traj, traj, poses), tau=10.0)
    loss.backward()
    step = traj - 1.0 * traj.grad
    before = (traj[0::2] - traj[1::2]).norm(dim=-1).mean()
    after = (step[0::2] - step[1::2]).norm(dim=-1).mean()
    assert after > before
    d = (traj[0::2] - traj[1::2]).norm(dim=-1).mean(dim=1)
    assert torch.isclose(-loss, d.mean())
    # beyond tau the term is flat: no gradient
    traj.grad = None
    diversity_loss(Motion(traj, traj, poses), tau=1e-4).backward()
    assert traj.grad.abs().max() == 0


def test_diversity_on_the_path_reads_the_root_trajectories_alone():
    torch.manual_seed(0)
    traj = torch.randn(4, 8, 3) * 0.05
    poses = (torch.randn(4, 8, 19, 3) * 0.2).requires_grad_(True)
    d = (traj[0::2] - traj[1::2]).norm(dim=-1).mean(dim=1)
    loss = diversity_loss(Motion(traj, traj, poses), tau=10.0, on="path")
    assert torch.isclose(-loss, d.mean())
    assert not loss.requires_grad  # the bodies get no push
    moved = diversity_loss(Motion(traj, traj, poses), tau=10.0, on="motion")
    assert moved.requires_grad and not torch.isclose(moved, loss)
    with pytest.raises(ValueError, match="on must be motion or path"):
        diversity_loss(Motion(traj, traj, poses), on="body")


def test_ema_update_tracks_the_live_generators(tiny_synth, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "model.ema.decay=0.5")
    m = make_module(cfg, make_datamodule(cfg), None)
    assert set(m.ema) == {"encoder", "traj_gen", "pose_gen"}
    live = m.traj_gen.out.weight
    avg = m.ema["traj_gen"].out.weight
    assert torch.equal(live, avg) and not avg.requires_grad
    old = avg.detach().clone()
    with torch.no_grad():
        live.add_(1.0)
    m.batches_seen = 100  # past the warm-up: d = decay
    m.update_ema()
    assert torch.allclose(avg, 0.5 * old + 0.5 * live.detach())
    names = [n for g in m.configure_optimizers()[0].param_groups for n in g["params"]]
    assert all(p is not q for p in names for q in m.ema.parameters())


@pytest.mark.parametrize("warmup, start, n, step", [
    (10, 0, 0, 0.9), (10, 0, 1790, 0.005), (10, 0, 1000, 1 - 1001 / 1010), (1, 0, 0, 0.005), (1, 0, 1000, 0.005),
    (10, 1200, 1000, 1 - 1001 / 1010),  # before the restart: the rule as without it
    (10, 1200, 1200, 1.0),  # at the restart: the copy is the live weights
    (10, 1200, 1201, 1 - 2 / 11), (2, 1200, 1300, 1 - 101 / 102),  # after it: n counts from the restart
])
def test_ema_warmup_sets_how_far_the_copy_moves(tiny_synth, tmp_path, warmup, start, n, step):
    """After n batches the copy moves by 1 - d toward the live weights, d = min(decay, (1 + n) /
    (warmup + n)): with the default warm-up 10 a decay of 0.995 holds only from batch 1,790 (at
    1,000 the copy moves by 1 - 1001/1010); with warm-up 1 it holds from the first batch. With
    ``ema.start`` the copy is reset at that batch and n counts the batches since."""
    cfg = compose_cfg(tiny_synth, tmp_path, "model.ema.decay=0.995", f"model.ema.warmup={warmup}",
                      f"model.ema.start={start}")
    m = make_module(cfg, make_datamodule(cfg), None)
    live, avg = m.traj_gen.out.weight, m.ema["traj_gen"].out.weight
    with torch.no_grad():
        live.add_(1.0)
    m.batches_seen = n
    m.update_ema()
    assert torch.allclose(avg, (live - 1.0) + step, atol=1e-6)  # the copy started at live - 1


@pytest.mark.parametrize("saved_start, start, ok", [(0, 3, True), (0, 2, True), (0, 1, False), (1, 1, True),
                                                     (0, 0, True)])
def test_resume_refuses_an_ema_restart_the_checkpoint_is_past(tiny_synth, tmp_path, saved_start, start, ok):
    """A copy that restarts after batch s cannot be rebuilt from a checkpoint of a later batch whose
    copy did not restart there: refused in one line, before any work (at batch s itself the copy
    restarts on loading: tests/test_module.py)."""
    from omegaconf import OmegaConf

    from sgm.errors import ConfigError
    from sgm.training.train import check_resume_file

    cfg = compose_cfg(tiny_synth, tmp_path, f"model.ema.start={saved_start}")
    m = make_module(cfg, make_datamodule(cfg), None)
    m.batches_seen = 2
    state = {"state_dict": m.state_dict(), "hyper_parameters": OmegaConf.to_container(OmegaConf.create(dict(m.hparams)))}
    m.on_save_checkpoint(state)
    torch.save(state, tmp_path / "b2.ckpt")
    cfg = compose_cfg(tiny_synth, tmp_path, f"model.ema.start={start}", f"ckpt_path={tmp_path / 'b2.ckpt'}")
    if ok:
        check_resume_file(cfg)
    else:
        with pytest.raises(ConfigError, match=r"model.ema.start=1: ckpt_path=.* is of batch 2 .* of batch 1 or before"):
            check_resume_file(cfg)


def test_recipe_trains_with_every_option_and_keeps_numbered_checkpoints(tiny_synth, tiny_erd, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "max_batches=4", "checkpoint_every=2", "sample_sheet=false",
                      "trainer.val_check_interval=2", "trainer.limit_val_batches=1", "model.noise=every",
                      "model.zero_out=true", "model.pose_param=fk", "model.ema.decay=0.9",
                      "model.critic.antialias=true", "model.critic.pose_rich=true", "model.loss.gp_every=2",
                      "model.loss.context_frames=8", "model.loss.diversity_weight=1.0",
                      "model.optim.lr_critic=1e-3", "quick_eval.windows=6", "quick_eval.reference_windows=20",
                      f"quick_eval.bundle_path={tiny_erd}")
    res = train(cfg)
    ck = tmp_path / "run" / "checkpoints"
    assert res["batches_seen"] == 4
    assert (ck / "batch_000002.ckpt").is_file() and (ck / "batch_000004.ckpt").is_file()
    hist = json.loads((tmp_path / "run" / "result.json").read_text())["val_history"]
    assert [h["batch"] for h in hist] == [2, 4]
    for key in ("fid_ave", "nc_ave", "jitter", "start_jerk", "bone_spread", "traj_std_last", "apd", "gt_nc_ave",
                "gt_start_jerk"):
        assert key in hist[-1]
    assert 0 < hist[-1]["gt_start_jerk"] < 3 * hist[-1]["gt_jitter"]  # the data's first frame walks on
    assert hist[-1]["bone_spread"] < 1e-4  # FK: constant bones
    assert hist[-1]["gt_nc_ave"] == 1.0 and 0.0 <= hist[-1]["nc_ave"] <= 1.0
    from sgm.eval import load_model

    m = load_model(ck / "batch_000002.ckpt")
    assert m.batches_seen == 2 and m.ema is not None


def test_lazy_penalty_runs_every_kth_critic_step(tiny_synth, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "model.loss.gp_every=3", "model.loss.context_frames=8", "ablation=mdpc")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None)
    batch = next(iter(dm.train_dataloader()))
    from sgm.training.module import real_motion

    enc = m.encoder(batch["rgb"])
    ctx = m._context(batch, enc.feature.detach(), enc.depth.detach())
    seen = []
    for _ in range(6):
        logs = {}
        m.critic_objective(batch, ctx, real_motion(batch), logs)
        seen.append("critic/pose/gp" in logs)
    assert seen == [True, False, False, True, False, False]
    idx = m._context_frames()
    assert len(idx) == 8 and int(idx[1] - idx[0]) == m.T // 8
