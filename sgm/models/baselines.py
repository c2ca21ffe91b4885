"""The paper's comparison methods (Table 2, Fig. 7), conditioned like SGM and trained by the same suite.

- :class:`HPGANGenerator` (HP-GAN, Barsoum et al. 2018): a sequence-to-sequence recurrent
  generator. A GRU encoder reads the past poses the condition holds (here the initial pose);
  its state, the condition embedding and a latent vector z start a GRU decoder that emits the
  root velocity and the pose frame by frame, each step reading its previous output.
- :class:`TwoStageGenerator` (Two-Stage GAN, Cai et al. 2018): a temporal generator (a GRU from
  z and the condition) produces one latent vector per frame; a spatial generator (an MLP shared
  by all frames) maps each frame's latent to that frame's pose and root velocity. Trained with a
  per-frame critic (:class:`FrameCritic`, the spatial stage's) beside the sequence critic.
- :class:`DeterministicPredictor` (the role of Cao et al. 2020 in Fig. 7): the trajectory and pose
  networks of SGM's generator with the latent held at 0 (a path network, then a pose network on
  the path, like Cao et al.'s), trained by regression to the ground truth.

All three have :class:`sgm.models.generators.JointGenerator`'s interface:
``forward(cond (B, cond_dim), init_pose (B, J, 3), num_samples=1, latent=None, generator=None)
-> JointSample(velocities (N*B, T, 3), traj (N*B, T, 3), poses (N*B, T, J, 3), latent)``, rows
sample-major within each condition (row b * N + n). Velocities are ``alpha * tanh(.)`` per axis and
``traj = cumsum(velocities)`` as in SGM; poses are root-relative (root row 0), or with
``pose_param="fk"`` bone directions with the initial pose's bone lengths.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sgm.models.generators import (
    JointSample, PoseGenerator, TrajectoryGenerator, _check_option, _cond_mlp, _repeat, forward_kinematics,
    velocities_to_traj, zero_init_,
)
from sgm.skeleton import JointSet


def sample_vector_latent(rows: int, channels: int, generator: torch.Generator | None, device) -> Tensor:
    """z ~ N(0, I) of shape (rows, channels), drawn on ``generator``'s device (CPU without one)."""
    gen_device = generator.device if generator is not None else torch.device("cpu")
    return torch.randn((rows, channels), generator=generator, device=gen_device).to(device)



def _vector_latent(latent, n: int, dim: int, generator, like):
    """The (n, dim) latent of a baseline generator: ``latent`` checked, or drawn (dtype/device of ``like``)."""
    if latent is None:
        return sample_vector_latent(n, dim, generator, like.device).to(like.dtype)
    if tuple(latent.shape) != (n, dim):
        raise ValueError(f"latent must have shape {(n, dim)}, got {tuple(latent.shape)}")
    return latent.to(like.dtype)

class _FrameOutput(nn.Module):
    """Shared output convention of the frame-by-frame baselines: per frame a (3J + 3) vector ->
    pose offset (to the initial pose, or to the previous pose) and root velocity."""

    def _init_output(self, joint_set: JointSet, alpha: float, pose_param: str) -> None:
        self.joint_set, self.alpha = joint_set, float(alpha)
        self.pose_param = _check_option("pose_param", pose_param, ("free", "fk"))
        self.J, self.root = joint_set.num_joints, joint_set.root

    def _finish(self, raw_poses: Tensor, init_pose: Tensor, vel_raw: Tensor, z: Tensor) -> JointSample:
        """raw_poses (N, T, J, 3) joint positions, vel_raw (N, T, 3) before the tanh."""
        if self.pose_param == "fk":
            poses = forward_kinematics(raw_poses, init_pose.to(raw_poses.dtype), self.joint_set)
        else:
            poses = raw_poses - raw_poses[:, :, self.root:self.root + 1]
        v = self.alpha * torch.tanh(vel_raw)
        return JointSample(v, velocities_to_traj(v), poses, z)


class HPGANGenerator(_FrameOutput):
    """HP-GAN's sequence-to-sequence generator, scene-conditioned.

    Encoder: GRU over the past poses (root-relative, flattened; here the one initial pose).
    Start state of each decoder layer: tanh(Linear([encoder state, condition embedding, z])).
    Decoder step t (``layers`` stacked GRU cells): input [pose_{t-1}, v_{t-1} / vel_scale,
    condition embedding, z] (pose_{-1} = the initial pose, v_{-1} = 0) -> Linear -> (pose offset,
    velocity): pose_t = pose_{t-1} + offset (the residual form of recurrent motion predictors),
    v_t = alpha tanh(.). ``zero_out`` zero-initialises the output layer (samples start standing
    in the initial pose). ``latent`` overrides z, shape (N*B, latent_dim).
    """

    def __init__(self, cond_dim: int, joint_set: JointSet, T: int, latent_dim: int = 32, hidden: int = 256,
                 layers: int = 2, embed: int = 128, alpha: float = 0.1, vel_scale: float = 0.02,
                 zero_out: bool = False, pose_param: str = "free"):
        super().__init__()
        self._init_output(joint_set, alpha, pose_param)
        if T < 1 or layers < 1:
            raise ValueError(f"need T >= 1 and layers >= 1, got T={T}, layers={layers}")
        self.T, self.latent_dim, self.hidden, self.layers = int(T), int(latent_dim), int(hidden), int(layers)
        self.vel_scale = float(vel_scale)
        P = 3 * self.J
        self.cond_embed = _cond_mlp(cond_dim, embed)
        self.encoder = nn.GRU(P, hidden, batch_first=True)
        self.start = nn.Linear(hidden + embed + latent_dim, layers * hidden)
        self.cells = nn.ModuleList(nn.GRUCell((P + 3 + embed + latent_dim) if i == 0 else hidden, hidden)
                                   for i in range(layers))
        self.out = nn.Linear(hidden, P + 3)
        if zero_out:
            zero_init_(self.out)

    def joint_layout(self) -> dict[str, dict[int, list]]:
        """Where the per-joint blocks sit (sgm.training.init_from re-indexes them onto another joint set)."""
        rest = self.cells[0].input_size - 3 * self.J  # velocity, condition embedding, z
        return {"encoder.weight_ih_l0": {1: ["3J"]}, "cells.0.weight_ih": {1: ["3J", rest]},
                "out.weight": {0: ["3J", 3]}, "out.bias": {0: ["3J", 3]}}

    def forward(self, cond: Tensor, init_pose: Tensor, num_samples: int = 1, latent: Tensor | None = None,
                generator: torch.Generator | None = None, past: Tensor | None = None) -> JointSample:
        """``past`` (B, L, J, 3) root-relative past poses ending at the initial pose (default: the
        initial pose alone, all the suite's condition holds)."""
        B = cond.shape[0]
        c = self.cond_embed(_repeat(cond, num_samples, B, "cond"))
        N = c.shape[0]
        init = _repeat(init_pose, num_samples, B, "init_pose").to(c.dtype)
        past = init[:, None] if past is None else _repeat(past, num_samples, B, "past").to(c.dtype)
        z = _vector_latent(latent, N, self.latent_dim, generator, c)
        _, h_enc = self.encoder(past.flatten(2))
        h = list(torch.tanh(self.start(torch.cat([h_enc[-1], c, z], 1))).chunk(self.layers, dim=1))
        pose, v = init.flatten(1), torch.zeros(N, 3, dtype=c.dtype, device=c.device)
        poses, vels = [], []
        for _ in range(self.T):
            x = torch.cat([pose, v / self.vel_scale, c, z], 1)
            for i, cell in enumerate(self.cells):
                h[i] = cell(x, h[i])
                x = h[i]
            o = self.out(x)
            pose = pose + o[:, :-3]
            v = self.alpha * torch.tanh(o[:, -3:])
            poses.append(pose)
            vels.append(o[:, -3:])
        raw = torch.stack(poses, 1).view(N, self.T, self.J, 3)
        return self._finish(raw, init, torch.stack(vels, 1), z)


class TwoStageGenerator(_FrameOutput):
    """Two-Stage GAN's generator (spatial then temporal), scene-conditioned.

    Temporal generator: a GRU whose input at every step is [z, condition embedding] (its start
    state a function of both) -> Linear -> one latent vector z_t (``frame_latent_dim``) per frame.
    Spatial generator: an MLP shared by all frames, [z_t, condition embedding] -> (pose offset to
    the initial pose, root velocity); it sees no other frame, so every temporal relation is the
    temporal generator's. ``zero_out`` zero-initialises the spatial output layer.
    """

    def __init__(self, cond_dim: int, joint_set: JointSet, T: int, latent_dim: int = 32, hidden: int = 256,
                 frame_latent_dim: int = 64, spatial_hidden: int = 512, spatial_layers: int = 3,
                 embed: int = 128, alpha: float = 0.1, zero_out: bool = False, pose_param: str = "free"):
        super().__init__()
        self._init_output(joint_set, alpha, pose_param)
        if T < 1 or spatial_layers < 1:
            raise ValueError(f"need T >= 1 and spatial_layers >= 1, got T={T}, spatial_layers={spatial_layers}")
        self.T, self.latent_dim = int(T), int(latent_dim)
        self.cond_embed = _cond_mlp(cond_dim, embed)
        self.start = nn.Linear(embed + latent_dim, hidden)
        self.temporal = nn.GRU(embed + latent_dim, hidden, batch_first=True)
        self.to_frame = nn.Linear(hidden, frame_latent_dim)
        layers: list[nn.Module] = []
        w = frame_latent_dim + embed
        for _ in range(spatial_layers):
            layers += [nn.Linear(w, spatial_hidden), nn.LeakyReLU(0.2)]
            w = spatial_hidden
        out = nn.Linear(w, 3 * self.J + 3)
        if zero_out:
            zero_init_(out)
        self.spatial = nn.Sequential(*layers, out)

    def joint_layout(self) -> dict[str, dict[int, list]]:
        """Where the per-joint blocks sit (sgm.training.init_from re-indexes them onto another joint set)."""
        last = len(self.spatial) - 1
        return {f"spatial.{last}.weight": {0: ["3J", 3]}, f"spatial.{last}.bias": {0: ["3J", 3]}}

    def frame_latents(self, c: Tensor, z: Tensor) -> Tensor:
        """The temporal stage: (N, T, frame_latent_dim)."""
        x = torch.cat([z, c], 1)
        h0 = torch.tanh(self.start(x))[None]
        seq, _ = self.temporal(x[:, None].expand(-1, self.T, -1).contiguous(), h0)
        return self.to_frame(seq)

    def forward(self, cond: Tensor, init_pose: Tensor, num_samples: int = 1, latent: Tensor | None = None,
                generator: torch.Generator | None = None) -> JointSample:
        B = cond.shape[0]
        c = self.cond_embed(_repeat(cond, num_samples, B, "cond"))
        N = c.shape[0]
        init = _repeat(init_pose, num_samples, B, "init_pose").to(c.dtype)
        z = _vector_latent(latent, N, self.latent_dim, generator, c)
        zt = self.frame_latents(c, z)  # (N, T, Zf)
        o = self.spatial(torch.cat([zt, c[:, None].expand(-1, self.T, -1)], 2))  # (N, T, 3J + 3)
        raw = init[:, None] + o[..., :-3].reshape(N, self.T, self.J, 3)
        return self._finish(raw, init, o[..., -3:], z)


class DeterministicPredictor(nn.Module):
    """Trajectory + pose regression from the condition (no latent): ``path`` (SGM's trajectory
    generator) and ``pose`` (SGM's pose generator, on the predicted path), both with their latent
    input held at 0. The prediction does not depend on ``generator``; ``num_samples`` repeats it
    (every sample of a condition is the same motion). Keyword arguments are the generators'
    (``latent_channels``, ``T0``, ``K``, ``hidden``, ``alpha``, ``upsample``, ...)."""

    def __init__(self, cond_dim: int, joint_set: JointSet, hidden: int = 128, alpha: float = 0.1,
                 pose_param: str = "free", **g):
        super().__init__()
        self.path = TrajectoryGenerator(cond_dim, hidden=hidden, alpha=alpha, **g)
        self.pose = PoseGenerator(cond_dim, joint_set, hidden=hidden, pose_param=pose_param, **g)
        self.T = self.path.T

    def forward(self, cond: Tensor, init_pose: Tensor, num_samples: int = 1, latent: Tensor | None = None,
                generator: torch.Generator | None = None) -> JointSample:
        if latent is not None:
            raise ValueError("the deterministic predictor has no latent")
        B = cond.shape[0]
        zero = torch.zeros(B, self.path.latent_channels, self.path.T0, dtype=cond.dtype, device=cond.device)
        t = self.path(cond, latent=zero)
        p = self.pose(cond, t.traj, init_pose, latent=zero, velocities=t.velocities)
        rows = [_repeat(x, num_samples, B, "x") for x in (t.velocities, t.traj, p.poses)]
        return JointSample(*rows, _repeat(zero, num_samples, B, "latent"))
