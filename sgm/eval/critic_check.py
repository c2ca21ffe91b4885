"""Can a trained critic see a collision? Each real window against itself turned into the scene.

For real training windows, the real motion is paired with the same motion turned by a random yaw
about its start root (``sgm.metrics.controls.turned``; about 40 % of the turned ones then enter a
box or a wall on the synthetic benchmark). Every critic of the checkpoint scores both under the
window's own condition (scene feature, initial pose, camera, predicted depth), and the check
reports the share of pairs where the real motion scores higher, over all pairs and separately
over the pairs whose turned motion collides and those whose does not. A critic that cannot tell
them apart (share near 0.5 on the colliding pairs) cannot teach the generator to avoid furniture.

``benchmarks/critic_sees_collisions.py`` runs it on a checkpoint and writes the result.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.metrics.controls import turned
from sgm.metrics.exact_collision import BONE_RADIUS_M, exact_collisions
from sgm.metrics.protocol import pick_windows
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.models.critics import Motion
from sgm.training.module import SGMModule, real_motion


def motion_from_absolute(joints: torch.Tensor, start_root: torch.Tensor, root: int) -> Motion:
    """(N, T, J, 3) absolute camera-frame joints -> the generator's convention (start-relative
    trajectory, its frame-to-frame velocities from the start, root-relative poses)."""
    traj = joints[:, :, root] - start_root[:, None]
    vel = torch.cat([traj[:, :1], traj[:, 1:] - traj[:, :-1]], dim=1)
    return Motion(vel, traj, joints - joints[:, :, root:root + 1])


@torch.no_grad()
def critic_check(model: SGMModule, ds: WindowDataset, windows: int = 256, seed: int = 0,
                 batch_size: int = 32, radius_m: float = BONE_RADIUS_M, true_depth: bool = False) -> dict[str, Any]:
    """Per critic (and the scene judge, where the model has one): the share of (real, turned)
    pairs where the real motion scores higher, over all pairs, the pairs whose turned motion
    collides and the others; with the counts.
    ``true_depth``: the critics read the window's stored depth map instead of the encoder's
    estimate (an oracle: is the estimate what hides the scene?)."""
    model.eval()
    js = model.js
    idx = pick_windows(len(ds), windows, torch.Generator().manual_seed(int(seed)))
    geom = WindowGeometry.from_dataset(ds, idx)
    scorers = dict(model.critics)
    if hasattr(model, "judge"):  # scene_terms.judge_weight: the scene judge is checked beside them
        scorers["judge"] = model.judge
    wins: dict[str, list[np.ndarray]] = {n: [] for n in scorers}
    collides: list[np.ndarray] = []
    for s in range(0, len(idx), batch_size):
        batch = collate_windows([ds[i] for i in idx[s:s + batch_size]])
        g = geom[list(range(s, s + len(idx[s:s + batch_size])))]
        real = real_motion(batch)
        absolute = real.poses + (batch["start_root"][:, None] + real.traj)[:, :, None]
        turn = turned(absolute, batch["start_root"], js.name, idx[s:s + batch_size], seed, up=g.floor[:, :3]).float()
        col = exact_collisions(turn, js.name, g, radius_m=radius_m)["any"]
        collides.append(col.numpy())
        fake = motion_from_absolute(turn, batch["start_root"].float(), js.root)
        enc = model.encoder(batch["rgb"])
        cond = model._context(batch, model.scene_feature(enc.feature, batch), batch["depth"] if true_depth else enc.depth)
        for name, D in scorers.items():
            wins[name].append((D.score(real, cond) > D.score(fake, cond)).float().numpy())
    c = np.concatenate(collides) if collides else np.zeros(0)
    hit = c == 1.0
    free = c == 0.0
    out: dict[str, Any] = {"windows": len(idx), "turned_colliding": int(hit.sum()), "turned_free": int(free.sum()),
                           "seed": int(seed), "critics": {}}
    for name, parts in wins.items():
        w = np.concatenate(parts)
        out["critics"][name] = {"real_higher": float(w.mean()) if len(w) else float("nan"),
                                "real_higher_colliding": float(w[hit].mean()) if hit.any() else float("nan"),
                                "real_higher_free": float(w[free].mean()) if free.any() else float("nan")}
    return out
