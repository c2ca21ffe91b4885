"""Controls that show whether a model uses the scene at all (issue: scene-aware motions).

Beside the scene-agnostic reference rows (``sgm.metrics.reference_rows``, built from the real
motions), two rows are built from the *model's own* samples of the same windows:

* ``turned``: each sample turned by a random yaw about the vertical axis through its start root
  (the floor normal of the window; estimated from the motion where no floor is stored). A model
  that walks around what it sees collides more once its paths point elsewhere;
* ``other_view``: the samples of the same windows with the same latents and initial poses, but
  conditioned on another view's image (a window of another scene of the split, or of another
  sequence where the split has one scene). A model that reads the image collides more when it
  is given the wrong one.

A scene-agnostic model scores the same on its rows and on both controls. Randomness (the yaw,
the partner window) is a function of ``(seed, window, sample)`` only.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sgm.metrics.reference_rows import estimate_up, rotate

__all__ = ["CONTROLS", "CONTROL_LABELS", "SCENE_INPUTS", "turned", "other_view_partners", "with_scene_of"]

#: What a window's scene is to a model: the condition crop and, for a model with the bird's-eye
#: input (model.scene_terms.bev_input), the obstacle field. The other-view control swaps these
#: and keeps everything else (initial pose, start root, floor, latents).
SCENE_INPUTS = ("rgb", "bev", "bev_origin")


def with_scene_of(batch: dict, partner: dict) -> dict:
    """``batch`` with the scene inputs (SCENE_INPUTS) of ``partner``, a batch of as many windows."""
    return dict(batch, **{k: partner[k] for k in SCENE_INPUTS if k in batch and k in partner})

CONTROLS = ("turned", "other_view")
CONTROL_LABELS = {"turned": "model turned by a random yaw (control)",
                  "other_view": "model given another view's image (control)"}
_TURN_CODE = 7  # keeps the yaws apart from the reference rows' draws of the same windows


def turned(motions: Tensor, start_root: Tensor, joint_set: str, window_ids, seed: int, up: Tensor | None = None,
           per_window: int = 1, angles: Tensor | None = None) -> Tensor:
    """The motions (N, T, J, 3) turned about the vertical through ``start_root`` (N, 3) by a
    uniform random yaw in [-pi, pi). ``up`` (N, 3): floor normals (NaN rows or None: estimated
    from the motion); ``window_ids`` (N // per_window,) key the draws with the sample's number
    within its window (rows are grouped per window, ``per_window`` samples each); ``angles`` (N,)
    radians replace the draws. float64."""
    m = motions.detach().to(dtype=torch.float64, device="cpu")
    N = m.shape[0]
    ids = [int(w) for w in (window_ids.tolist() if isinstance(window_ids, Tensor) else window_ids)]
    if len(ids) * per_window != N:
        raise ValueError(f"{len(ids)} window ids x {per_window} samples for {N} motions")
    est = estimate_up(m, joint_set)
    if up is None:
        u = est
    else:
        u = up.detach().to(dtype=torch.float64, device="cpu").reshape(N, 3)
        bad = ~torch.isfinite(u).all(dim=1)
        u = torch.where(bad[:, None], est, u / u.norm(dim=-1, keepdim=True))
    if angles is None:
        th = torch.tensor([np.random.default_rng([int(seed), w, k, _TURN_CODE]).uniform(-np.pi, np.pi)
                           for w in ids for k in range(per_window)], dtype=torch.float64)
    else:
        th = torch.as_tensor(angles, dtype=torch.float64).reshape(N)
    r0 = start_root.detach().to(dtype=torch.float64, device="cpu").reshape(N, 1, 1, 3)
    return r0 + rotate(m - r0, u, th)


def other_view_partners(scenes: list[str], sequences: list[str], window_ids, seed: int) -> list[int]:
    """For each window (``scenes[i]``, ``sequences[i]`` of the candidate windows ``window_ids``,
    positions into those lists), the position of a partner window seen from another view: a
    window of another scene when the candidates hold several scenes, else of another sequence,
    else itself (a split of one sequence has no other view). Seeded per (seed, window)."""
    ids = list(window_ids)
    n = len(scenes)
    scene_arr, seq_arr = np.array(scenes), np.array(sequences)
    several_scenes = len(set(scenes)) > 1
    out = []
    for i in ids:
        other = scene_arr != scene_arr[i] if several_scenes else seq_arr != seq_arr[i]
        pool = np.flatnonzero(other)
        if len(pool) == 0:
            out.append(int(i))
            continue
        out.append(int(pool[np.random.default_rng([int(seed), int(i), _TURN_CODE + 1]).integers(len(pool))]))
    assert all(0 <= j < n for j in out)
    return out
