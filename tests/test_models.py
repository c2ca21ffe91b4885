"""Shapes and invariants of the neural building blocks (small sizes, CPU)."""

import numpy as np
import pytest
import torch
from torch import nn

from sgm.training.losses import gradient_penalty
from sgm.models import (
    ContextCritic,
    GraphConv,
    GraphDownsample,
    GraphUpsample,
    JointGenerator,
    PoseCritic,
    PoseGenerator,
    ProjectionCritic,
    ResNet18,
    SceneEncoder,
    TrajectoryCritic,
    TrajectoryGenerator,
    graph_hierarchy,
    load_pretrained,
    make_condition,
    traj_to_velocities,
)
from sgm.skeleton import GTA19, PROX16

B, T, S, F_DIM = 2, 64, 64, 32
SMALL = dict(latent_channels=8, T0=4, K=4, hidden=32)


def nparams(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


# ---- ResNet-18 ------------------------------------------------------------------------------
def _bn(name, c):
    return [(f"{name}.weight", (c,)), (f"{name}.bias", (c,)), (f"{name}.running_mean", (c,)),
            (f"{name}.running_var", (c,)), (f"{name}.num_batches_tracked", ())]


def torchvision_resnet18_keys():
    """torchvision.models.resnet18().state_dict() names and shapes, written out by hand."""
    keys = [("conv1.weight", (64, 3, 7, 7))] + _bn("bn1", 64)
    for li, cin, cout, stride in [(1, 64, 64, 1), (2, 64, 128, 2), (3, 128, 256, 2), (4, 256, 512, 2)]:
        for b in range(2):
            p, ci = f"layer{li}.{b}.", cin if b == 0 else cout
            keys += [(p + "conv1.weight", (cout, ci, 3, 3))] + _bn(p + "bn1", cout)
            keys += [(p + "conv2.weight", (cout, cout, 3, 3))] + _bn(p + "bn2", cout)
            if b == 0 and (stride != 1 or cin != cout):
                keys += [(p + "downsample.0.weight", (cout, cin, 1, 1))] + _bn(p + "downsample.1", cout)
    return keys + [("fc.weight", (1000, 512)), ("fc.bias", (1000,))]


def test_resnet18_state_dict_matches_torchvision_layout():
    got = [(k, tuple(v.shape)) for k, v in ResNet18().state_dict().items()]
    assert got == torchvision_resnet18_keys()
    assert len(got) == 122 and ("layer2.0.downsample.0.weight", (128, 64, 1, 1)) in got
    assert nparams(ResNet18()) == 11689512  # torchvision's resnet18 parameter count


def test_resnet18_features_and_load_pretrained(tmp_path):
    src = ResNet18()
    with torch.no_grad():
        src.layer3[1].conv2.weight.normal_()
        src.bn1.running_mean.fill_(0.25)
    path = tmp_path / "resnet18.pth"
    torch.save(src.state_dict(), path)
    dst = load_pretrained(ResNet18(), path)
    assert torch.equal(dst.layer3[1].conv2.weight, src.layer3[1].conv2.weight)
    assert torch.equal(dst.bn1.running_mean, src.bn1.running_mean)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_pretrained(ResNet18(), tmp_path / "missing.pth")
    bad = src.state_dict()
    bad.pop("fc.bias")
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(RuntimeError):
        load_pretrained(ResNet18(), tmp_path / "bad.pth")
    maps = dst.eval().features(torch.rand(1, 3, S, S), return_all=True)
    assert maps["layer4"].shape == (1, 512, 2, 2) and maps["stem"].shape == (1, 64, 32, 32)
    # the scene encoder loads the same file strictly into its trunk
    enc = SceneEncoder(feat_dim=F_DIM, depth_head=False, pretrained_path=str(path))
    assert torch.equal(enc.trunk.layer3[1].conv2.weight, src.layer3[1].conv2.weight)


def test_scene_encoder_shapes_channels_last():
    enc = SceneEncoder(feat_dim=F_DIM).to(memory_format=torch.channels_last)
    rgb = torch.rand(B, 3, S, S).to(memory_format=torch.channels_last)
    out = enc(rgb)
    assert out.feature.shape == (B, F_DIM)
    assert out.depth.shape == (B, 1, S, S) and bool((out.depth > 0).all())
    out.depth.mean().backward()
    assert enc.trunk.conv1.weight.grad is not None
    assert SceneEncoder(feat_dim=F_DIM, depth_head=False)(torch.rand(1, 3, 48, 48)).depth is None


@pytest.mark.parametrize("fast", [True, False])
def test_auto_trunk_bf16_follows_the_cpus_native_bf16(monkeypatch, fast):
    """cpu_budget's trunk_bf16=auto: bf16 convolutions only where oneDNN runs them natively (on an
    AVX2-only CPU they are 20x slower than float32), always on a GPU."""
    from sgm.config import compose
    from sgm.metrics import erd
    from sgm.models.build import build_encoder

    monkeypatch.setattr(erd.torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: fast)
    m = compose("train", ["experiment=cpu_budget"]).model
    enc = build_encoder(m, depth=False)
    assert enc.trunk_bf16 == "auto" and enc.trunk_in_bf16("cpu") is fast and enc.trunk_in_bf16("cuda") is True
    assert SceneEncoder(feat_dim=F_DIM, trunk_bf16=True).trunk_in_bf16("cpu") is True
    assert SceneEncoder(feat_dim=F_DIM).trunk_in_bf16("cuda") is False
    seen = []
    enc.trunk.features = lambda x, return_all: seen.append(torch.is_autocast_enabled("cpu")) or {
        "layer4": torch.zeros(len(x), 512, 2, 2)}
    enc(torch.rand(2, 3, 32, 32), depth=False)
    assert seen == [fast]
    with pytest.raises(ValueError, match="trunk_bf16 must be true, false or auto"):
        SceneEncoder(feat_dim=F_DIM, trunk_bf16="yes")


# ---- graph ----------------------------------------------------------------------------------
@pytest.mark.parametrize("js, sizes", [(GTA19, (19, 10, 5, 1)), (PROX16, (16, 10, 5, 1))])
def test_graph_hierarchy(js, sizes):
    h = graph_hierarchy(js)
    assert h.sizes == sizes
    for lv, S_ in zip(h.levels, h.assign):
        assert np.array_equal(S_.sum(1), np.ones(lv.num_nodes))  # each node in exactly one parent
        assert (S_.sum(0) >= 1).all()
    for lv in h.levels:
        assert (lv.adjacency == lv.adjacency.T).all() and not lv.adjacency.diagonal().any()
    limbs = h.levels[2]
    trunk = limbs.names.index("trunk")
    assert limbs.adjacency[trunk].sum() == 4 and limbs.adjacency.sum() == 8  # a star
    assert h.levels[1].names[h.assign[0][js.root].argmax()] == "torso"


def test_graph_ops_shapes():
    h = graph_hierarchy(GTA19)
    x = torch.randn(B, 16, 8, 19)
    y = GraphConv(16, 24, h.levels[0].adjacency)(x)
    assert y.shape == (B, 24, 8, 19)
    d = GraphDownsample(h.assign[0])(y)
    assert d.shape == (B, 24, 8, 10)
    u = GraphUpsample(24, h.assign[0])(d)
    assert u.shape == (B, 24, 8, 19)
    # mean pooling at init: a constant signal stays constant
    assert torch.allclose(GraphDownsample(h.assign[0])(torch.ones(1, 1, 1, 19)), torch.ones(1, 1, 1, 10))


# ---- generators -----------------------------------------------------------------------------
def _cond(J=19):
    return make_condition(torch.randn(B, F_DIM), torch.randn(B, J, 3) * 0.3)


def test_trajectory_generator():
    g = TrajectoryGenerator(F_DIM + 57, alpha=0.05, **SMALL)
    out = g(_cond(), num_samples=3, generator=torch.Generator().manual_seed(0))
    assert out.velocities.shape == (3 * B, T, 3) and out.traj.shape == (3 * B, T, 3)
    assert out.latent.shape == (3 * B, 8, 4)
    assert float(out.velocities.detach().abs().max()) <= 0.05
    assert torch.allclose(out.traj, out.velocities.cumsum(1))
    assert torch.allclose(traj_to_velocities(out.traj), out.velocities, atol=1e-6)
    again = g(_cond(), latent=out.latent[:B])
    assert again.traj.shape == (B, T, 3)
    c = _cond()
    a = g(c, generator=torch.Generator().manual_seed(5)).traj
    assert torch.equal(a, g(c, generator=torch.Generator().manual_seed(5)).traj)
    with pytest.raises(ValueError, match="T0"):
        TrajectoryGenerator(F_DIM + 57, T=65, **SMALL)
    with pytest.raises(ValueError):
        g(c, latent=torch.randn(B, 8, 5))


@pytest.mark.parametrize("js", [GTA19, PROX16])
def test_pose_generator_root_zero_and_traj_conditioning(js):
    J = js.num_joints
    g = PoseGenerator(F_DIM + 3 * J, js, **SMALL)
    cond, init = _cond(J), torch.randn(B, J, 3) * 0.3
    init = init - init[:, js.root : js.root + 1]
    traj = torch.randn(B, T, 3).cumsum(1) * 0.05
    z = g.sample_latent(2 * B, torch.Generator().manual_seed(0))
    out = g(cond, traj, init, num_samples=2, latent=z)
    assert out.poses.shape == (2 * B, T, J, 3)
    assert bool((out.poses[:, :, js.root] == 0).all())
    other = g(cond, traj.flip(1) + 1.0, init, num_samples=2, latent=z)
    assert not torch.allclose(out.poses, other.poses)
    with pytest.raises(ValueError, match="init_pose"):
        g(cond, traj)
    with pytest.raises(ValueError):
        PoseGenerator(F_DIM + 3 * J, js, latent_channels=8, T0=4, K=3, hidden=32, T=64)


def test_joint_generator():
    g = JointGenerator(F_DIM + 57, GTA19, alpha=0.1, **SMALL)
    out = g(_cond(), torch.zeros(B, 19, 3))
    assert out.poses.shape == (B, T, 19, 3) and out.traj.shape == (B, T, 3)
    assert bool((out.poses[:, :, GTA19.root] == 0).all())
    assert float(out.velocities.detach().abs().max()) <= 0.1


def test_default_parameter_budgets():
    cd = 256 + 3 * 19
    nt, npose, nj = (nparams(TrajectoryGenerator(cd)), nparams(PoseGenerator(cd, GTA19)),
                     nparams(JointGenerator(cd, GTA19)))
    print(f"params: traj {nt}, pose {npose}, traj+pose {nt + npose}, joint {nj}")
    assert 0.85 < nj / (nt + npose) < 1.15


# ---- critics --------------------------------------------------------------------------------
def _scene_inputs():
    K = torch.tensor([[50.0, 0, S / 2], [0, 50.0, S / 2], [0, 0, 1]]).expand(B, 3, 3).clone()
    start = torch.tensor([[0.1, 0.4, 4.0], [-0.2, 0.3, 3.0]])
    traj = (torch.randn(B, T, 3) * 0.03).cumsum(1)
    poses = torch.randn(B, T, 19, 3) * 0.3
    poses[:, :, GTA19.root] = 0
    return K, start, traj, poses


def _no_batchnorm(m):
    return not any(isinstance(x, nn.modules.batchnorm._BatchNorm) for x in m.modules())


def test_critics_shapes_gradients_and_detached_scene():
    K, start, traj, poses = _scene_inputs()
    init = poses[:, 0]
    scene = torch.randn(B, F_DIM, requires_grad=True)
    depth = 2.0 + torch.rand(B, 1, S, S) * 3
    critics = {
        "traj": (TrajectoryCritic(F_DIM, hidden=32, init_pose_joints=19),
                 lambda c, x: c(traj_to_velocities(x[0]), scene, init), (traj,)),
        "pose": (PoseCritic(GTA19, F_DIM, hidden=32), lambda c, x: c(x[0], init, scene), (poses,)),
        "proj": (ProjectionCritic(GTA19, F_DIM, image_size=S, hidden=32),
                 lambda c, x: c(x[0], x[1], start, K, scene, init), (poses, traj)),
        "context": (ContextCritic(F_DIM, image_size=S, hidden=32),
                    lambda c, x: c(x[0], start, K, depth, scene), (traj,)),
    }
    for name, (critic, call, inputs) in critics.items():
        assert _no_batchnorm(critic), name
        xs = [x.clone().requires_grad_(True) for x in inputs]
        out = call(critic, xs)
        assert out.shape == (B,), name
        grads = torch.autograd.grad(out.sum(), xs)
        assert all(g.abs().sum() > 0 for g in grads), name
        assert scene.grad is None
        fake = [x + 0.05 * torch.randn_like(x) for x in inputs]
        gp = gradient_penalty(lambda *x: call(critic, x), tuple(inputs), tuple(fake))
        assert torch.isfinite(gp), name
        gp.backward()
        assert scene.grad is None


def test_projection_critic_safe_behind_camera():
    K, start, traj, poses = _scene_inputs()
    start = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # on and behind the camera plane
    c = ProjectionCritic(GTA19, F_DIM, image_size=S, hidden=32)
    x = traj.clone().requires_grad_(True)
    out = c(poses, x, start, K, torch.randn(B, F_DIM), poses[:, 0])
    (g,) = torch.autograd.grad(out.sum(), x)
    assert torch.isfinite(out).all() and torch.isfinite(g).all()



def test_projection_critic_depth_cue_reads_the_scene_depth_at_each_joint():
    """model.critic.proj_depth: per joint, the map's depth at its pixel minus its own depth
    (clipped), zero with validity 0 outside the map; gradients reach the joints through it."""
    K = torch.tensor([[50.0, 0, S / 2], [0, 50.0, S / 2], [0, 0, 1]])[None]
    depth = torch.full((1, 1, S, S), 5.0)
    depth[..., :, : S // 2] = 3.0  # a wall nearer on the image's left half
    c = ProjectionCritic(GTA19, F_DIM, image_size=S, hidden=16, depth_cue=True, depth_clip=2.0)
    pts = torch.stack([_root_at(10.0, 16.0, 4.0, K[0]),   # left: 1 m behind the wall
                       _root_at(50.0, 16.0, 4.0, K[0]),   # right: 1 m in front of the far surface
                       _root_at(10.0, 16.0, 9.0, K[0]),   # left, far behind: clipped
                       _root_at(-40.0, 16.0, 4.0, K[0])])[None, None]  # outside the map
    rel = c.relative_depth(pts, K, depth)[0, 0]
    assert torch.allclose(rel[:, 0], torch.tensor([-1.0, 1.0, -2.0, 0.0]), atol=1e-5)
    assert torch.equal(rel[:, 1], torch.tensor([1.0, 1.0, 1.0, 0.0]))
    Kb, start, traj, poses = _scene_inputs()
    d = 2.0 + torch.rand(B, 1, S, S) * 3
    x = poses.clone().requires_grad_(True)
    out = c(x, traj, start, Kb, torch.randn(B, F_DIM), poses[:, 0], depth=d)
    (g,) = torch.autograd.grad(out.sum(), x)
    assert out.shape == (B,) and torch.isfinite(g).all() and g.abs().sum() > 0
    with pytest.raises(ValueError, match="proj_depth=true needs the estimated depth map"):
        c(poses, traj, start, Kb, torch.randn(B, F_DIM), poses[:, 0])


def _root_at(u, v, z, K):
    return torch.tensor([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def test_context_crop_follows_projected_root():
    K = torch.tensor([[50.0, 0, S / 2], [0, 50.0, S / 2], [0, 0, 1]])
    depth = torch.full((1, 1, S, S), 5.0)
    depth[..., 14:26, 44:56] = 2.0  # a near object around pixel (u, v) = (50, 20)
    crit = ContextCritic(F_DIM, image_size=S, crop_size=8, ref_depth=1.0, hidden=16)
    start = _root_at(50.0, 20.0, 4.0, K)[None]  # frame 1 (traj 0) projects on the patch
    traj = torch.zeros(1, 3, 3)
    traj[0, 1] = _root_at(20.0, 40.0, 4.0, K) - start[0]  # frame 2 elsewhere
    traj[0, 2] = _root_at(50.0, 20.0, 4.0, K) - start[0]  # back on the patch
    crops = crit.crops(traj, start, K[None], depth)
    assert crops.shape == (1, 3, 2, 8, 8)
    assert torch.allclose(crops[0, 0, 0], torch.full((8, 8), 2.0 - 4.0), atol=1e-5)
    assert torch.allclose(crops[0, 1, 0], torch.full((8, 8), 5.0 - 4.0), atol=1e-5)
    assert torch.allclose(crops[0, 2, 0], crops[0, 0, 0])
    assert bool((crops[0, :, 1] == 1).all())


@pytest.mark.parametrize("z", [1.0, 2.0, 0.5])
def test_context_crop_scale_convention(z):
    # depth(u) = u on pixel centres: bilinear sampling is exact, so the crop reads off u.
    K = torch.tensor([[50.0, 0, S / 2], [0, 50.0, S / 2], [0, 0, 1]])
    u = torch.arange(S, dtype=torch.float32) + 0.5
    depth = u.view(1, 1, 1, S).expand(1, 1, S, S).contiguous()
    c = 8
    crit = ContextCritic(F_DIM, image_size=S, crop_size=c, ref_depth=1.0, hidden=16)
    start = _root_at(30.0, 30.0, z, K)[None]
    crops = crit.crops(torch.zeros(1, 1, 3), start, K[None], depth)
    row = crops[0, 0, 0, 0] + z  # absolute sampled depth = u
    side = c * 1.0 / z  # pixels: crop_size at ref_depth, shrinking as 1/d
    lin = (2 * torch.arange(c) + 1.0) / c - 1.0
    assert torch.allclose(row, 30.0 + side / 2 * lin, atol=1e-4)
    phys = ContextCritic(F_DIM, image_size=S, crop_size=c, window_m=0.32, hidden=16)
    row_m = phys.crops(torch.zeros(1, 1, 3), start, K[None], depth)[0, 0, 0, 0] + z
    assert torch.allclose(row_m, 30.0 + (50.0 * 0.32 / z) / 2 * lin, atol=1e-4)


@pytest.mark.parametrize("mode", ["transpose", "linear"])
def test_temporal_up_doubles_time_only(mode):
    from sgm.models.generators import TemporalUp

    x1 = torch.randn(2, 5, 8)
    assert TemporalUp(5, 7, mode, dims=1)(x1).shape == (2, 7, 16)
    x2 = torch.randn(2, 5, 8, 3)
    up = TemporalUp(5, 7, mode, dims=2)
    y = up(x2)
    assert y.shape == (2, 7, 16, 3)
    # nodes stay independent: changing node 0 leaves nodes 1 and 2 untouched
    x3 = x2.clone()
    x3[..., 0] += 1.0
    assert torch.equal(up(x3)[..., 1:], y[..., 1:])


def test_linear_upsampling_keeps_a_constant_signal_constant():
    # the transposed convolution's stride pattern makes a constant input alternate between
    # even and odd frames; interpolation + convolution cannot (away from the padded ends)
    from sgm.models.generators import TemporalUp

    torch.manual_seed(0)
    x = torch.ones(1, 4, 16)
    lin = TemporalUp(4, 4, "linear")(x)[0, :, 2:-2]
    tr = TemporalUp(4, 4, "transpose")(x)[0, :, 2:-2]
    assert torch.allclose(lin, lin[:, :1].expand_as(lin), atol=1e-6)
    assert (tr[:, 0::2] - tr[:, 1::2]).abs().max() > 1e-3


def test_temporal_up_rejects_unknown_modes():
    from sgm.models.generators import TemporalUp

    with pytest.raises(ValueError, match="upsample must be"):
        TemporalUp(4, 4, "cubic")
