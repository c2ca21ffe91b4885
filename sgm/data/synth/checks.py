"""Exact-geometry checks of synthetic motions: bone clearance to boxes and walls, the floor.

Bones are sampled every ``spacing`` metres. The distance from a point to a box is
1-Lipschitz along the bone, so the true minimum distance of the bone segment is at least the
sampled minimum minus ``spacing / 2``: a sampled minimum >= r + spacing / 2 proves that the
capsule (and so the finite cylinder) of radius r around the bone stays out of every box.
"""

from __future__ import annotations

import numpy as np

from sgm.data.format import SceneGeometry
from sgm.skeleton import get_joint_set


def bone_samples(joints: np.ndarray, bones: np.ndarray, spacing: float) -> np.ndarray:
    """Points along every bone (T, P, 3), P = sum over bones of samples per bone."""
    lengths = np.linalg.norm(joints[:, bones[:, 1]] - joints[:, bones[:, 0]], axis=-1).max(axis=0)
    pts = []
    for (a, b), L in zip(bones, lengths):
        n = max(2, int(np.ceil(L / spacing)) + 1)
        s = np.linspace(0.0, 1.0, n)[None, :, None]
        pts.append(joints[:, a, None] + s * (joints[:, b, None] - joints[:, a, None]))
    return np.concatenate(pts, axis=1)


def point_box_distance(pts: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Euclidean distance from points (..., 3) to an axis-aligned box (0 inside)."""
    d = np.maximum(np.maximum(box[:3] - pts, pts - box[3:]), 0.0)
    return np.linalg.norm(d, axis=-1)


def min_clearance(joints: np.ndarray, geom: SceneGeometry, joint_set: str = "GTA19",
                  spacing: float = 0.01) -> dict[str, float]:
    """Minimum sampled distance of all bones to boxes and walls, and the lowest joint height.

    ``boxes`` and ``walls`` are lower bounds on the exact capsule clearance after subtracting
    ``spacing / 2`` (see the module docstring).
    """
    bones = get_joint_set(joint_set).bones
    pts = bone_samples(np.asarray(joints, dtype=np.float64), bones, spacing).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    box_min = np.inf
    for b in geom.boxes:
        # skip boxes that cannot come within 0.5 m of the motion
        if (b[:3] > hi + 0.5).any() or (b[3:] < lo - 0.5).any():
            continue
        box_min = min(box_min, float(point_box_distance(pts, b).min()))
    lx, ly, lz = geom.room_size
    wall_min = float(np.min([pts[:, 0].min(), lx - pts[:, 0].max(), pts[:, 1].min(), ly - pts[:, 1].max()]))
    return {"boxes": box_min - spacing / 2, "walls": wall_min, "lowest_joint_z": float(joints[..., 2].min())}
