"""Simple, model-free statistics of motions: speed, turning, bone lengths, jitter.

Used as a cheap learning signal (generated vs real windows) during validation and as the
"evidence that it learns" before Motion FID is available. Motions are (B, T, J, 3) in metres,
camera frame; ``fps`` converts per-frame quantities to per-second ones.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sgm.skeleton import get_joint_set

STAT_KEYS = ("speed", "speed_std", "turn_rate", "displacement", "bone_len", "bone_len_std", "jitter")


def acceleration(x: Tensor, fps: float) -> Tensor:
    """|second difference| (m/s^2) of positions ``x`` (B, T, ...,  3) along time: (B, T - 2, ...).
    Its mean over root-relative joints is the ``jitter`` statistic."""
    return (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]).norm(dim=-1) * fps ** 2


def motion_statistics(motions: Tensor, joint_set: str, fps: float) -> dict[str, Tensor]:
    """Per-motion statistics (each (B,)): mean root speed (m/s), its std over time, mean turning
    rate (rad/s, frames moving faster than 0.3 m/s), final displacement (m), mean bone length
    (m), mean within-motion bone-length std (m; 0 for a rigid skeleton), mean joint jitter
    (|second difference| of root-relative joints, m/s^2)."""
    js = get_joint_set(joint_set)
    m = motions.double()
    root = m[:, :, js.root]
    v = (root[:, 1:] - root[:, :-1]) * fps
    speed = v.norm(dim=-1)
    cos = torch.nn.functional.cosine_similarity(v[:, 1:], v[:, :-1], dim=-1).clamp(-1, 1)
    moving = (speed[:, 1:] > 0.3) & (speed[:, :-1] > 0.3)
    ang = torch.acos(cos) * fps
    turn = (ang * moving).sum(1) / moving.sum(1).clamp(min=1)
    b = torch.as_tensor(js.bones, device=m.device)
    lengths = (m[:, :, b[:, 1]] - m[:, :, b[:, 0]]).norm(dim=-1)  # (B, T, nb)
    acc = acceleration(m - root[:, :, None], fps).mean(dim=(1, 2))
    return {
        "speed": speed.mean(1), "speed_std": speed.std(1), "turn_rate": turn,
        "displacement": (root[:, -1] - root[:, 0]).norm(dim=-1), "bone_len": lengths.mean(dim=(1, 2)),
        "bone_len_std": lengths.std(dim=1).mean(1), "jitter": acc,
    }


def compare_statistics(fake: dict[str, Tensor], real: dict[str, Tensor]) -> dict[str, float]:
    """|mean_fake - mean_real| / mean_real per statistic (relative gap), plus the raw means."""
    out: dict[str, float] = {}
    for k in STAT_KEYS:
        f, r = float(fake[k].mean()), float(real[k].mean())
        out[f"fake_{k}"], out[f"real_{k}"] = f, r
        out[f"gap_{k}"] = abs(f - r) / max(abs(r), 1e-6) if k != "bone_len_std" else abs(f - r)
    return out
