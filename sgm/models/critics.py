"""The WGAN-GP critics (paper Sec. 3.3: trajectory, pose, projection, context; CSGN's motion
critic and Two-Stage GAN's per-frame critic for the baselines), behind one call.

Every critic is a :class:`Critic`: ``score(motion, cond) -> (B,)`` reads a :class:`Motion` (the
generator's output, or the real one) and a :class:`Condition` (scene feature, initial pose,
camera); ``reads`` names the motion fields it reads, which are what its gradient penalty
interpolates between real and fake (``penalty_fn``). The lower-level ``forward`` of each keeps
its own tensor arguments.

All critics return raw scores (B,) (no sigmoid), use no batch normalisation (the gradient
penalty is per sample), and are conditioned on the scene feature f_scene, which they DETACH
(critics never train the scene encoder). Conditioning: an MLP embedding of the condition,
broadcast and concatenated to the input features, and concatenated again to the pooled
features before the final MLP.

Camera frame OpenCV (x right, y down, z forward), metres. Projection to the crop:
u = fx x / z + cx, v = fy y / z + cy with z clamped at ``z_min`` (> 0) so that points at or
behind the camera stay finite (the gradient w.r.t. z vanishes below z_min). Normalised image
coordinates follow ``grid_sample(align_corners=False)``: u_n = 2 u / W - 1, v_n = 2 v / H - 1
(pixel i covers [i, i+1), as in ``sgm.geometry.pixel_centres``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.models.graph import BlurPool, GraphDownsample, STGraphBlock, graph_hierarchy
from sgm.skeleton import JointSet


class Motion(NamedTuple):
    """A motion in the generator's convention: ``traj[:, t]`` is the root of frame t + 1 relative
    to the start root (camera frame, metres), ``velocities`` its frame-to-frame differences,
    ``poses`` root-relative joints."""

    velocities: Tensor  # (N, T, 3)
    traj: Tensor  # (N, T, 3)
    poses: Tensor  # (N, T, J, 3)


class Condition(NamedTuple):
    """What the critics are conditioned on, one row per motion: the scene feature (detached
    inside every critic), the initial pose, the camera (start root, crop intrinsics), the
    estimated depth map (the context critic) and the frames the context critic reads (None: all)."""

    feature: Tensor  # (N, F)
    init_pose: Tensor  # (N, J, 3)
    start_root: Tensor  # (N, 3)
    intrinsics: Tensor  # (N, 3, 3)
    depth: Tensor | None = None  # (N, 1, H, W)
    frames: Tensor | None = None  # (k,) frame indices

    def pairs(self, h: int) -> "Condition":
        """The first ``h`` rows, each twice (the mode-seeking term's two samples per condition)."""
        return Condition(*(v[:h].repeat_interleave(2, 0) if v is not None and name != "frames" else v
                           for name, v in zip(self._fields, self)))


class Critic(nn.Module):
    """A critic: ``score(motion, cond) -> (B,)`` raw WGAN scores; ``reads`` the motion fields it
    reads (and its gradient penalty interpolates)."""

    reads: tuple[str, ...] = ()

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        raise NotImplementedError

    def inputs(self, motion: Motion) -> tuple[Tensor, ...]:
        """The tensors of ``motion`` this critic reads, in ``reads`` order."""
        return tuple(getattr(motion, f) for f in self.reads)

    def penalty_fn(self, cond: Condition) -> Callable[..., Tensor]:
        """``score`` as a function of the tensors it reads (the gradient penalty's argument)."""
        empty = dict.fromkeys(Motion._fields)

        def fn(*xs: Tensor) -> Tensor:
            return self.score(Motion(**{**empty, **dict(zip(self.reads, xs))}), cond)

        return fn


def _size2(s: int | tuple[int, int]) -> tuple[int, int]:
    return (s, s) if isinstance(s, int) else (int(s[0]), int(s[1]))


def project_points(points: Tensor, intrinsics: Tensor, image_size: tuple[int, int], z_min: float = 0.05
                   ) -> tuple[Tensor, Tensor, Tensor]:
    """points (B, ..., 3) camera frame, intrinsics (B, 3, 3) -> (uv_norm (B,...,2), z_clamped, uv_pixels).

    ``image_size`` is (H, W) of the image the intrinsics belong to.
    """
    H, W = image_size
    shape = (points.shape[0],) + (1,) * (points.dim() - 2)
    fx, fy = intrinsics[:, 0, 0].view(shape), intrinsics[:, 1, 1].view(shape)
    cx, cy = intrinsics[:, 0, 2].view(shape), intrinsics[:, 1, 2].view(shape)
    z = points[..., 2].clamp(min=z_min)
    u = fx * points[..., 0] / z + cx
    v = fy * points[..., 1] / z + cy
    uv = torch.stack([u, v], dim=-1)
    uvn = torch.stack([2.0 * u / W - 1.0, 2.0 * v / H - 1.0], dim=-1)
    return uvn, z, uv


class _CondHead(nn.Module):
    """Condition embedding + final MLP on [pooled features, embedding] -> (B,)."""

    def __init__(self, cond_dim: int, embed: int, feat: int, slope: float = 0.2):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(cond_dim, embed), nn.LeakyReLU(slope))
        self.head = nn.Sequential(nn.Linear(feat + embed, feat), nn.LeakyReLU(slope), nn.Linear(feat, 1))

    def cond(self, scene: Tensor, init_pose: Tensor | None) -> Tensor:
        c = scene.detach()
        if init_pose is not None:
            c = torch.cat([c, init_pose.flatten(1)], dim=1)
        return self.embed(c)

    def score(self, pooled: Tensor, e: Tensor) -> Tensor:
        return self.head(torch.cat([pooled, e], dim=1)).squeeze(1)


def _down1d(hidden: int, slope: float, antialias: bool) -> list[nn.Module]:
    """One x1/2 temporal stage of a 1-D critic: a kernel-4 stride-2 conv, or with ``antialias``
    a kernel-3 stride-1 conv followed by a blur pool."""
    if antialias:
        return [nn.Conv1d(hidden, hidden, 3, padding=1), nn.LeakyReLU(slope), BlurPool()]
    return [nn.Conv1d(hidden, hidden, 4, stride=2, padding=1), nn.LeakyReLU(slope)]


class TrajectoryCritic(Critic):
    """D_traj on velocities (B, T, 3): Conv1d stem, ``num_down`` stride-2 convs, time average.

    ``init_pose_joints`` > 0 also conditions on the flattened initial pose (B, J, 3).
    ``forward(velocities, scene (B, scene_dim), init_pose=None) -> (B,)``.
    Velocities are divided by ``vel_scale`` inside (metres/frame -> O(1)).
    """

    def __init__(self, scene_dim: int, hidden: int = 128, num_down: int = 3, init_pose_joints: int = 0,
                 vel_scale: float = 0.1, slope: float = 0.2, antialias: bool = False):
        super().__init__()
        self.vel_scale, self.use_init = float(vel_scale), init_pose_joints > 0
        e = hidden // 2
        self.cond = _CondHead(scene_dim + 3 * init_pose_joints, e, hidden, slope)
        layers: list[nn.Module] = [nn.Conv1d(3 + e, hidden, 3, padding=1), nn.LeakyReLU(slope)]
        for _ in range(num_down):
            layers += _down1d(hidden, slope, antialias)
        self.net = nn.Sequential(*layers)

    def forward(self, velocities: Tensor, scene: Tensor, init_pose: Tensor | None = None) -> Tensor:
        if self.use_init and init_pose is None:
            raise ValueError("this TrajectoryCritic was built with init_pose_joints > 0: pass init_pose")
        e = self.cond.cond(scene, init_pose if self.use_init else None)
        x = velocities.transpose(1, 2) / self.vel_scale
        x = torch.cat([x, e[:, :, None].expand(-1, -1, x.shape[-1])], 1)
        return self.cond.score(self.net(x).mean(-1), e)

    reads = ("velocities",)

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        return self(motion.velocities, cond.feature, cond.init_pose)


class _GraphCriticBody(nn.Module):
    """STGraphBlocks with temporal stride 2 and GraphDownsample J -> 10 -> 5 -> 1, then a
    stride-1 block on the single node; output pooled over time and nodes (B, hidden)."""

    def __init__(self, joint_set: JointSet, cin: int, hidden: int, kt: int = 3, antialias: bool = False):
        super().__init__()
        hier = graph_hierarchy(joint_set)
        blocks, downs = [], []
        c = cin
        for lv, S in zip(hier.levels[:-1], hier.assign):
            blocks.append(STGraphBlock(c, hidden, lv.adjacency, kt, temporal_stride=2, antialias=antialias))
            downs.append(GraphDownsample(S))
            c = hidden
        self.blocks, self.downs = nn.ModuleList(blocks), nn.ModuleList(downs)
        self.last = STGraphBlock(hidden, hidden, hier.levels[-1].adjacency, kt)

    def forward(self, x: Tensor) -> Tensor:
        for blk, down in zip(self.blocks, self.downs):
            x = down(blk(x))
        return self.last(x).mean(dim=(2, 3))


class PoseCritic(Critic):
    """D_pose on root-relative poses (B, T, J, 3) with the initial pose (B, J, 3).

    Per joint and frame the input is [P_t, P_0] (6 channels) plus the scene embedding. With
    ``rich`` it also reads what pose distortions show in: the joint velocity
    (P_t - P_{t-1}) / ``vel_scale`` (P_{-1} = P_0), the change of the bone to the parent against
    the initial pose (|bone_t| - |bone_0|) / ``bone_scale``, and the root velocity / ``traj_vel_scale``
    broadcast over joints, which conditions p(P | R) on the trajectory (13 channels); it is then
    called with the velocities too. ``forward(poses, init_pose, scene, velocities=None) -> (B,)``.
    """

    def __init__(self, joint_set: JointSet, scene_dim: int, hidden: int = 64, slope: float = 0.2,
                 rich: bool = False, antialias: bool = False, vel_scale: float = 0.02,
                 bone_scale: float = 0.02, traj_vel_scale: float = 0.02, init_pose_cond: bool = False):
        super().__init__()
        self.rich, self.js = bool(rich), joint_set
        self.vel_scale, self.bone_scale, self.traj_vel_scale = float(vel_scale), float(bone_scale), float(traj_vel_scale)
        self.init_pose_cond = bool(init_pose_cond)
        self.register_buffer("parents", torch.tensor([max(p, 0) for p in joint_set.parents]), persistent=False)
        e = hidden // 2
        self.cond = _CondHead(scene_dim + (3 * joint_set.num_joints if init_pose_cond else 0), e, hidden, slope)
        self.body = _GraphCriticBody(joint_set, self.in_channels + e, hidden, antialias=antialias)

    @property
    def in_channels(self) -> int:
        return 13 if self.rich else 6

    def features(self, poses: Tensor, init_pose: Tensor, velocities: Tensor | None) -> Tensor:
        """(B, T, J, C) per-joint input features (before the scene embedding)."""
        T = poses.shape[1]
        init = init_pose[:, None].expand(-1, T, -1, -1)
        parts = [poses, init]
        if self.rich:
            if velocities is None:
                raise ValueError("a rich PoseCritic needs the root velocities (B, T, 3)")
            prev = torch.cat([init_pose[:, None], poses[:, :-1]], dim=1)
            bone = (poses - poses[:, :, self.parents]).norm(dim=-1, keepdim=True)
            bone0 = (init_pose - init_pose[:, self.parents]).norm(dim=-1, keepdim=True)[:, None]
            parts += [(poses - prev) / self.vel_scale, (bone - bone0) / self.bone_scale,
                      (velocities / self.traj_vel_scale)[:, :, None].expand(-1, -1, poses.shape[2], -1)]
        return torch.cat(parts, dim=-1)

    def forward(self, poses: Tensor, init_pose: Tensor, scene: Tensor, velocities: Tensor | None = None) -> Tensor:
        B, T, J, _ = poses.shape
        e = self.cond.cond(scene, init_pose if self.init_pose_cond else None)
        x = self.features(poses, init_pose, velocities).permute(0, 3, 1, 2)
        x = torch.cat([x, e[:, :, None, None].expand(-1, -1, T, J)], 1)
        return self.cond.score(self.body(x), e)

    @property
    def reads(self) -> tuple[str, ...]:  # type: ignore[override]
        return ("poses", "velocities") if self.rich else ("poses",)

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        return self(motion.poses, cond.init_pose, cond.feature, motion.velocities if self.rich else None)


class MotionCritic(PoseCritic):
    """CSGN's single critic over the whole skeleton sequence (the fair ``ablation=csgn`` row):
    the rich pose features plus the root position traj_t / ``pos_scale`` broadcast over joints
    (16 channels), conditioned on the scene and the initial pose.
    ``forward(poses, init_pose, scene, velocities, traj) -> (B,)``."""

    def __init__(self, joint_set: JointSet, scene_dim: int, hidden: int = 64, slope: float = 0.2,
                 antialias: bool = False, traj_vel_scale: float = 0.02, pos_scale: float = 1.0):
        self.pos_scale = float(pos_scale)
        super().__init__(joint_set, scene_dim, hidden, slope, rich=True, antialias=antialias,
                         traj_vel_scale=traj_vel_scale, init_pose_cond=True)

    @property
    def in_channels(self) -> int:
        return 16

    def forward(self, poses: Tensor, init_pose: Tensor, scene: Tensor, velocities: Tensor | None = None,
                traj: Tensor | None = None) -> Tensor:
        if traj is None or velocities is None:
            raise ValueError("MotionCritic needs velocities and traj (B, T, 3)")
        B, T, J, _ = poses.shape
        e = self.cond.cond(scene, init_pose)
        f = torch.cat([self.features(poses, init_pose, velocities),
                       (traj / self.pos_scale)[:, :, None].expand(-1, -1, J, -1)], dim=-1)
        x = torch.cat([f.permute(0, 3, 1, 2), e[:, :, None, None].expand(-1, -1, T, J)], 1)
        return self.cond.score(self.body(x), e)

    @property
    def reads(self) -> tuple[str, ...]:  # type: ignore[override]
        return ("poses", "velocities", "traj")

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        return self(motion.poses, cond.init_pose, cond.feature, motion.velocities, motion.traj)


class ProjectionCritic(Critic):
    """D_proj: the motion X = poses + start_root + traj (B, T, J, 3), camera frame, projected
    into the crop with its intrinsics.

    Per joint and frame: (u_n, v_n) in [-1, 1] over the crop and the scale feature
    s = log(fy / (H z)) (log pixels-per-metre relative to the crop height; z clamped at z_min).
    With ``init_pose`` the projected frame 0 (start_root + init_pose) is appended as 3 more
    channels, broadcast over time. Graph convs with graph downsampling, global average pooling
    over time. ``forward(poses, traj, start_root, intrinsics, scene, init_pose=None, depth=None)
    -> (B,)``.

    ``depth_cue`` (beyond the paper, ``model.critic.proj_depth``): two more channels per joint
    and frame, the (estimated) scene depth at the joint's pixel minus the joint's depth (metres,
    clipped at +-``depth_clip``; negative: the joint is behind the visible surface, inside a box
    or a wall or under the floor) and whether the pixel is inside the map (the cue is 0 outside).
    The paper gives this relative-depth cue to the context critic only, along the root's path.
    """

    def __init__(self, joint_set: JointSet, scene_dim: int, image_size: int | tuple[int, int] = 128,
                 hidden: int = 64, z_min: float = 0.05, slope: float = 0.2, antialias: bool = False,
                 depth_cue: bool = False, depth_clip: float = 2.0):
        super().__init__()
        self.image_size, self.z_min = _size2(image_size), float(z_min)
        self.depth_cue, self.depth_clip = bool(depth_cue), float(depth_clip)
        e = hidden // 2
        self.cond = _CondHead(scene_dim, e, hidden, slope)
        self.body = _GraphCriticBody(joint_set, 6 + 2 * self.depth_cue + e, hidden, antialias=antialias)

    def relative_depth(self, points: Tensor, intrinsics: Tensor, depth: Tensor) -> Tensor:
        """points (B, T, J, 3) -> (B, T, J, 2): the scene depth at each point's pixel minus the
        point's depth (clipped), and the pixel's validity (inside the map)."""
        B, T, J, _ = points.shape
        if tuple(depth.shape[-2:]) != self.image_size:
            raise ValueError(f"depth map is {tuple(depth.shape[-2:])}; this critic was built for {self.image_size}")
        uvn, z, _ = project_points(points, intrinsics, self.image_size, self.z_min)
        valid = (uvn.detach().abs() <= 1.0).all(-1).to(points.dtype)  # (B, T, J)
        d = F.grid_sample(depth.to(points.dtype), uvn.reshape(B, T, J, 2), mode="bilinear", padding_mode="border",
                          align_corners=False)[:, 0]
        rel = (d - z).clamp(-self.depth_clip, self.depth_clip) * valid
        return torch.stack([rel, valid], -1)

    def features(self, points: Tensor, intrinsics: Tensor) -> Tensor:
        """points (B, ..., 3) -> (B, ..., 3) = (u_n, v_n, log(fy / (H z)))."""
        uvn, z, _ = project_points(points, intrinsics, self.image_size, self.z_min)
        shape = (points.shape[0],) + (1,) * (points.dim() - 2)
        fy = intrinsics[:, 1, 1].view(shape).clamp(min=1e-6)
        return torch.cat([uvn, torch.log(fy / (self.image_size[0] * z))[..., None]], dim=-1)

    def forward(self, poses: Tensor, traj: Tensor, start_root: Tensor, intrinsics: Tensor, scene: Tensor,
                init_pose: Tensor | None = None, depth: Tensor | None = None) -> Tensor:
        B, T, J, _ = poses.shape
        X = poses + (start_root[:, None, :] + traj)[:, :, None, :]
        f = self.features(X, intrinsics)  # (B, T, J, 3)
        if self.depth_cue:
            if depth is None:
                raise ValueError("model.critic.proj_depth=true needs the estimated depth map (ablation.depth=true)")
            f = torch.cat([f, self.relative_depth(X, intrinsics, depth)], dim=-1)
        f0 = self.features(init_pose + start_root[:, None, :], intrinsics) if init_pose is not None else torch.zeros_like(f[:, 0])
        x = torch.cat([f, f0[:, None].expand(-1, T, -1, -1)], dim=-1).permute(0, 3, 1, 2)
        e = self.cond.cond(scene, None)
        x = torch.cat([x, e[:, :, None, None].expand(-1, -1, T, J)], 1)
        return self.cond.score(self.body(x), e)

    reads = ("poses", "traj")

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        return self(motion.poses, motion.traj, cond.start_root, cond.intrinsics, cond.feature, cond.init_pose,
                    cond.depth if self.depth_cue else None)


class ContextCritic(Critic):
    """D_context: local relative-depth crops of the (estimated) depth map along the motion.

    Root at step t: X_t = start_root + traj_t (the pose root is 0), projected to (u_t, v_t) with
    depth d_t = max(z_t, z_min). Scale convention: the square window centred at (u_t, v_t) has
    side (in pixels of the H x W depth map)

        side_t = crop_size * ref_depth / d_t          (``window_m`` unset, the default)
        side_t = fy * window_m / d_t                   (``window_m`` set)

    i.e. it equals ``crop_size`` pixels at d_t = ref_depth (the paper's (Hc/d_t, Wc/d_t) is
    ref_depth = 1 m); both forms cover a constant PHYSICAL width at the person's depth
    (crop_size * ref_depth / fy metres, resp. window_m). The window is resampled bilinearly
    (``affine_grid``/``grid_sample``, align_corners=False: a differentiable STN crop) to
    crop_size x crop_size (Hc = Wc = crop_size, default image_size // 4). Outside the map the
    depth is 0 and a validity channel marks it; the crop minus d_t (relative depth, metres,
    zeroed where invalid) and the validity are the 2 input channels. A conv encoder shared
    across steps -> (B, hidden, T) -> temporal convs (+ scene embedding) -> time average -> score.

    ``forward(traj (B,T,3), start_root (B,3), intrinsics (B,3,3), depth (B,1,H,W), scene) -> (B,)``;
    :meth:`crops` returns the (B, T, 2, Hc, Wc) crops.
    """

    def __init__(self, scene_dim: int, image_size: int | tuple[int, int] = 128, crop_size: int | None = None,
                 ref_depth: float = 1.0, window_m: float | None = None, hidden: int = 64, z_min: float = 0.1,
                 slope: float = 0.2, antialias: bool = False):
        super().__init__()
        self.image_size = _size2(image_size)
        self.crop_size = int(crop_size) if crop_size is not None else max(4, self.image_size[0] // 4)
        if ref_depth <= 0 or (window_m is not None and window_m <= 0) or z_min <= 0:
            raise ValueError("ref_depth, window_m and z_min must be > 0")
        self.ref_depth, self.window_m, self.z_min = float(ref_depth), window_m, float(z_min)
        e = hidden // 2
        self.cond = _CondHead(scene_dim, e, hidden, slope)
        self.encoder = nn.Sequential(
            nn.Conv2d(2, 32, 3, stride=2, padding=1), nn.LeakyReLU(slope),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.LeakyReLU(slope),
            nn.Conv2d(64, hidden, 3, stride=2, padding=1), nn.LeakyReLU(slope),
        )
        self.temporal = nn.Sequential(
            nn.Conv1d(hidden + e, hidden, 3, padding=1), nn.LeakyReLU(slope),
            *_down1d(hidden, slope, antialias), *_down1d(hidden, slope, antialias),
        )

    def crops(self, traj: Tensor, start_root: Tensor, intrinsics: Tensor, depth: Tensor) -> Tensor:
        B, T, _ = traj.shape
        H, W = depth.shape[-2:]
        if (H, W) != self.image_size:
            raise ValueError(f"depth map is {H}x{W}; this critic was built for {self.image_size}")
        root = start_root[:, None, :] + traj
        uvn, d, _ = project_points(root, intrinsics, (H, W), self.z_min)  # (B,T,2), (B,T)
        if self.window_m is None:
            side = self.crop_size * self.ref_depth / d
        else:
            side = intrinsics[:, 1, 1, None] * self.window_m / d
        c = self.crop_size
        sx, sy = side / W, side / H  # half-extent of the window in normalised coordinates
        zero = torch.zeros_like(sx)
        theta = torch.stack([torch.stack([sx, zero, uvn[..., 0]], -1),
                             torch.stack([zero, sy, uvn[..., 1]], -1)], -2)  # (B, T, 2, 3)
        grid = F.affine_grid(theta.reshape(B * T, 2, 3), [B * T, 1, c, c], align_corners=False)
        grid = grid.view(B, T, c, c, 2)
        valid = (grid.detach().abs() <= 1.0).all(-1).to(depth.dtype)  # (B, T, c, c)
        sampled = F.grid_sample(depth, grid.reshape(B, T * c, c, 2).to(depth.dtype), mode="bilinear",
                                padding_mode="zeros", align_corners=False).view(B, T, c, c)
        rel = (sampled - d[..., None, None].to(depth.dtype)) * valid
        return torch.stack([rel, valid], dim=2)

    def forward(self, traj: Tensor, start_root: Tensor, intrinsics: Tensor, depth: Tensor, scene: Tensor) -> Tensor:
        B, T, _ = traj.shape
        x = self.crops(traj, start_root, intrinsics, depth)
        h = self.encoder(x.flatten(0, 1)).mean(dim=(2, 3)).view(B, T, -1).transpose(1, 2)
        e = self.cond.cond(scene, None)
        h = self.temporal(torch.cat([h, e[:, :, None].expand(-1, -1, T)], 1))
        return self.cond.score(h.mean(-1), e)

    reads = ("traj",)

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        """On the frames ``cond.frames`` (all when None) of the trajectory."""
        traj = motion.traj if cond.frames is None else motion.traj[:, cond.frames]
        return self(traj, cond.start_root, cond.intrinsics, cond.depth, cond.feature)


class FrameCritic(Critic):
    """Two-Stage GAN's spatial critic: scores single poses. Per frame an MLP reads the
    root-relative pose, the initial pose and the (detached) scene embedding; the score is the
    mean over frames. ``forward(poses (B, T, J, 3), init_pose (B, J, 3), scene (B, F)) -> (B,)``."""

    def __init__(self, joint_set: JointSet, scene_dim: int, hidden: int = 128, embed: int = 64,
                 slope: float = 0.2, pose_scale: float = 0.5):
        super().__init__()
        J = joint_set.num_joints
        self.pose_scale = float(pose_scale)
        self.embed = nn.Sequential(nn.Linear(scene_dim, embed), nn.LeakyReLU(slope))
        self.net = nn.Sequential(nn.Linear(6 * J + embed, hidden), nn.LeakyReLU(slope),
                                 nn.Linear(hidden, hidden), nn.LeakyReLU(slope), nn.Linear(hidden, 1))
        self._embed_dim = int(embed)

    def joint_layout(self) -> dict[str, dict[int, list]]:
        """Where the per-joint blocks sit (sgm.training.init_from re-indexes them onto another joint set)."""
        return {"net.0.weight": {1: ["3J", "3J", self._embed_dim]}}

    def forward(self, poses: Tensor, init_pose: Tensor, scene: Tensor) -> Tensor:
        B, T = poses.shape[:2]
        e = self.embed(scene.detach())
        x = torch.cat([poses.flatten(2) / self.pose_scale,
                       (init_pose.flatten(1) / self.pose_scale)[:, None].expand(-1, T, -1),
                       e[:, None].expand(-1, T, -1)], 2)
        return self.net(x).squeeze(-1).mean(1)

    reads = ("poses",)

    def score(self, motion: Motion, cond: Condition) -> Tensor:
        return self(motion.poses, cond.init_pose, cond.feature)

