"""Scene terms beyond the paper (issue 20; ``model.scene_terms`` in configs/model/sgm.yaml):
losses on the generated motion that read the floor and the obstacles of the window's own
condition depth map (``sgm.data.ground``), and the gravity-aligned trajectory frame.

* **clearance**: each joint reads the bird's-eye distance field of its height (trilinear, so
  the term is differentiable in the joint's position); ``relu(margin - d)`` averaged over
  joints and frames. Zero for a motion that keeps ``margin`` metres from every obstacle the
  depth map shows; its gradient points away from the nearest one. With ``clearance_moves:
  path`` the root-relative poses are held fixed in it (detached), so the hinge moves the path
  around an obstacle instead of lifting the hands over it (the body is left to the pose critic).
  ``clearance_body_frames: n`` lets the first n generated frames' hinge move the body as well
  (same value, other gradient): a third to a half of round 14's val collisions happened by frame
  8, knees and ankles beside a box that the start root stands next to (round 16).
* **what the path terms train** (``path_terms_train``): with ``trajectory_generator`` the path
  terms (clearance with ``clearance_moves: path``, pace, reach) read a second pass of the
  trajectory generator on the same latents from the condition with the scene feature detached
  (``SGMModule.own_path``): their gradient trains that generator's own weights and stops before
  the scene encoder and the bird's-eye CNN, which the pose generator and the critics read too.
  A probe (docs/results/scene_probes.md, round 9): bodies and collisions both got worse.
* **pace** (``pace``): the 1-D Wasserstein distance between the generated motions' mean root
  speeds along the floor and the real ones' of the same windows (sorted, averaged absolute
  difference): the clearance hinge is cheapest to meet by walking less, and the trajectory
  critic is too weak a voice to keep the data's pace on its own.
* **reach** (``reach``): the same distance between the generated and real net displacements
  along the floor (start root to the last frame's root): a path can keep the data's speed and
  still go nowhere by turning back (round 7: speed 0.39 m/s as the data's, displacement 0.46 m
  against 0.82).
* **jitter** (``jitter_gap``): per joint and frame, the 1-D distance between the generated and
  the real motions' acceleration magnitudes (m/s^2, ``sgm.metrics.motion_stats.acceleration``
  of the root-relative joints, whose mean is the ``jitter`` statistic; frame 0 the initial
  pose), averaged over joints and frames. Not a smoothing prior: the data's own shake is the
  target, and each frame is matched on its own, so that a pop at the start (the generated first
  frame jumps from the initial pose: ~20x the data's acceleration there, round 27) is not paid
  for by a stiller walk later, which matching each motion's mean did. Round 24: with the
  per-frame pose critic (it reads single poses, so it cannot see a shake) the wrists shook 1.5x
  the data's as the scene schedule moved the motion.
* **floor**: the lowest joint of each frame should sit ``[low, high]`` metres above the floor
  (the data's ankles: 0.073-0.088 m for 98 % of the synthetic benchmark's frames);
  ``relu(low - h_min) + relu(h_min - high)`` averaged over frames: below the floor and floating
  both cost.
* **skating**: an ankle lower than ``height`` above the floor is in contact (a soft step of
  1 cm width, so the weight is differentiable); ``contact * relu(|v_h| - speed)`` averaged over
  both ankles and frames, v_h the ankle's velocity along the floor. Zero for a foot that is
  planted or in the air; a sliding foot in contact costs its excess speed.
* **bird's-eye input** (``BevInput``, ``bev_patch``): the obstacle field at one height around
  the start root, in the floor's axes, read by a small CNN whose output is added to the scene
  feature (zero-initialised: the model starts as the paper's), so that the generators and the
  critics that read the feature know where the obstacles are.
* **scene negatives** (``turned_negatives``): a share of the scene critics' (projection,
  context) fake rows is replaced by *real* motions of the same windows turned about the vertical
  through the start root by a yaw of at least ``negatives_min_yaw`` degrees (negative data
  augmentation, Sinha et al., ICLR 2021). A turned real path has real speed, turning and body
  motion, so the only way to score it below the real one is to read where it goes in the scene
  (into a box, a wall, out of the view): the critics are taught what the paper's critics are
  meant to learn, and the generator step, which is unchanged, is judged by them.
* **ground frame** (``ground_velocities``): the trajectory generator's three outputs become the
  velocity along the floor's two horizontal axes and, scaled by ``vertical_scale``, along its
  normal, so that a path stays level unless it climbs on purpose; with ``ground_heading``
  (``heading_basis``) the two horizontal axes turn with the initial pose, forward and left of it,
  and so does the bird's-eye patch: the generator's easiest path is then the forward walk the
  data shows, where in the camera's axes it has to learn the heading from the pose (it did not:
  ``sgm.metrics.heading``).

Windows whose floor is unknown (NaN: no scene geometry) are left out of the terms (and keep
the camera-frame velocities).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.data.ground import BevSpec
from sgm.metrics.heading import body_facing, horizontal
from sgm.metrics.motion_stats import acceleration
from sgm.metrics.reference_rows import estimate_up, rotate
from sgm.models.critics import Motion
from sgm.skeleton import JointSet

__all__ = ["BevInput", "bev_patch", "check_path_terms_train", "clearance", "floor_contact", "floor_speeds",
           "foot_skating", "ground_velocities", "heading_basis", "heights", "jitter_gap", "pace", "reach", "turned_negatives"]


def heights(X: Tensor, floor: Tensor) -> Tensor:
    """Heights (m) above the floor of camera-frame joints X (N, T, J, 3), floors (N, 4)."""
    return (X * floor[:, None, None, :3]).sum(-1) + floor[:, None, None, 3]


def _known(floor: Tensor) -> Tensor:
    return torch.isfinite(floor).all(-1)


def field_distance(X: Tensor, floor: Tensor, basis: Tensor, field: Tensor, origin: Tensor, spec: BevSpec,
                   radius: float) -> Tensor:
    """(N, T, J) distance (m) of each joint to the nearest obstacle at its height minus
    ``radius`` (trilinear in the (levels, size, size) field of its window)."""
    N, T, J, _ = X.shape
    G, c, K = spec.size, spec.cell, spec.levels
    ab = torch.einsum("ntjc,nkc->ntjk", X, basis[:, :2]) - origin[:, None, None, :]
    z = heights(X, floor) - radius
    # align_corners=True: -1 and 1 are the centres of the first and last cells / levels
    gx = (ab[..., 0] - c / 2) / (c * (G - 1)) * 2 - 1
    gy = (ab[..., 1] - c / 2) / (c * (G - 1)) * 2 - 1
    gz = z / (spec.dz * (K - 1)) * 2 - 1
    grid = torch.stack([gx, gy, gz], -1).view(N, 1, T, J, 3)
    d = F.grid_sample(field[:, None].to(X.dtype), grid, mode="bilinear", padding_mode="border", align_corners=True)
    return d.view(N, T, J)


def clearance(X: Tensor, batch: dict[str, Tensor], spec: BevSpec, margin: float, radius: float) -> Tensor:
    """Mean over joints and frames of ``relu(margin - d)`` (0 without a known floor)."""
    ok = _known(batch["floor"])
    if not ok.any():
        return X.sum() * 0.0
    d = field_distance(X[ok], batch["floor"][ok], batch["ground"][ok], batch["bev"][ok], batch["bev_origin"][ok],
                       spec, radius)
    return F.relu(float(margin) - d).mean()


def floor_contact(X: Tensor, floor: Tensor, low: float, high: float) -> Tensor:
    """Mean over frames of ``relu(low - h_min) + relu(h_min - high)``, h_min the lowest joint's
    height (0 without a known floor)."""
    ok = _known(floor)
    if not ok.any():
        return X.sum() * 0.0
    h = heights(X[ok], floor[ok]).min(-1).values
    return (F.relu(float(low) - h) + F.relu(h - float(high))).mean()


def foot_skating(X: Tensor, floor: Tensor, feet: list[int], fps: float, height: float, speed: float,
                 width: float = 0.01) -> Tensor:
    """Mean over the ``feet`` joints and frame steps of ``contact * relu(|v_h| - speed)`` (see the
    module docstring; 0 without a known floor). X (N, T, J, 3) camera-frame joints, floors (N, 4)."""
    ok = _known(floor)
    if not ok.any() or X.shape[1] < 2:
        return X.sum() * 0.0
    A, fl = X[ok][:, :, feet], floor[ok]
    n = fl[:, None, None, :3]
    v = (A[:, 1:] - A[:, :-1]) * float(fps)  # (n, T-1, F, 3)
    vh = horizontal(v, n)
    s = torch.sqrt((vh * vh).sum(-1) + 1e-8)  # smooth at 0: a planted foot has a finite gradient
    h = heights(A, fl)
    contact = torch.sigmoid((float(height) - 0.5 * (h[:, 1:] + h[:, :-1])) / float(width))
    return (contact * F.relu(s - float(speed))).mean()


def floor_speeds(traj: Tensor, floor: Tensor, fps: float) -> Tensor:
    """(N,) mean speed (m/s) along the floor of root paths ``traj`` (N, T, 3), floors (N, 4)."""
    v = (traj[:, 1:] - traj[:, :-1]) * float(fps)
    n = floor[:, None, :3]
    vh = horizontal(v, n)
    return torch.sqrt((vh * vh).sum(-1) + 1e-8).mean(-1)


def floor_reach(traj: Tensor, floor: Tensor) -> Tensor:
    """(N,) distance (m) along the floor from the start root to the last frame's root of root
    paths ``traj`` (N, T, 3; relative to the start root), floors (N, 4)."""
    d = traj[:, -1]
    n = floor[:, :3]
    dh = horizontal(d, n)
    return torch.sqrt((dh * dh).sum(-1) + 1e-8)


def _w1(f: Tensor, r: Tensor, dim: int = -1) -> Tensor:
    """1-D Wasserstein-1 distance between two equal-size samples along ``dim`` (one per position of
    the other axes): sorted, paired, mean |diff| over all of them."""
    return (f.sort(dim).values - r.sort(dim).values).abs().mean()


def pace(fake_traj: Tensor, real_traj: Tensor, floor: Tensor, fps: float) -> Tensor:
    """1-D Wasserstein-1 distance (m/s) between the mean floor speeds of ``fake_traj`` (N, T, 3)
    and ``real_traj`` (N, T, 3, the same windows' real paths, one per fake row), over the rows
    whose floor is known (0 without any)."""
    ok = _known(floor)
    if not ok.any() or fake_traj.shape[1] < 2:
        return fake_traj.sum() * 0.0
    return _w1(floor_speeds(fake_traj[ok], floor[ok], fps), floor_speeds(real_traj[ok].to(fake_traj.dtype), floor[ok], fps))


def jitter_gap(fake_poses: Tensor, real_poses: Tensor, fps: float) -> Tensor:
    """Per joint and frame, the 1-D Wasserstein-1 distance (m/s^2) between the acceleration
    magnitudes of ``fake_poses`` (N, T, J, 3, root-relative) and ``real_poses`` (N, T, J, 3, the
    same windows' real ones, one per fake row) over the N motions, averaged over frames and
    joints (0 for fewer than 3 frames)."""
    if fake_poses.shape[1] < 3:
        return fake_poses.sum() * 0.0
    f = acceleration(fake_poses, fps)  # (N, T - 2, J)
    r = acceleration(real_poses.to(fake_poses.dtype), fps)
    return _w1(f, r, dim=0)


def reach(fake_traj: Tensor, real_traj: Tensor, floor: Tensor) -> Tensor:
    """1-D Wasserstein-1 distance (m) between the net floor displacements (``floor_reach``) of
    ``fake_traj`` and ``real_traj`` (as for ``pace``), over the rows whose floor is known."""
    ok = _known(floor)
    if not ok.any():
        return fake_traj.sum() * 0.0
    return _w1(floor_reach(fake_traj[ok], floor[ok]), floor_reach(real_traj[ok].to(fake_traj.dtype), floor[ok]))


def check_path_terms_train(scene_terms: dict, trajectory_generator: bool) -> None:
    """ValueError (one line) unless ``path_terms_train`` is ``all`` or ``trajectory_generator``
    and, for the latter, the model has a trajectory generator of its own
    (``trajectory_generator``) and the clearance hinge, if on, moves the path only."""
    own = scene_terms.get("path_terms_train", "all")
    if own not in ("all", "trajectory_generator"):
        raise ValueError(f"model.scene_terms.path_terms_train: expected all or trajectory_generator, got {own!r}")
    if own == "all":
        return
    if not trajectory_generator:
        raise ValueError("model.scene_terms.path_terms_train=trajectory_generator needs a trajectory generator of "
                         "its own (model.arch=sgm with ablation.separate=true)")
    if float(scene_terms.get("clearance_weight") or 0.0) > 0 and scene_terms.get("clearance_moves", "all") != "path":
        raise ValueError("model.scene_terms.path_terms_train=trajectory_generator trains the path only: the clearance "
                         f"hinge needs clearance_moves=path (got {scene_terms.get('clearance_moves', 'all')!r})")


def turned_negatives(real: Motion, floor: Tensor, joint_set: str, min_yaw_deg: float,
                     generator: torch.Generator) -> Motion:
    """``real`` turned about the vertical through its start root by a yaw of random sign and
    magnitude uniform in [min_yaw_deg, 180] degrees. The vertical is the floor normal
    (``floor`` (N, 4)); where the floor is unknown (NaN), the body's ankles -> neck direction
    averaged over the frames (``sgm.metrics.reference_rows.estimate_up``). Heights above the
    floor, speeds and the poses' shapes are those of ``real``."""
    N = real.traj.shape[0]
    known = _known(floor)
    up = torch.nan_to_num(floor[:, :3]).to(real.traj.dtype)
    if not bool(known.all()):
        est = estimate_up(real.poses, joint_set).to(real.traj)
        up = torch.where(known[:, None], up, est)
    up = up / up.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    dev = generator.device
    lo = torch.pi * float(min_yaw_deg) / 180.0
    mag = lo + (torch.pi - lo) * torch.rand(N, generator=generator, device=dev)
    sign = torch.randint(0, 2, (N,), generator=generator, device=dev) * 2 - 1
    th = (sign * mag).to(device=real.traj.device, dtype=real.traj.dtype)
    return Motion(*(rotate(x, up, th) for x in real))


def ground_velocities(v: Tensor, basis: Tensor, vertical_scale: float) -> Tensor:
    """Generator outputs (N, T, 3) read in the gravity-aligned frame (rows e1, e2, n of
    ``basis`` (N, 3, 3)) -> camera-frame velocities; windows with an unknown floor (NaN basis)
    keep their camera-frame outputs."""
    scale = v.new_tensor([1.0, 1.0, float(vertical_scale)])
    ok = torch.isfinite(basis).all(-1).all(-1)
    rotated = torch.einsum("ntk,nkc->ntc", v * scale, torch.nan_to_num(basis))
    return torch.where(ok[:, None, None], rotated, v)


def heading_basis(ground: Tensor, init_pose: Tensor, joint_set: JointSet) -> Tensor:
    """(B, 3, 3) the ground frames ``ground`` (rows e1, e2, n) turned about n so that e1 is the
    way the initial poses (B, J, 3) face (``sgm.metrics.heading.body_facing``), e2 = n x e1:
    a generator that reads its velocities in this frame walks forwards by default, as people do.
    Windows whose facing is undefined keep their ground frame; unknown floors (NaN) stay NaN."""
    n = ground[:, 2]
    f = body_facing(init_pose, torch.nan_to_num(n), joint_set)
    ok = torch.isfinite(f).all(-1) & torch.isfinite(ground).all(-1).all(-1)
    turned = torch.stack([f, torch.linalg.cross(n, f, dim=-1), n], dim=1)
    return torch.where(ok[:, None, None], turned, ground)


def bev_patch(batch: dict[str, Tensor], spec: BevSpec, size: int, span: float, height: float,
              axes: Tensor | None = None) -> Tensor:
    """(B, 1, size, size) the obstacle field (m, clipped at 1) at ``height`` metres, on a square
    of side 2 ``span`` centred on the start root, rows along e2 and columns along e1; 1 (free)
    for windows whose floor is unknown. ``axes`` (B, 3, 3): sample along these frames' first two
    rows instead of the ground frame's (``heading_basis``: the patch turns with the body)."""
    B = batch["start_root"].shape[0]
    ok = _known(batch["floor"])
    out = torch.ones(B, 1, size, size, dtype=batch["start_root"].dtype, device=batch["start_root"].device)
    if not ok.any():
        return out
    root, basis = batch["start_root"][ok], batch["ground"][ok]
    along = basis if axes is None else axes[ok].to(basis)
    n, d = basis[:, 2], batch["floor"][ok, 3]
    r = torch.linspace(-span, span, size, device=root.device, dtype=root.dtype)
    ab = torch.stack(torch.meshgrid(r, r, indexing="xy"), -1)  # (size, size, 2) offsets along the two axes
    # points at the given height above the floor under the start root:
    # X = (root - (root . n) n) + a u1 + b u2 + (height - d) n
    flat = horizontal(root, n)
    X = (flat[:, None, None, :] + ab[None, ..., :1] * along[:, None, None, 0] + ab[None, ..., 1:] * along[:, None, None, 1]
         + (height + spec.dz / 2 - d)[:, None, None, None] * n[:, None, None, :])
    dist = field_distance(X, batch["floor"][ok], basis, batch["bev"][ok], batch["bev_origin"][ok], spec, spec.dz / 2)
    out[ok] = dist.clamp(max=1.0)[:, None]
    return out


class BevInput(nn.Module):
    """patch (B, 1, P, P) -> (B, feat_dim): two stride-2 convolutions and a zero-initialised
    linear layer (the scene feature is unchanged at the start of training)."""

    def __init__(self, feat_dim: int, size: int = 32, width: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(1, width // 2, 3, 2, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(width // 2, width, 3, 2, 1), nn.LeakyReLU(0.2), nn.Flatten())
        n = width * ((size + 3) // 4) ** 2
        self.out = nn.Linear(n, feat_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, patch: Tensor) -> Tensor:
        return self.out(self.net(1.0 - patch))  # 1 - d: near obstacles light up, free space is 0
