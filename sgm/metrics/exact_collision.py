"""Exact collisions of bone capsules with the stored scene boxes and walls (synthetic benchmark).

Geometry (the test of ``tests/test_synth.py``, which the benchmark's ground truth passes):
every bone ``a -> b`` is a capsule of radius r (default 45 mm: the points within r of the
segment, i.e. the bone cylinder with rounded caps). A motion

* **enters a box** when, at some frame, some bone segment comes *strictly* closer than r to a
  furniture box (exact segment-to-axis-aligned-box distance, ``segment_box_distance``);
* **leaves the room** when some joint comes closer than r to a wall, i.e. its world x or y is
  outside ``[r, L - r]`` (the capsule's extreme x and y are at its end points; floor and
  ceiling are not walls: see ``sgm.metrics.motion_quality.below_floor`` for the floor).

Motions are camera-frame joints (N, T, J, 3); each is mapped to the world frame with the inverse
of its window's ``world2cam`` (``sgm.metrics.scene_geometry``), where the room is
``[0, Lx] x [0, Ly] x [0, Lz]`` and boxes are axis-aligned. Motions whose window has no stored
geometry (real datasets) get NaN.

Exact segment-box distance: along the segment ``p(s) = a + s (b - a)``, ``s in [0, 1]``, the
squared distance to the box is ``sum_k max(lo_k - p_k, 0, p_k - hi_k)^2``: convex and, between
the (at most 6) values of s where a coordinate crosses a face plane, one quadratic. Its minimum
over ``[0, 1]`` is therefore at 0, at 1, at a crossing, or at the clipped stationary point of
the quadratic on one of the <= 7 pieces; ``segment_box_distance`` evaluates all of them.

Speed: a motion-level bounding-box test first keeps only (motion, box) pairs that can touch,
then a per-segment bounding-box test, then the exact distance for the few segments left (the
ground truth keeps >= 5 cm clearance, so few survive).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sgm.metrics.scene_geometry import WindowGeometry, to_world
from sgm.skeleton import get_joint_set

__all__ = ["BONE_RADIUS_M", "segment_box_distance", "exact_collisions", "summarise_collisions"]

#: Default bone capsule radius (m): the benchmark's guarantee (tests/test_synth.py).
BONE_RADIUS_M = 0.045


def _sq_box_dist(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    e = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return (e * e).sum(-1)


def segment_box_distance(a, b, box) -> np.ndarray:
    """Exact Euclidean distance between segments ``a -> b`` (..., 3) and axis-aligned boxes
    ``[xmin, ymin, zmin, xmax, ymax, zmax]`` (..., 6), broadcast together; 0 when they meet."""
    a, b, box = (np.asarray(x, dtype=np.float64) for x in (a, b, box))
    lo, hi = box[..., :3], box[..., 3:]
    a, b, lo, hi = np.broadcast_arrays(a, b, lo, hi)
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.concatenate([(lo - a) / d, (hi - a) / d], axis=-1)  # (..., 6)
    cross = np.clip(np.nan_to_num(cross, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    zeros = np.zeros(a.shape[:-1] + (1,))
    knots = np.sort(np.concatenate([zeros, zeros + 1.0, cross], axis=-1), axis=-1)  # (..., 8)
    s0, s1 = knots[..., :-1], knots[..., 1:]  # the 7 pieces
    mid = 0.5 * (s0 + s1)
    pm = a[..., None, :] + mid[..., None] * d[..., None, :]  # (..., 7, 3)
    lo_, hi_ = lo[..., None, :], hi[..., None, :]
    below, above = pm < lo_, pm > hi_
    c = np.where(below, a[..., None, :] - lo_, np.where(above, a[..., None, :] - hi_, 0.0))
    dd = np.where(below | above, d[..., None, :], 0.0)
    num, den = -(c * dd).sum(-1), (dd * dd).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        st = np.where(den > 0, num / den, mid)
    st = np.clip(st, s0, s1)
    s = np.concatenate([knots, st], axis=-1)  # (..., 15) candidate parameters
    p = a[..., None, :] + s[..., None] * d[..., None, :]
    return np.sqrt(_sq_box_dist(p, lo_, hi_).min(axis=-1))


def _box_hits(w: np.ndarray, boxes: np.ndarray, bones: np.ndarray, r: float, chunk: int) -> np.ndarray:
    """(N,) bool: does some bone capsule of motion n (world frame w (N, T, J, 3)) come closer
    than r to one of its boxes (N, M, 6, NaN-padded)?"""
    N = w.shape[0]
    hit = np.zeros(N, dtype=bool)
    if boxes.shape[1] == 0 or N == 0:
        return hit
    mn, mx = w.min(axis=(1, 2)), w.max(axis=(1, 2))  # (N, 3)
    with np.errstate(invalid="ignore"):
        near = ((boxes[..., :3] < mx[:, None] + r) & (boxes[..., 3:] > mn[:, None] - r)).all(-1)  # (N, M)
    pn, pm = np.nonzero(near)
    if len(pn) == 0:
        return hit
    TB = w.shape[1] * len(bones)
    step = max(1, chunk // TB)
    for i in range(0, len(pn), step):
        n, m = pn[i:i + step], pm[i:i + step]
        wn = w[n]
        a, b = wn[:, :, bones[:, 0]], wn[:, :, bones[:, 1]]  # (P, T, B, 3)
        bx = boxes[n, m][:, None, None, :]  # (P, 1, 1, 6)
        ok = (np.minimum(a, b) - r < bx[..., 3:]) & (np.maximum(a, b) + r > bx[..., :3])  # (P, T, B, 3)
        p, t, k = np.nonzero(ok.all(-1))
        if len(p) == 0:
            continue
        pa, pb, pbx = a[p, t, k], b[p, t, k], bx[p, 0, 0]
        # cheap first: an end point (a joint) within r of the box is a hit
        near_end = np.minimum(_sq_box_dist(pa, pbx[:, :3], pbx[:, 3:]), _sq_box_dist(pb, pbx[:, :3], pbx[:, 3:])) < r * r
        hit[n[p[near_end]]] = True
        rest = np.flatnonzero(~near_end & ~hit[n[p]])  # the exact test only where still undecided
        if len(rest):
            dist = segment_box_distance(pa[rest], pb[rest], pbx[rest])
            hit[n[p[rest][dist < r]]] = True
    return hit


def exact_collisions(motions, joint_set: str, geometry: WindowGeometry, radius_m: float = BONE_RADIUS_M,
                     chunk: int = 2_000_000) -> dict[str, Tensor]:
    """Per-motion exact collision flags (N,) float64 (1.0 / 0.0; NaN without stored geometry):
    ``box`` (a bone capsule enters a furniture box), ``walls`` (leaves the room), ``any``.

    motions: (N, T, J, 3) camera-frame joints (torch or numpy), one ``geometry`` row per motion
    (``WindowGeometry.from_dataset(...).repeat_interleave(K)`` for K samples per window).
    ``chunk``: segment-box pairs tested per step (memory knob only).
    """
    m = motions.detach().to("cpu", torch.float64) if isinstance(motions, Tensor) else torch.as_tensor(
        np.asarray(motions), dtype=torch.float64)
    if m.ndim != 4 or m.shape[-1] != 3:
        raise ValueError(f"motions must be (N, T, J, 3), got shape {tuple(m.shape)}")
    if len(geometry) != m.shape[0]:
        raise ValueError(f"{len(geometry)} geometry rows for {m.shape[0]} motions")
    r = float(radius_m)
    bones = get_joint_set(joint_set).bones
    N = m.shape[0]
    nan = torch.full((N,), float("nan"), dtype=torch.float64)
    out = {"box": nan.clone(), "walls": nan.clone(), "any": nan.clone()}
    has = geometry.has_geometry.numpy().astype(bool)
    if not has.any():
        return out
    sel = np.flatnonzero(has)
    w = to_world(m[sel], geometry.world2cam[sel]).numpy()  # (S, T, J, 3)
    room = geometry.room_size[sel].numpy()
    x, y = w[..., 0], w[..., 1]
    walls = ((x.min(axis=(1, 2)) < r) | (y.min(axis=(1, 2)) < r) | (x.max(axis=(1, 2)) > room[:, 0] - r)
             | (y.max(axis=(1, 2)) > room[:, 1] - r))
    box = _box_hits(w, geometry.boxes[sel].numpy(), bones, r, chunk)
    idx = torch.from_numpy(sel)
    out["box"][idx] = torch.from_numpy(box.astype(np.float64))
    out["walls"][idx] = torch.from_numpy(walls.astype(np.float64))
    out["any"][idx] = torch.from_numpy((box | walls).astype(np.float64))
    return out


def summarise_collisions(per_motion: dict[str, Tensor], below_floor: Tensor | None = None) -> dict | None:
    """Shares of colliding motions over the motions with geometry; None when none has any.
    ``below_floor``: the per-motion flags of ``sgm.metrics.motion_quality.below_floor``."""
    anyc = per_motion["any"]
    ok = torch.isfinite(anyc)
    n = int(ok.sum())
    if n == 0:
        return None
    out = {"rate": float(anyc[ok].mean()), "box_rate": float(per_motion["box"][ok].mean()),
           "walls_rate": float(per_motion["walls"][ok].mean()), "num_motions": n,
           "num_without_geometry": int((~ok).sum())}
    if below_floor is not None:
        bf = below_floor[torch.isfinite(below_floor)]
        out["below_floor"] = float(bf.mean()) if bf.numel() else None
    return out
