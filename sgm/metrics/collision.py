"""Non-collision ratio (paper Tables 1 and 4): scene points inside bone cylinders.

Geometry
--------
Every bone ``a -> b`` (parent joint -> child joint) of a frame is a *finite* cylinder of radius r
(flat caps, no hemispheres). For a scene point p, with ``s = (p - a).(b - a) / |b - a|^2``, p is
inside when ``0 <= s <= 1`` and ``|p - a - s (b - a)| < r`` (strict). A zero-length bone, or one
with a non-finite endpoint, contains no point. The per-frame count is the number of *distinct*
scene points inside the union of that frame's cylinders: a point inside two bones counts once.

Fast path
---------
``cylinder_point_counts`` cuts every bone into intervals of length ``h <= spacing * r_max`` and
takes their midpoints. A point inside a cylinder of radius ``r <= r_max`` lies within
``sqrt(r_max^2 + (h/2)^2)`` of one of them, so a dual KD-tree range search
(``scipy.spatial.cKDTree.sparse_distance_matrix``) between the midpoints and the scene points
(pruned first to the motions' bounding box grown by that radius) returns a superset of the
inside pairs. The exact test above is then applied to the candidates with the *same* float64
expression as ``dense_reference_counts``, so the counts are identical to the dense reference, and
several radii share one pass (search with the largest radius, exact test per radius).
``grouped_point_counts`` does the same for motions that each have a cloud of their own (one
depth map per window): the clouds are moved apart to disjoint slots for one shared search, and
the exact test reads the unmoved coordinates.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from scipy.spatial import cKDTree
from torchmetrics import Metric

from sgm.geometry import depth_to_points
from sgm.skeleton import JointSet, get_joint_set

__all__ = [
    "cylinder_point_counts",
    "grouped_point_counts",
    "dense_reference_counts",
    "NonCollisionRatio",
    "scene_points_from_depth",
    "resolve_bones",
]


# ----------------------------------------------------------------------------------- helpers
def _to_numpy(x, dtype=np.float64) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def resolve_bones(bones) -> np.ndarray:
    """A joint-set name, a ``JointSet`` or a (B, 2) array of (parent, child) -> (B, 2) int64."""
    if isinstance(bones, str):
        return get_joint_set(bones).bones
    if isinstance(bones, JointSet):
        return bones.bones
    b = np.asarray(_to_numpy(bones, np.int64))
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"bones must be (B, 2) (parent, child) pairs, got shape {b.shape}")
    return b


def _radii_array(radius) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(radius) == 0
    r = np.atleast_1d(np.asarray(radius, dtype=np.float64))
    if r.ndim != 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"radius must be a finite scalar or 1-D sequence, >= 0, got {radius!r}")
    return r, scalar


def _prepare(motions, points, bones):
    m = _to_numpy(motions)
    if m.ndim < 3 or m.shape[-1] != 3:
        raise ValueError(f"motions must be (..., T, J, 3), got shape {m.shape}")
    p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if not np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    b = resolve_bones(bones)
    if b.size and (b.min() < 0 or b.max() >= m.shape[-2]):
        raise ValueError(f"bone indices out of range for {m.shape[-2]} joints")
    return m, p, b


def _bone_segments(m: np.ndarray, bones: np.ndarray):
    """(M, T, J, 3) -> a, ab, ab2 of shape (M, T, B, 3), (M, T, B, 3), (M, T, B)."""
    a = m[..., bones[:, 0], :]
    ab = m[..., bones[:, 1], :] - a
    ab2 = ab[..., 0] * ab[..., 0] + ab[..., 1] * ab[..., 1] + ab[..., 2] * ab[..., 2]
    return a, ab, ab2


def _masked_sq_dist(px, py, pz, a, ab, ab2):
    """Squared distance of points to the bone axes, +inf where ``s`` is outside [0, 1].

    Shared, element for element, by the dense reference and the fast path (same float64
    operations in the same order), which is what makes their counts identical.
    ``px, py, pz`` and ``a[..., k], ab[..., k], ab2`` must broadcast together.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        apx = px - a[..., 0]
        apy = py - a[..., 1]
        apz = pz - a[..., 2]
        s = (apx * ab[..., 0] + apy * ab[..., 1] + apz * ab[..., 2]) / ab2
        qx = apx - s * ab[..., 0]
        qy = apy - s * ab[..., 1]
        qz = apz - s * ab[..., 2]
        d2 = qx * qx + qy * qy + qz * qz
    return np.where((s >= 0.0) & (s <= 1.0), d2, np.inf)


# ----------------------------------------------------------------------------- dense reference
def dense_reference_counts(motions, points, bones, radius, chunk: int = 4096) -> np.ndarray:
    """Straightforward O(T * B * N) count of scene points inside each frame's bone cylinders.

    Same signature and output as :func:`cylinder_point_counts`; used to test the fast path.
    """
    m, p, b = _prepare(motions, points, bones)
    p = p.astype(np.float64)
    radii, scalar = _radii_array(radius)
    batch_shape, (T, J) = m.shape[:-3], m.shape[-3:-1]
    m = m.reshape(-1, T, J, 3)
    out = np.zeros((len(radii), m.shape[0], T), dtype=np.int64)
    if len(b) == 0 or len(p) == 0:
        return out.reshape(len(radii), *batch_shape, T)[0 if scalar else slice(None)]
    a, ab, ab2 = _bone_segments(m, b)
    r2 = radii * radii
    for i in range(m.shape[0]):
        for t in range(T):
            aa, vv, ll = a[i, t][:, None, :], ab[i, t][:, None, :], ab2[i, t][:, None]
            for lo in range(0, len(p), chunk):
                q = p[lo:lo + chunk]
                d2 = _masked_sq_dist(q[None, :, 0], q[None, :, 1], q[None, :, 2], aa, vv, ll)
                dmin = d2.min(axis=0)  # (n,) nearest bone axis among the bones that span it
                out[:, i, t] += (dmin[None, :] < r2[:, None]).sum(axis=1)
    out = out.reshape(len(radii), *batch_shape, T)
    return out[0] if scalar else out


# ---------------------------------------------------------------------------------- fast path
def _prune(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the points of p (N, 3) inside the box [lo, hi]: one axis over all points, the
    other two over its survivors (column by column: ~10x faster than ``.all(axis=1)``)."""
    keep = np.flatnonzero((p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0]))
    for c in (2, 1):
        col = p[keep, c]
        keep = keep[(col >= lo[c]) & (col <= hi[c])]
    return keep


def _fast_chunk(a, ab, ab2, gid, clouds, radii, spacing):
    """Counts (R, M, T) for segments a, ab, ab2 (M, T, B, ...); motion m is tested against
    ``clouds[gid[m]]`` (``gid`` non-decreasing).

    All clouds go through one KD-tree search: each group's samples and pruned points are moved
    along x to a slot of their own, so no pair between groups is within the search radius, and
    the exact test then runs on the unmoved float64 coordinates (the moves only pick candidates).
    """
    M, T, B = ab2.shape
    R = len(radii)
    out = np.zeros((R, M * T), dtype=np.int64)
    r_max = float(radii.max())
    if r_max <= 0.0:
        return out.reshape(R, M, T)
    h = spacing * r_max
    query = math.sqrt(r_max * r_max + 0.25 * h * h) * (1.0 + 1e-9) + 1e-12

    a_f, ab_f, ab2_f = a.reshape(-1, 3), ab.reshape(-1, 3), ab2.reshape(-1)
    ok = np.isfinite(ab2_f) & (ab2_f > 0.0) & np.isfinite(a_f).all(axis=1)
    seg = np.flatnonzero(ok)
    if len(seg) == 0:
        return out.reshape(R, M, T)
    # the midpoints of n <= h long intervals: a point within r of the axis lies within
    # sqrt(r^2 + (h/2)^2) of one of them
    n = np.maximum(np.ceil(np.sqrt(ab2_f[seg]) / h), 1.0).astype(np.int64)
    seg_of = np.repeat(seg, n)
    k = np.arange(len(seg_of)) - np.repeat(np.cumsum(n) - n, n)
    frac = (k + 0.5) / np.repeat(n, n).astype(np.float64)
    samples = np.repeat(a_f[seg], n, axis=0) + frac[:, None] * np.repeat(ab_f[seg], n, axis=0)

    # samples are ordered by motion, so by group: one contiguous run per group
    sgid = gid[seg_of // (T * B)]
    groups, first = np.unique(sgid, return_index=True)
    smin = np.minimum.reduceat(samples, first, axis=0)
    smax = np.maximum.reduceat(samples, first, axis=0)
    pad = query + 1e-6 * (1.0 + np.maximum(np.abs(smin), np.abs(smax)).max(axis=1))  # dtype-safe slack
    kept, slots = [], []
    for s, g in enumerate(groups):
        keep = _prune(clouds[g], smin[s] - pad[s], smax[s] + pad[s])
        if len(keep):
            kept.append(np.asarray(clouds[g][keep], dtype=np.float64))
            slots.append(np.full(len(keep), s))
    if not kept:
        return out.reshape(R, M, T)
    pk = np.concatenate(kept)
    # slot s starts at s * width: boxes (grown by pad) at least 1 m apart
    width = float((smax[:, 0] - smin[:, 0] + 2.0 * pad).max()) + 1.0
    shift = np.arange(len(groups)) * width - smin[:, 0]
    samples[:, 0] += np.repeat(shift, np.diff(np.r_[first, len(samples)]))
    pk_s = pk.copy()
    pk_s[:, 0] += shift[np.concatenate(slots)]
    # the moves round at the scale of the moved coordinates: widen the search by that much
    reach = query + 1e-9 * (1.0 + len(groups) * width + float(np.abs(pk).max()))
    # unbalanced, non-compact trees build ~2x faster and query as fast at these sizes
    kw = {"balanced_tree": False, "compact_nodes": False}
    pairs = cKDTree(samples, **kw).sparse_distance_matrix(cKDTree(pk_s, **kw), reach, output_type="ndarray")
    if len(pairs) == 0:
        return out.reshape(R, M, T)
    sg = seg_of[pairs["i"]]
    pj = pairs["j"]
    q = pk[pj]
    d2 = _masked_sq_dist(q[:, 0], q[:, 1], q[:, 2], a_f[sg], ab_f[sg], ab2_f[sg])
    r2 = radii * radii
    hit = d2 < r2.max()
    if not hit.any():
        return out.reshape(R, M, T)
    frame = sg[hit] // B
    key = frame * len(pk) + pj[hit]
    d2 = d2[hit]
    order = np.argsort(key, kind="stable")
    key, d2 = key[order], d2[order]
    # minimum over bones of the squared axis distance, per distinct (frame, point)
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    dmin = np.minimum.reduceat(d2, first)
    fr = key[first] // len(pk)
    for ri in range(R):
        sel = dmin < r2[ri]
        out[ri] = np.bincount(fr[sel], minlength=M * T)
    return out.reshape(R, M, T)


def grouped_point_counts(
    motions, clouds: Sequence, group, bones, radius, *, spacing: float = 1.5, max_samples: int = 400_000,
    workers: int = 1,
) -> np.ndarray:
    """:func:`cylinder_point_counts` for motions with clouds of their own: motion ``m`` against
    ``clouds[group[m]]``.

    Many small clouds share one KD-tree search (see ``_fast_chunk``), so a batch of windows that
    each bring their own depth map costs a few large array operations instead of a hundred small
    ones per window; the large ones release the GIL, so ``workers`` threads scale.

    Args:
        motions: (M, T, J, 3) joint positions.
        clouds: point clouds (N_g, 3), each in the frame and unit of its motions.
        group: (M,) int, the index into ``clouds`` of each motion's cloud.
        bones, radius, spacing, max_samples, workers: as in :func:`cylinder_point_counts`.
    Returns:
        int64 counts (M, T) for a scalar radius, (R, M, T) for a sequence; identical to
        :func:`dense_reference_counts` of each motion against its cloud.
    """
    m = _to_numpy(motions)
    if m.ndim != 4 or m.shape[-1] != 3:
        raise ValueError(f"motions must be (M, T, J, 3), got shape {m.shape}")
    clouds = [_prepare(m[:1], c, bones)[1] for c in clouds]
    b = resolve_bones(bones)
    gid = np.asarray(group, dtype=np.int64).reshape(-1)
    if len(gid) != len(m):
        raise ValueError(f"group has {len(gid)} entries for {len(m)} motions")
    if len(gid) and (gid.min() < 0 or gid.max() >= len(clouds)):
        raise ValueError(f"group indices must lie in [0, {len(clouds)}), got {gid.min()}..{gid.max()}")
    radii, scalar = _radii_array(radius)
    if spacing <= 0:
        raise ValueError("spacing must be > 0")
    M, T = m.shape[:2]
    out = np.zeros((len(radii), M, T), dtype=np.int64)
    if len(b) and M:
        # drop empty clouds (nothing to count); sort motions by cloud so each group is one run
        live = np.flatnonzero(np.array([len(c) > 0 for c in clouds])[gid])
        order = live[np.argsort(gid[live], kind="stable")]
        a, ab, ab2 = _bone_segments(m[order], b)
        with np.errstate(invalid="ignore"):
            L = np.sqrt(np.nan_to_num(ab2[: min(8, len(order))], nan=0.0, posinf=0.0))
        r_max = max(float(radii.max()), 1e-12)
        # midpoints per motion (ceil(L / h) per bone, estimated on a few motions) -> motions per search
        per_motion = max(1.0, float((L / (spacing * r_max) + 1).sum(axis=(1, 2)).mean())) if len(order) else 1.0
        step = max(1, int(max_samples // per_motion))
        if workers > 1:  # at least two searches per thread
            step = max(1, min(step, -(-len(order) // (2 * workers))))
        slices = [slice(lo, lo + step) for lo in range(0, len(order), step)]
        found = _map(lambda sl: _fast_chunk(a[sl], ab[sl], ab2[sl], gid[order[sl]], clouds, radii, spacing),
                     slices, workers)
        for sl, counts in zip(slices, found):
            out[:, order[sl]] = counts
    return out[0] if scalar else out


def cylinder_point_counts(
    motions, points, bones, radius, *, spacing: float = 1.5, max_samples: int = 400_000, workers: int = 1
) -> np.ndarray:
    """Per-frame number of scene points inside any bone cylinder (exact, KD-tree accelerated).

    Args:
        motions: (T, J, 3) or (..., T, J, 3) joint positions (same frame and unit as points).
        points: (N, 3) scene points shared by all motions.
        bones: joint-set name, ``JointSet`` or (B, 2) (parent, child) index pairs.
        radius: cylinder radius (scalar) or a 1-D sequence of R radii.
        spacing: bone sampling step as a fraction of the largest radius (speed knob only).
        max_samples: bone samples per KD-tree search (memory knob only).
        workers: threads over the searches (speed knob only; the KD-tree searches and the large
            array operations release the GIL).
    Returns:
        int64 counts of shape (..., T) for a scalar radius, (R, ..., T) for a sequence.
        Identical to :func:`dense_reference_counts`.
    """
    m, p, b = _prepare(motions, points, bones)
    radii, scalar = _radii_array(radius)
    batch_shape, (T, J) = m.shape[:-3], m.shape[-3:-1]
    m = m.reshape(-1, T, J, 3)
    out = grouped_point_counts(m, [p], np.zeros(len(m), np.int64), b, radii, spacing=spacing,
                               max_samples=max_samples, workers=workers)
    out = out.reshape(len(radii), *batch_shape, T)
    return out[0] if scalar else out


def _map(fn, items: list, workers: int) -> list:
    """``[fn(x) for x in items]``, on ``workers`` threads when there is more than one item."""
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(min(workers, len(items))) as ex:
        return list(ex.map(fn, items))


# ------------------------------------------------------------------------------- scene points
def scene_points_from_depth(depth, K, mask=None, max_depth: float | None = None) -> np.ndarray:
    """Back-project a z-depth map (H, W) to camera-frame points (N, 3) float32 (metres).

    Wraps :func:`sgm.geometry.depth_to_points`: pixels with depth <= 0 or non-finite, pixels
    where ``mask`` is True (the person) and, if given, pixels deeper than ``max_depth``
    (e.g. sky / far plane) are dropped.
    """
    d = _to_numpy(depth, np.float64)
    if d.ndim == 3 and d.shape[-1] == 1:
        d = d[..., 0]
    if max_depth is not None:
        d = np.where(d > max_depth, 0.0, d)
    mk = None if mask is None else _to_numpy(mask, bool).reshape(d.shape)
    return depth_to_points(d, _to_numpy(K), mk)


# ------------------------------------------------------------------------------------- metric
class NonCollisionRatio(Metric):
    """Fraction of motions that do not collide with their scene, per (radius, threshold).

    Each bone of a motion is a finite cylinder of radius r (``radii_mm``: 30, 45, 60 mm); see the
    module docstring for the exact geometry. **Counting rule (our choice; the paper is silent):**
    counts are *per frame* — the number of distinct scene points inside the union of that
    frame's cylinders — and a motion collides at (r, t) when ANY frame has strictly more than t
    points (``thresholds``: 40, 60, 80, 100). The ratio is collision-free motions / all motions.

    ``update(motions, scene_points)``: motions (B, T, J, 3) (torch or numpy) in the camera frame,
    metres; scene_points a list of B point clouds (N_i, 3) in the same frame (one per sample;
    passing the same object for several samples lets them share one KD-tree), or one (N, 3)
    cloud shared by the whole batch.

    ``workers``: threads that count chunks of motions (with their clouds) at once; the counts do
    not depend on it.

    ``compute()`` returns a dict: ``table`` (R, Tt) float64 ratios, ``per_radius`` {radius_mm:
    mean over thresholds}, ``mean`` (the paper's "Ave": mean of ``per_radius``) and
    ``num_motions``. States are integer counts summed across processes.
    """

    full_state_update = False
    higher_is_better = True
    is_differentiable = False

    def __init__(
        self,
        radii_mm: Sequence[float] = (30, 45, 60),
        thresholds: Sequence[int] = (40, 60, 80, 100),
        bones="GTA19",
        workers: int = 1,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self.workers = int(workers)
        self.radii_mm = tuple(float(r) for r in radii_mm)
        self.thresholds = tuple(int(t) for t in thresholds)
        if not self.radii_mm or not self.thresholds:
            raise ValueError("radii_mm and thresholds must not be empty")
        self.bones = resolve_bones(bones)
        js = get_joint_set(bones) if isinstance(bones, str) else bones if isinstance(bones, JointSet) else None
        #: joints a motion must have: exactly the joint set's, or at least max bone index + 1
        self.num_joints = js.num_joints if js is not None else (int(self.bones.max()) + 1 if len(self.bones) else 0)
        self._exact_joints = js is not None
        R, Tt = len(self.radii_mm), len(self.thresholds)
        self.add_state("collision_free", default=torch.zeros(R, Tt, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def per_frame_counts(self, motions, scene_points) -> np.ndarray:
        """(R, B, T) per-frame counts for a batch (same inputs as ``update``)."""
        m = _to_numpy(motions)
        if m.ndim == 3:
            m = m[None]
        if m.ndim != 4 or m.shape[-1] != 3:
            raise ValueError(f"motions must be (B, T, J, 3), got shape {m.shape}")
        J = m.shape[2]
        if J < self.num_joints or (self._exact_joints and J != self.num_joints):
            raise ValueError(f"motions have {J} joints, the bones need {self.num_joints}")
        B = m.shape[0]
        if isinstance(scene_points, (np.ndarray, torch.Tensor)) and scene_points.ndim == 2:
            scene_points = [scene_points] * B
        # a list keeps every cloud object alive while grouping by id() (iterating a 3-D array
        # would create temporary views whose ids can be recycled)
        scene_points = list(scene_points)
        if len(scene_points) != B:
            raise ValueError(f"{len(scene_points)} point clouds for {B} motions")
        radii = np.asarray(self.radii_mm) / 1000.0
        index: dict[int, int] = {}  # id(cloud) -> its position in ``clouds``
        clouds, gid = [], np.empty(B, dtype=np.int64)
        for i, pts in enumerate(scene_points):
            gid[i] = index.setdefault(id(pts), len(index))
            if gid[i] == len(clouds):
                clouds.append(pts)
        return grouped_point_counts(m, clouds, gid, self.bones, radii, workers=self.workers)

    def update(self, motions=None, scene_points=None, *, counts: np.ndarray | None = None) -> None:
        """Count ``motions`` against ``scene_points``, or take ``counts``, the (R, B, T) output of
        :meth:`per_frame_counts` (one search dealt out to several metrics)."""
        if counts is None:
            if motions is None or scene_points is None:
                raise ValueError("NonCollisionRatio.update needs motions and scene_points, or counts=")
            counts = self.per_frame_counts(motions, scene_points)
        worst = counts.max(axis=2) if counts.shape[2] else np.zeros(counts.shape[:2], np.int64)
        thr = np.asarray(self.thresholds)
        free = (worst[:, :, None] <= thr[None, None, :]).sum(axis=1)  # (R, Tt)
        self.collision_free += torch.as_tensor(free, dtype=torch.long, device=self.collision_free.device)
        self.total += counts.shape[1]

    def update_counts(self, counts: np.ndarray) -> None:
        """``update`` from the (R, B, T) output of :meth:`per_frame_counts` (through ``update``, so
        torchmetrics counts the call and drops a cached ``compute()``)."""
        self.update(counts=counts)

    def compute(self) -> dict:
        n = int(self.total)
        if n == 0:
            warnings.warn("NonCollisionRatio.compute() called with no motions", RuntimeWarning, stacklevel=2)
        table = self.collision_free.double() / (n if n else float("nan"))
        per_r = table.mean(dim=1)
        return {
            "table": table,
            "per_radius": {(int(r) if float(r).is_integer() else r): per_r[i] for i, r in enumerate(self.radii_mm)},
            "mean": per_r.mean(),
            "num_motions": n,
        }
