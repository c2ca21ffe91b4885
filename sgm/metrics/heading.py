"""Which way a body faces, and whether it walks that way.

A person walks forward: in the synthetic benchmark 92 % of the validation windows that move start
within 45 degrees of the way the initial pose faces, and the median angle between the body's
facing and its root velocity is 0. A generator that draws its path without reading the initial
pose's heading walks sideways and backwards as often as forwards, which Motion FID charges (its
frame features hold the root-relative pose beside the root velocity) but no other metric names.

* ``body_facing``: the horizontal forward direction of poses, ``(left_hip - right_hip) x up``
  projected on the floor plane (a right-handed camera frame, ``up`` the floor normal);
* ``starts_forward``: per motion, whether its first steps go the way its first pose faces (sgm-eval's
  "starts forwards" column, ``sgm.metrics.motion_quality``);
* ``heading_alignment``: the share of moving windows that start forwards, and the median angle
  between facing and walking direction over the moving frames.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from sgm.skeleton import JointSet

__all__ = ["START_FRAMES", "START_MIN_M", "MOVING_MIN_M_S", "body_facing", "heading_alignment", "horizontal",
           "starts_forward"]

START_FRAMES = 16    # the start's direction: the root's displacement over this many frames ...
START_MIN_M = 0.15   # ... along the floor, for windows that move at least this far in them
MOVING_MIN_M_S = 0.2  # frames whose root moves at least this fast (m/s) along the floor have a walking direction


def horizontal(v: Tensor, up: Tensor) -> Tensor:
    """The component of vectors ``v`` (..., 3) in the plane normal to the unit vectors ``up``
    (broadcast against ``v``): along the floor."""
    return v - (v * up).sum(-1, keepdim=True) * up


def body_facing(poses: Tensor, up: Tensor, joint_set: JointSet) -> Tensor:
    """Unit horizontal forward directions (..., 3) of poses (..., J, 3), absolute or
    root-relative; ``up`` (..., 3) unit floor normals broadcast against the poses' leading dims.
    NaN where the hips are vertical above each other (no horizontal left-right axis)."""
    left = poses[..., joint_set.index("left_hip"), :]
    right = poses[..., joint_set.index("right_hip"), :]
    f = horizontal(torch.linalg.cross(left - right, up.expand_as(left), dim=-1), up)
    n = f.norm(dim=-1, keepdim=True)
    return torch.where(n > 1e-6, f / n.clamp(min=1e-12), torch.full_like(f, float("nan")))


def _angle(u: Tensor, v: Tensor) -> Tensor:
    """Unsigned angles (radians) between unit vectors."""
    return torch.arccos((u * v).sum(-1).clamp(-1.0, 1.0))


def starts_forward(motions: Tensor, up: Tensor, joint_set: JointSet) -> Tensor:
    """(N,) float64 per motion (N, T, J, 3): 1 when the root's displacement along the floor over
    the first ``START_FRAMES`` frames lies within 45 degrees of the way the first frame's pose
    faces, 0 when not, NaN when the root moves less than ``START_MIN_M`` in them (no direction),
    the facing is undefined or the floor is unknown (``up`` (N, 3) NaN)."""
    m, up = motions.double(), up.double()
    root = m[:, :, joint_set.root]
    k = min(START_FRAMES, m.shape[1] - 1)
    d = horizontal(root[:, k] - root[:, 0], up)
    f0 = body_facing(m[:, 0], up, joint_set)
    n = d.norm(dim=-1)
    go = (n >= START_MIN_M) & torch.isfinite(f0).all(-1)
    fwd = (_angle(f0, d / n[:, None].clamp(min=1e-12)) <= math.pi / 4).double()
    return torch.where(go, fwd, torch.full_like(fwd, float("nan")))


def heading_alignment(motions: Tensor, up: Tensor, joint_set: JointSet, fps: float) -> dict[str, float]:
    """``start_forward``: the share of the motions (N, T, J, 3) that start forwards
    (``starts_forward``) among those that move (NaN if none does); ``facing_offset_deg``: the
    median angle between the body's facing and the root's horizontal velocity (central
    differences) over the frames faster than ``MOVING_MIN_M_S``; ``start_windows`` /
    ``moving_frames``: the counts."""
    m, up = motions.double(), up.double()
    sf = starts_forward(m, up, joint_set)
    go = torch.isfinite(sf)
    root = m[:, :, joint_set.root]
    u = up[:, None].expand(-1, m.shape[1] - 2, -1)
    v = horizontal((root[:, 2:] - root[:, :-2]) * (fps / 2.0), u)
    f = body_facing(m[:, 1:-1], u, joint_set)
    moving = (v.norm(dim=-1) >= MOVING_MIN_M_S) & torch.isfinite(f).all(-1)
    off = _angle(f[moving], v[moving] / v[moving].norm(dim=-1, keepdim=True))
    return {"start_forward": float(sf[go].mean()) if bool(go.any()) else float("nan"),
            "facing_offset_deg": math.degrees(float(off.median())) if len(off) else float("nan"),
            "start_windows": int(go.sum()), "moving_frames": int(moving.sum())}
