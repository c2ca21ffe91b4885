"""Generators of the SGM generator branch (paper Sec. 3.2) and the one-stage CSGN baseline.

Index convention (our data): a window has L = T + 1 frames; frame 0 is the condition. The
trajectory generator outputs velocities V = (v_0, ..., v_{T-1}) and the root positions of
frames 1..T relative to frame 0 are ``traj = cumsum(V, dim=1)``: traj[:, t] = sum_{i<=t} v_i is
the position of frame t+1, so traj[:, 0] = v_0 (the paper's R_t = sum_{i<t} v_i with R indexed
from frame 0, R_0 = 0 dropped). Inverse: :func:`traj_to_velocities`.

Every generator: ``forward(cond, ..., num_samples=1, latent=None, generator=None)``.
``cond`` (B, cond_dim) is :func:`make_condition` (scene feature ++ flattened initial pose).
With ``num_samples = N`` the condition is repeated with ``repeat_interleave`` so outputs have
N*B rows, sample-major within each condition (row b*N + n; ``.view(B, N, ...)`` regroups).
``latent`` overrides the GP sample (shape (N*B, latent_channels, T0)); ``generator`` seeds it.

Parameter counts at the defaults (cond_dim = 256 + 3*19, GTA19, hidden 128, latent 32,
T0 = 4, K = 4): TrajectoryGenerator 0.84 M, PoseGenerator 1.67 M, JointGenerator (hidden 160)
2.54 M, about the other two together (2.51 M) (checked in tests/test_models.py).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.models.graph import GraphUpsample, STGraphBlock, graph_hierarchy, make_norm
from sgm.models.latent import gp_sigmas, sample_gp_latent
from sgm.skeleton import JointSet


class TrajectorySample(NamedTuple):
    velocities: Tensor  # (N*B, T, 3) camera frame, metres per frame, |v| <= alpha per axis
    traj: Tensor  # (N*B, T, 3) positions of frames 1..T relative to frame 0
    latent: Tensor  # (N*B, C, T0)


class PoseSample(NamedTuple):
    poses: Tensor  # (N*B, T, J, 3) root-relative, root row exactly 0
    latent: Tensor


class JointSample(NamedTuple):
    velocities: Tensor
    traj: Tensor
    poses: Tensor
    latent: Tensor


def make_condition(scene_feature: Tensor, init_pose: Tensor) -> Tensor:
    """cond = [f_scene (B, F), init_pose (B, J, 3) flattened] -> (B, F + 3J)."""
    return torch.cat([scene_feature, init_pose.flatten(1)], dim=1)


def velocities_to_traj(velocities: Tensor) -> Tensor:
    return torch.cumsum(velocities, dim=1)


def traj_to_velocities(traj: Tensor) -> Tensor:
    """Inverse of :func:`velocities_to_traj`: v_0 = traj_0, v_t = traj_t - traj_{t-1}."""
    return torch.diff(traj, dim=1, prepend=torch.zeros_like(traj[:, :1]))


def check_length(T: int | None, T0: int, K: int) -> int:
    """Return T0 * 2**K; raise ValueError when an explicit T differs."""
    if T0 < 1 or K < 0:
        raise ValueError(f"need T0 >= 1 and K >= 0, got T0={T0}, K={K}")
    if T is not None and T != T0 * 2**K:
        raise ValueError(f"sequence length T={T} must equal T0 * 2**K = {T0} * 2**{K} = {T0 * 2**K}")
    return T0 * 2**K


def _repeat(x: Tensor | None, n: int, batch: int, name: str) -> Tensor | None:
    """Repeat a per-condition tensor to N*B rows (accepting one that already has N*B rows)."""
    if x is None or n == 1 and x.shape[0] == batch:
        return x
    if x.shape[0] == batch:
        return x.repeat_interleave(n, dim=0)
    if x.shape[0] == batch * n:
        return x
    raise ValueError(f"{name} has {x.shape[0]} rows; expected {batch} or {batch * n}")


class TemporalUp(nn.Module):
    """x2 along time. ``"transpose"``: a stride-2 transposed convolution (kernel 4), the paper's
    deconvolution. ``"linear"``: linear interpolation then a kernel-3 convolution, which cannot
    produce the alternating-frame (checkerboard) pattern a transposed conv starts with, so samples
    start smooth. Works on (N, C, T) (``dims=1``) or (N, C, T, V) (``dims=2``, time is dim 2)."""

    def __init__(self, cin: int, cout: int, mode: str = "transpose", dims: int = 1):
        super().__init__()
        if mode not in ("transpose", "linear"):
            raise ValueError(f"upsample must be 'transpose' or 'linear', got {mode!r}")
        self.mode, self.dims = mode, dims
        if dims == 1:
            self.conv = (nn.ConvTranspose1d(cin, cout, 4, stride=2, padding=1) if mode == "transpose"
                         else nn.Conv1d(cin, cout, 3, padding=1))
        else:
            self.conv = (nn.ConvTranspose2d(cin, cout, (4, 1), stride=(2, 1), padding=(1, 0)) if mode == "transpose"
                         else nn.Conv2d(cin, cout, (3, 1), padding=(1, 0)))

    def forward(self, x: Tensor) -> Tensor:
        if self.mode == "linear":
            if self.dims == 1:
                x = F.interpolate(x, scale_factor=2, mode="linear", align_corners=False)
            else:
                x = F.interpolate(x, scale_factor=(2, 1), mode="bilinear", align_corners=False)
        return self.conv(x)


class _LatentMixin(nn.Module):
    def _init_latent(self, channels: int, T0: int, sigma_min: float, sigma_max: float) -> None:
        self.latent_channels, self.T0 = channels, T0
        self.register_buffer("sigmas", gp_sigmas(channels, sigma_min, sigma_max))

    def sample_latent(self, batch: int, generator: torch.Generator | None = None) -> Tensor:
        return sample_gp_latent(batch, self.latent_channels, self.T0, self.sigmas.cpu(), generator,
                                device=self.sigmas.device)

    def _latent(self, latent: Tensor | None, rows: int, generator) -> Tensor:
        if latent is None:
            return self.sample_latent(rows, generator)
        want = (rows, self.latent_channels, self.T0)
        if tuple(latent.shape) != want:
            raise ValueError(f"latent must have shape {want}, got {tuple(latent.shape)}")
        return latent


def latent_at(z: Tensor, length: int) -> Tensor:
    """The GP latent (N, C, T0) linearly resampled to ``length`` frames (N, C, length): what the
    blocks read when ``noise="every"`` (the same draw at every resolution, so ``latent=`` still
    fixes a sample)."""
    if z.shape[-1] == length:
        return z
    return F.interpolate(z, size=length, mode="linear", align_corners=True)


def zero_init_(layer: nn.Module) -> nn.Module:
    """Zero weight and bias: an output head that starts at 0 (Fixup-style), so a residual output
    starts at its base (standing still, the rigid initial pose) instead of random offsets."""
    nn.init.zeros_(layer.weight)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)
    return layer


def _topological_bones(joint_set: JointSet) -> list[tuple[int, int]]:
    """(parent, child) pairs ordered so that every parent is placed before its children."""
    order, out = [joint_set.root], []
    for j in order:
        for c, p in enumerate(joint_set.parents):
            if p == j:
                out.append((j, c))
                order.append(c)
    return out


def forward_kinematics(raw: Tensor, init_pose: Tensor, joint_set: JointSet) -> Tensor:
    """Rebuild poses from bone DIRECTIONS of ``raw`` (N, T, J, 3) and bone LENGTHS of ``init_pose``
    (N, J, 3): child = parent + |init bone| * unit(raw_child - raw_parent), from the root (at 0) out.
    Bone lengths are then constant by construction (``pose_param="fk"``, a departure from the paper)."""
    bones = _topological_bones(joint_set)
    p_idx = torch.tensor([b[0] for b in bones], device=raw.device)
    c_idx = torch.tensor([b[1] for b in bones], device=raw.device)
    lengths = (init_pose[:, c_idx] - init_pose[:, p_idx]).norm(dim=-1)[:, None, :, None].to(raw.dtype)
    d = raw[:, :, c_idx] - raw[:, :, p_idx]
    vec = lengths * d / d.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    joints: list[Tensor | None] = [None] * joint_set.num_joints
    joints[joint_set.root] = torch.zeros_like(raw[:, :, 0])
    for k, (p, c) in enumerate(bones):
        joints[c] = joints[p] + vec[:, :, k]
    return torch.stack(joints, dim=2)


def _check_option(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _cond_mlp(cond_dim: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cond_dim, width), nn.LeakyReLU(0.2), nn.Linear(width, width), nn.LeakyReLU(0.2))


class TrajectoryGenerator(_LatentMixin):
    """G_traj: GP latent (B, C, T0) -> K x [TemporalUp x2 length, Conv1d] -> V = alpha tanh(F).

    The condition is embedded once (MLP -> ``hidden``) and concatenated, broadcast over time,
    to the input of the stem and of every block (conditioning at every resolution). With
    ``noise="every"`` the latent, resampled to each block's length, is concatenated there too
    (otherwise it enters the stem only). ``zero_out`` starts the output head at 0 (V = 0).

    ``forward(cond (B, cond_dim), num_samples=1, latent=None, generator=None) -> TrajectorySample``.
    """

    def __init__(
        self,
        cond_dim: int,
        latent_channels: int = 32,
        T0: int = 4,
        K: int = 4,
        hidden: int = 128,
        alpha: float = 0.1,
        sigma_min: float = 0.5,
        sigma_max: float = 4.0,
        T: int | None = None,
        norm: str = "group",
        upsample: str = "transpose",
        noise: str = "stem",
        zero_out: bool = False,
    ):
        super().__init__()
        self.T = check_length(T, T0, K)
        self.alpha, self.K = float(alpha), K
        self.noise = _check_option("noise", noise, ("stem", "every"))
        self._init_latent(latent_channels, T0, sigma_min, sigma_max)
        h = hidden
        zc = latent_channels if noise == "every" else 0
        self.cond_embed = _cond_mlp(cond_dim, h)
        self.stem = nn.Sequential(nn.Conv1d(latent_channels + h, h, 3, padding=1), nn.LeakyReLU(0.2))
        self.blocks = nn.ModuleList(
            nn.Sequential(
                TemporalUp(2 * h + zc, h, upsample, dims=1), make_norm(norm, h), nn.LeakyReLU(0.2),
                nn.Conv1d(h, h, 3, padding=1), make_norm(norm, h), nn.LeakyReLU(0.2),
            )
            for _ in range(K)
        )
        self.out = nn.Conv1d(h, 3, 1)
        if zero_out:
            zero_init_(self.out)

    def forward(self, cond: Tensor, num_samples: int = 1, latent: Tensor | None = None,
                generator: torch.Generator | None = None) -> TrajectorySample:
        B = cond.shape[0]
        c = self.cond_embed(_repeat(cond, num_samples, B, "cond"))  # (N, h)
        z = self._latent(latent, c.shape[0], generator).to(c.dtype)
        x = self.stem(torch.cat([z, c[:, :, None].expand(-1, -1, z.shape[-1])], 1))
        for blk in self.blocks:
            parts = [x, c[:, :, None].expand(-1, -1, x.shape[-1])]
            if self.noise == "every":
                parts.append(latent_at(z, x.shape[-1]))
            x = blk(torch.cat(parts, 1))
        v = self.alpha * torch.tanh(self.out(x)).transpose(1, 2)  # (N, T, 3)
        return TrajectorySample(v, velocities_to_traj(v), z)


class _GraphSequenceGenerator(_LatentMixin):
    """Shared body of the pose and joint generators.

    Latent (B, C, T0) on the coarsest graph (1 node) -> stem STGraphBlock; then K blocks, each a
    TemporalUp (x2 length) of [features, cond embedding, (trajectory features)]
    followed, while finer levels remain, by a GraphUpsample to the next level (1 -> 5 limbs ->
    10 parts -> J joints), and an STGraphBlock. Levels still left after K blocks are upsampled
    at the end. At the joint level the initial pose is injected (1x1 conv, added) and the output
    is a residual on it when ``use_init_pose``.

    Options: ``noise="every"`` concatenates the latent (resampled to each block's length,
    broadcast over nodes) to every block's input, not only the stem's; ``zero_out`` zero-inits
    the pose head (so samples start as the rigid initial pose); ``pose_param="fk"`` keeps only the
    bone directions of the output and takes bone lengths from the initial pose
    (:func:`forward_kinematics`).
    """

    def __init__(self, cond_dim: int, joint_set: JointSet, latent_channels: int, T0: int, K: int,
                 hidden: int, sigma_min: float, sigma_max: float, T: int | None, norm: str,
                 traj_channels: int, use_init_pose: bool, kt: int = 3, upsample: str = "transpose",
                 noise: str = "stem", zero_out: bool = False, pose_param: str = "free"):
        super().__init__()
        self.T = check_length(T, T0, K)
        self.K, self.joint_set, self.use_init_pose = K, joint_set, use_init_pose
        self.noise = _check_option("noise", noise, ("stem", "every"))
        self.pose_param = _check_option("pose_param", pose_param, ("free", "fk"))
        if pose_param == "fk" and not use_init_pose:
            raise ValueError("pose_param='fk' takes bone lengths from the initial pose: needs use_init_pose=True")
        self.root = joint_set.root
        self._init_latent(latent_channels, T0, sigma_min, sigma_max)
        hier = graph_hierarchy(joint_set)
        levels = list(reversed(hier.levels))  # coarse -> fine
        assigns = list(reversed(hier.assign))  # assigns[i]: (N_{finer}, N_{coarser}) for levels i -> i+1
        h, e, tc = hidden, hidden, traj_channels
        zc = latent_channels if noise == "every" else 0
        self.cond_embed = _cond_mlp(cond_dim, e)
        self.traj_embed = nn.ModuleList()
        self.stem = STGraphBlock(latent_channels + e + tc, h, levels[0].adjacency, kt, norm=norm)
        if tc:
            self.traj_embed.append(nn.Conv1d(6, tc, 3, padding=1))
        self.ups = nn.ModuleList()
        self.graph_ups = nn.ModuleList()
        self.convs = nn.ModuleList()
        self.up_after: list[bool] = []
        level = 0
        n_levels = len(levels)
        for k in range(K):
            self.ups.append(TemporalUp(h + e + tc + zc, h, upsample, dims=2))
            if tc:
                self.traj_embed.append(nn.Conv1d(6, tc, 3, padding=1))
            up = level + 1 < n_levels
            if up:
                self.graph_ups.append(GraphUpsample(h, assigns[level]))
                level += 1
            self.up_after.append(up)
            self.convs.append(STGraphBlock(h, h, levels[level].adjacency, kt, norm=norm))
        self.tail = nn.ModuleList()
        while level + 1 < n_levels:
            self.tail.append(nn.ModuleList([GraphUpsample(h, assigns[level]),
                                            STGraphBlock(h, h, levels[level + 1].adjacency, kt, norm=norm)]))
            level += 1
        self.init_embed = nn.Conv2d(3, h, 1) if use_init_pose else None
        self.pose_out = nn.Conv2d(h, 3, 1)
        if zero_out:
            zero_init_(self.pose_out)
        self._traj_channels = tc

    def _traj_features(self, i: int, feats: Tensor | None, length: int) -> list[Tensor]:
        if feats is None:
            return []
        g = F.adaptive_avg_pool1d(feats, length)  # (N, 6, length): window means
        return [self.traj_embed[i](g)]

    def _body(self, cond: Tensor, num_samples: int, latent, generator, traj_feats: Tensor | None,
              init_pose: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        B = cond.shape[0]
        if self.use_init_pose:
            if init_pose is None:
                raise ValueError("init_pose (B, J, 3) is required when use_init_pose=True")
            init_pose = _repeat(init_pose, num_samples, B, "init_pose")
        c = self.cond_embed(_repeat(cond, num_samples, B, "cond"))
        N = c.shape[0]
        z = self._latent(latent, N, generator).to(c.dtype)

        def with_cond(x: Tensor, i: int) -> Tensor:
            parts = [x, c[:, :, None, None].expand(-1, -1, x.shape[2], x.shape[3])]
            parts += [t[:, :, :, None].expand(-1, -1, -1, x.shape[3]) for t in self._traj_features(i, traj_feats, x.shape[2])]
            if i > 0 and self.noise == "every":  # the stem (i = 0) reads z itself
                parts.append(latent_at(z, x.shape[2])[:, :, :, None].expand(-1, -1, -1, x.shape[3]))
            return torch.cat(parts, 1)

        J = self.joint_set.num_joints
        init_added = False

        def add_init(x: Tensor) -> Tensor:
            nonlocal init_added
            if self.init_embed is not None and not init_added and x.shape[3] == J:
                x = x + self.init_embed(init_pose.permute(0, 2, 1)[:, :, None, :].to(x.dtype))
                init_added = True
            return x

        x = self.stem(with_cond(z[:, :, :, None], 0))
        gu = iter(self.graph_ups)
        for k in range(self.K):
            x = self.ups[k](with_cond(x, k + 1))
            if self.up_after[k]:
                x = next(gu)(x)
            x = self.convs[k](add_init(x))
        for up, conv in self.tail:
            x = conv(add_init(up(x)))
        poses = self.pose_out(x).permute(0, 2, 3, 1)  # (N, T, J, 3)
        if self.use_init_pose:
            poses = poses + init_pose[:, None].to(poses.dtype)
        if self.pose_param == "fk":
            return forward_kinematics(poses, init_pose.to(poses.dtype), self.joint_set), x, z
        poses = poses - poses[:, :, self.root : self.root + 1]  # root row exactly 0
        return poses, x, z


class PoseGenerator(_GraphSequenceGenerator):
    """G_pose: p(P | R, S). Conditioned at every temporal resolution on the condition vector
    and on the trajectory: [V / vel_scale, traj / pos_scale] (6 channels) window-averaged to
    that resolution, embedded by a Conv1d and broadcast over the graph nodes.

    ``forward(cond (B, cond_dim), traj (B or N*B, T, 3), init_pose (B, J, 3) | None,
    num_samples=1, latent=None, generator=None) -> PoseSample(poses (N*B, T, J, 3), latent)``.
    ``velocities`` may be passed to skip recomputing them from ``traj``.
    """

    def __init__(self, cond_dim: int, joint_set: JointSet, latent_channels: int = 32, T0: int = 4,
                 K: int = 4, hidden: int = 128, sigma_min: float = 0.5, sigma_max: float = 4.0,
                 T: int | None = None, norm: str = "group", traj_channels: int = 32,
                 vel_scale: float = 0.1, pos_scale: float = 1.0, use_init_pose: bool = True,
                 upsample: str = "transpose", noise: str = "stem", zero_out: bool = False,
                 pose_param: str = "free"):
        super().__init__(cond_dim, joint_set, latent_channels, T0, K, hidden, sigma_min, sigma_max, T,
                         norm, traj_channels, use_init_pose, upsample=upsample, noise=noise,
                         zero_out=zero_out, pose_param=pose_param)
        self.vel_scale, self.pos_scale = float(vel_scale), float(pos_scale)

    def forward(self, cond: Tensor, traj: Tensor, init_pose: Tensor | None = None, num_samples: int = 1,
                latent: Tensor | None = None, generator: torch.Generator | None = None,
                velocities: Tensor | None = None) -> PoseSample:
        B = cond.shape[0]
        if traj.shape[1:] != (self.T, 3):
            raise ValueError(f"traj must have shape (B, {self.T}, 3), got {tuple(traj.shape)}")
        traj = _repeat(traj, num_samples, B, "traj")
        v = traj_to_velocities(traj) if velocities is None else _repeat(velocities, num_samples, B, "velocities")
        feats = torch.cat([v / self.vel_scale, traj / self.pos_scale], dim=2).transpose(1, 2)
        poses, _, z = self._body(cond, num_samples, latent, generator, feats, init_pose)
        return PoseSample(poses, z)


class JointGenerator(_GraphSequenceGenerator):
    """One-stage generator of the CSGN row (no M): one GP latent -> poses and trajectory.

    Same graph body as :class:`PoseGenerator` without trajectory conditioning; the trajectory
    head averages the final joint features over the nodes -> Conv1d -> 3 channels ->
    V = alpha tanh(.) -> traj = cumsum(V). Default hidden 160 gives about the parameter budget
    of TrajectoryGenerator + PoseGenerator at their defaults.

    ``forward(cond, init_pose=None, num_samples=1, latent=None, generator=None) -> JointSample``.
    """

    def __init__(self, cond_dim: int, joint_set: JointSet, latent_channels: int = 32, T0: int = 4,
                 K: int = 4, hidden: int = 160, alpha: float = 0.1, sigma_min: float = 0.5,
                 sigma_max: float = 4.0, T: int | None = None, norm: str = "group", use_init_pose: bool = True,
                 upsample: str = "transpose", noise: str = "stem", zero_out: bool = False,
                 pose_param: str = "free"):
        super().__init__(cond_dim, joint_set, latent_channels, T0, K, hidden, sigma_min, sigma_max, T,
                         norm, 0, use_init_pose, upsample=upsample, noise=noise, zero_out=zero_out,
                         pose_param=pose_param)
        self.alpha = float(alpha)
        self.traj_head = nn.Sequential(nn.Conv1d(hidden, hidden, 3, padding=1), nn.LeakyReLU(0.2),
                                       nn.Conv1d(hidden, 3, 1))
        if zero_out:
            zero_init_(self.traj_head[-1])

    def forward(self, cond: Tensor, init_pose: Tensor | None = None, num_samples: int = 1,
                latent: Tensor | None = None, generator: torch.Generator | None = None) -> JointSample:
        poses, x, z = self._body(cond, num_samples, latent, generator, None, init_pose)
        v = self.alpha * torch.tanh(self.traj_head(x.mean(dim=3))).transpose(1, 2)
        return JointSample(v, velocities_to_traj(v), poses, z)
