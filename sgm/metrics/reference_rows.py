"""Scene-agnostic reference motions built from the real test windows (rows beside GT).

Each row answers "how good is a model that ignores the scene image?" on the same windows:

* ``straight_walk``: the real condition pose (frame 0) translated along a straight horizontal
  line at the real window's mean horizontal root speed (path length in the floor plane over the
  L-1 steps, times fps / (L-1)), in a random horizontal direction;
* ``random_yaw``: the real motion turned by a random yaw (uniform in [-pi, pi)) about the
  vertical axis through the start root (the real path, pointed elsewhere);
* ``standing_still``: the condition pose held for every frame;
* ``frozen_limbs``: the real path with the condition pose carried along rigidly (the root moves
  as in the data, the limbs never do): what a model that learnt paths but not poses would draw.

"Horizontal" and "vertical" are with respect to the window's floor plane (camera-frame up
vector ``n`` of ``sgm.metrics.scene_geometry``); where no floor is known (real datasets) the up
vector is estimated from the real motion: the mean over frames of the direction from the
ankles' midpoint to the neck.

Randomness is a function of ``(seed, window id, row)`` only (``numpy.random.SeedSequence``), so
the rows do not depend on batching or on the order windows are visited.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sgm.skeleton import get_joint_set

__all__ = ["REFERENCE_ROWS", "REFERENCE_LABELS", "estimate_up", "reference_motions", "rotate"]

REFERENCE_ROWS = ("straight_walk", "random_yaw", "standing_still", "frozen_limbs")
REFERENCE_LABELS = {"straight_walk": "straight walk", "random_yaw": "random yaw", "standing_still": "standing still",
                    "frozen_limbs": "frozen limbs"}
_ROW_CODE = {k: i for i, k in enumerate(REFERENCE_ROWS)}


def _f64(x) -> Tensor:
    if isinstance(x, Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    return torch.from_numpy(np.array(x, dtype=np.float64))


def estimate_up(motions, joint_set: str) -> Tensor:
    """(N, 3) unit up vectors estimated from motions (N, T, J, 3): mean over frames of the
    direction from the ankles' midpoint to the neck."""
    js = get_joint_set(joint_set)
    m = _f64(motions)
    feet = m[:, :, [js.index("left_ankle"), js.index("right_ankle")]].mean(2)
    v = m[:, :, js.index("neck")] - feet
    v = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    u = v.mean(1)
    return u / u.norm(dim=-1, keepdim=True).clamp(min=1e-9)


def _plane_basis(up: Tensor) -> tuple[Tensor, Tensor]:
    """Two unit vectors (N, 3) spanning the plane orthogonal to up (N, 3), deterministic."""
    ref = torch.zeros_like(up)
    k = up.abs().argmin(dim=1)  # the axis least aligned with up
    ref[torch.arange(len(up)), k] = 1.0
    e1 = torch.linalg.cross(up, ref)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    return e1, torch.linalg.cross(up, e1)


def rotate(v: Tensor, axis: Tensor, angle: Tensor) -> Tensor:
    """Rodrigues: rotate v (N, ..., 3) about unit axes (N, 3) by angles (N,)."""
    shape = (v.shape[0],) + (1,) * (v.ndim - 2)
    k = axis.reshape(*shape, 3).expand_as(v)
    c, s = torch.cos(angle).reshape(*shape, 1), torch.sin(angle).reshape(*shape, 1)
    return v * c + torch.linalg.cross(k, v, dim=-1) * s + k * (k * v).sum(-1, keepdim=True) * (1 - c)


def _uniform(seed: int, window_ids, row: str) -> Tensor:
    return torch.tensor([np.random.default_rng([int(seed), int(w), _ROW_CODE[row]]).uniform(-np.pi, np.pi)
                         for w in window_ids], dtype=torch.float64)


def reference_motions(real_full, joint_set: str, fps: float, window_ids, seed: int = 0, up=None,
                      rows=REFERENCE_ROWS) -> dict[str, Tensor]:
    """Reference motions (N, L-1, J, 3) float64 for each row in ``rows``.

    real_full: (N, L, J, 3) the real windows' absolute camera-frame joints *including* the
    condition frame 0 (``poses + start_root + traj``); the references replace frames 1..L-1.
    window_ids: (N,) ints that key the randomness (dataset window indices); up: (N, 3) camera-
    frame up vectors (the floor normals; NaN rows or None: estimated from the real motion).
    """
    x = _f64(real_full)
    if x.ndim != 4 or x.shape[1] < 2 or x.shape[-1] != 3:
        raise ValueError(f"real_full must be (N, L >= 2, J, 3), got shape {tuple(x.shape)}")
    N, L = x.shape[:2]
    ids = [int(w) for w in (window_ids.tolist() if isinstance(window_ids, Tensor) else window_ids)]
    if len(ids) != N:
        raise ValueError(f"{len(ids)} window ids for {N} motions")
    est = estimate_up(x, joint_set)
    if up is None:
        u = est
    else:
        u = _f64(up).reshape(N, 3)
        bad = ~torch.isfinite(u).all(dim=1)
        u = torch.where(bad[:, None], est, u / u.norm(dim=-1, keepdim=True))
    js = get_joint_set(joint_set)
    root = x[:, :, js.root]  # (N, L, 3)
    r0 = root[:, 0]
    x0 = x[:, 0]  # (N, J, 3) the condition pose
    t = torch.arange(1, L, dtype=torch.float64)
    out: dict[str, Tensor] = {}
    for row in rows:
        if row == "straight_walk":
            step = root[:, 1:] - root[:, :-1]
            step = step - (step * u[:, None]).sum(-1, keepdim=True) * u[:, None]
            speed = step.norm(dim=-1).sum(1) * fps / (L - 1)  # (N,) m/s
            e1, e2 = _plane_basis(u)
            th = _uniform(seed, ids, row)
            d = torch.cos(th)[:, None] * e1 + torch.sin(th)[:, None] * e2  # (N, 3) horizontal unit
            shift = (speed[:, None, None] * t[None, :, None] / fps) * d[:, None, :]  # (N, L-1, 3)
            out[row] = x0[:, None] + shift[:, :, None, :]
        elif row == "random_yaw":
            th = _uniform(seed, ids, row)
            out[row] = r0[:, None, None] + rotate(x[:, 1:] - r0[:, None, None], u, th)
        elif row == "standing_still":
            out[row] = x0[:, None].expand(N, L - 1, *x0.shape[1:]).clone()
        elif row == "frozen_limbs":
            out[row] = (x0 - r0[:, None])[:, None] + root[:, 1:, None]
        else:
            raise ValueError(f"unknown reference row {row!r}; known: {REFERENCE_ROWS}")
    return out
