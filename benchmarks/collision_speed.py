"""Speed of the non-collision counting: fast (KD-tree) path vs the dense O(T*B*N) reference.

A synthetic room (floor, ceiling, three walls, a few furniture boxes) is ray-cast into a
320x180 z-depth map and back-projected with ``scene_points_from_depth``; GTA19 walkers
(person-scale, 1.0-1.4 m/s, 30 fps) start at random places on the floor with random headings,
so some walk into furniture or walls. Prints one JSON object.

    python benchmarks/collision_speed.py [--motions 10000] [--frames 64] [--dense-motions 4] [--workers 2]
        [--old REV]

``--old REV`` also times that revision's ``NonCollisionRatio`` (its sgm/metrics/collision.py, read
with ``git show``) on the same motions and clouds in the same process, right before this
checkout's, and checks that both count the same.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
import types
from pathlib import Path

import numpy as np
import torch

from sgm.geometry import intrinsics_from_fov
from sgm.metrics.collision import (
    NonCollisionRatio,
    cylinder_point_counts,
    dense_reference_counts,
    scene_points_from_depth,
)
from sgm.skeleton import GTA19

REPO = Path(__file__).resolve().parents[1]
CAM_HEIGHT = 1.5  # metres above the floor; OpenCV camera frame (y down): floor at y = +1.5

# GTA19 standing template in a body frame (x right, y up, z forward), metres.
_TEMPLATE = {
    "head": (0.0, 1.65, 0.0), "neck": (0.0, 1.50, 0.0),
    "right_clavicle": (-0.05, 1.47, 0.0), "right_shoulder": (-0.19, 1.45, 0.0),
    "right_elbow": (-0.22, 1.17, 0.0), "right_wrist": (-0.24, 0.92, 0.03),
    "left_clavicle": (0.05, 1.47, 0.0), "left_shoulder": (0.19, 1.45, 0.0),
    "left_elbow": (0.22, 1.17, 0.0), "left_wrist": (0.24, 0.92, 0.03),
    "spine0": (0.0, 1.35, 0.0), "spine2": (0.0, 1.15, 0.0), "spine4": (0.0, 0.95, 0.0),
    "right_hip": (-0.10, 0.92, 0.0), "right_knee": (-0.11, 0.50, 0.02),
    "right_ankle": (-0.12, 0.08, 0.0),
    "left_hip": (0.10, 0.92, 0.0), "left_knee": (0.11, 0.50, 0.02), "left_ankle": (0.12, 0.08, 0.0),
}


def room_depth(height: int = 180, width: int = 320, fov: float = 60.0, seed: int = 0):
    """Ray-cast an axis-aligned room in the camera frame -> (depth (H, W), K)."""
    rng = np.random.default_rng(seed)
    K = intrinsics_from_fov(height, width, fov)
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    best = np.full((height, width), np.inf)
    # floor, ceiling, side walls, back wall: (axis, coordinate)
    for axis, c in ((1, CAM_HEIGHT), (1, -1.3), (0, -3.0), (0, 3.0), (2, 8.0)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = c / d[..., axis]
        best = np.where((t > 0) & (t < best), t, best)
    boxes = [  # x0, x1, y0, y1, z0, z1 (y down: floor is y = 1.5)
        (-1.5, -0.5, 0.75, CAM_HEIGHT, 3.0, 4.0),  # table
        (0.8, 2.8, 1.0, CAM_HEIGHT, 5.0, 6.0),  # sofa
        (-3.0, -2.4, -0.3, CAM_HEIGHT, 6.0, 7.5),  # cabinet
        (1.8, 2.6, 0.2, CAM_HEIGHT, 2.5, 3.1),  # shelf
    ]
    for b in boxes:
        lo, hi = np.array(b[0::2]), np.array(b[1::2])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = lo / d, hi / d
        tmin = np.nanmax(np.minimum(t0, t1), axis=-1)
        tmax = np.nanmin(np.maximum(t0, t1), axis=-1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < best)
        best = np.where(hit, tmin, best)
    best += rng.normal(0.0, 0.003, best.shape)  # sensor-like noise
    return best, K


def walkers(n: int, frames: int, fps: float = 30.0, seed: int = 0) -> np.ndarray:
    """(n, frames, 19, 3) GTA19 walking motions in the room's camera frame (metres)."""
    rng = np.random.default_rng(seed)
    names = GTA19.names
    tpl = np.array([_TEMPLATE[k] for k in names])  # (19, 3) body frame
    legs = {"right": [names.index(f"right_{j}") for j in ("knee", "ankle")],
            "left": [names.index(f"left_{j}") for j in ("knee", "ankle")]}
    hips = {s: names.index(f"{s}_hip") for s in ("right", "left")}
    arms = {s: [names.index(f"{s}_{j}") for j in ("elbow", "wrist")] for s in ("right", "left")}
    shoulders = {s: names.index(f"{s}_shoulder") for s in ("right", "left")}

    t = np.arange(frames) / fps
    speed = rng.uniform(1.0, 1.4, n)
    heading = rng.uniform(0, 2 * np.pi, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    start = np.stack([rng.uniform(-2.7, 2.7, n), rng.uniform(1.5, 7.7, n)], -1)
    swing = 0.45 * np.sin(2 * np.pi * 0.9 * t[None] + phase[:, None])  # (n, T) rad

    pose = np.broadcast_to(tpl, (n, frames, 19, 3)).copy()

    def rot_x(pts, pivot, ang):  # rotate about the body x axis through pivot
        c, s = np.cos(ang), np.sin(ang)
        rel = pts - pivot
        y = rel[..., 1] * c - rel[..., 2] * s
        z = rel[..., 1] * s + rel[..., 2] * c
        return np.stack([rel[..., 0], y, z], -1) + pivot

    for side, sign in (("right", 1.0), ("left", -1.0)):
        ang = (sign * swing)[..., None]
        pose[:, :, legs[side]] = rot_x(pose[:, :, legs[side]], pose[:, :, [hips[side]]], ang)
        pose[:, :, arms[side]] = rot_x(pose[:, :, arms[side]], pose[:, :, [shoulders[side]]], -0.6 * ang)
    pose[..., 1] += 0.02 * np.abs(np.sin(2 * np.pi * 0.9 * t))[None, :, None]  # bob

    # body -> camera frame: heading about the vertical, translate along it, y up -> y down
    ch, sh = np.cos(heading)[:, None, None], np.sin(heading)[:, None, None]
    x_cam = pose[..., 0] * ch + pose[..., 2] * sh
    z_cam = -pose[..., 0] * sh + pose[..., 2] * ch
    dist = speed[:, None] * t[None]  # (n, T)
    x_cam = x_cam + start[:, 0, None, None] + (dist * np.sin(heading)[:, None])[..., None]
    z_cam = z_cam + start[:, 1, None, None] + (dist * np.cos(heading)[:, None])[..., None]
    y_cam = CAM_HEIGHT - pose[..., 1]
    return np.stack([x_cam, y_cam, z_cam], -1).astype(np.float32)


def old_metric_class(rev: str) -> type:
    """``NonCollisionRatio`` as revision ``rev`` wrote it (its module run against today's package)."""
    src = subprocess.run(["git", "show", f"{rev}:sgm/metrics/collision.py"], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout
    mod = types.ModuleType(f"collision_at_{rev}")
    exec(compile(src, f"{rev}:sgm/metrics/collision.py", "exec"), mod.__dict__)
    return mod.NonCollisionRatio


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", type=int, default=10_000)
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--batch", type=int, default=256, help="motions per metric update")
    ap.add_argument("--scenes", type=int, default=0,
                    help="distinct cloud objects per batch (0 = one per motion, the worst case)")
    ap.add_argument("--dense-motions", type=int, default=4, help="subset timed with the dense reference")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--workers", type=int, default=2, help="NonCollisionRatio(workers=...); also timed with 1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--old", default=None, help="also time this revision's NonCollisionRatio (same workers)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    depth, K = room_depth(seed=args.seed)
    pts = scene_points_from_depth(depth, K)
    motions = walkers(args.motions, args.frames, seed=args.seed)
    radii = np.array([0.03, 0.045, 0.06])

    def count_all(workers: int, metric_class: type = NonCollisionRatio) -> tuple[float, dict, list[np.ndarray]]:
        metric = metric_class(workers=workers)
        found = []
        t0 = time.perf_counter()
        for lo in range(0, args.motions, args.batch):
            mb = motions[lo:lo + args.batch]
            if args.scenes <= 0:  # a distinct cloud object per motion: no KD-tree sharing
                clouds = [pts[:] for _ in range(len(mb))]  # views: distinct objects, no copies
            else:
                shared = [pts[:] for _ in range(args.scenes)]
                clouds = [shared[i % args.scenes] for i in range(len(mb))]
            found.append(metric.per_frame_counts(torch.from_numpy(mb), clouds))
            metric.update_counts(found[-1])
        res = metric.compute()
        return time.perf_counter() - t0, res, found

    old = None
    if args.old:
        old_s, _, old_counts = count_all(args.workers, old_metric_class(args.old))
    serial_s, _, serial_counts = count_all(1)
    fast_s, res, counts = count_all(args.workers)
    if args.old:
        old = {"old_revision": args.old, "old_total_s": round(old_s, 2), "speedup_vs_old": round(old_s / fast_s, 2),
               "counts_identical_to_old": all(np.array_equal(a, b) for a, b in zip(old_counts, counts))}
    same_across_workers = all(np.array_equal(a, b) for a, b in zip(serial_counts, counts))

    # dense reference on a small subset, compared with the fast path on the same subset
    nd = min(args.dense_motions, args.motions)
    sub = motions[:nd]
    t0 = time.perf_counter()
    dense = dense_reference_counts(sub, pts, GTA19.bones, radii)
    dense_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast_sub = np.stack([cylinder_point_counts(sub[i:i + 1], pts, GTA19.bones, radii) for i in range(nd)], 1)[:, :, 0]
    fast_sub_s = time.perf_counter() - t0
    dense_per_motion = dense_s / max(nd, 1)
    out = {
        "motions": args.motions, "frames": args.frames, "joint_set": "GTA19",
        "scene_points": int(len(pts)), "depth_hw": list(depth.shape),
        "clouds_per_batch": "one per motion" if args.scenes <= 0 else args.scenes,
        "workers": args.workers,
        "fast_total_s": round(fast_s, 2),
        "fast_total_s_one_worker": round(serial_s, 2),
        "speedup_of_workers": round(serial_s / fast_s, 2),
        "counts_identical_across_workers": bool(same_across_workers),
        "fast_ms_per_motion": round(1000 * fast_s / args.motions, 3),
        "dense_subset_motions": nd, "dense_ms_per_motion": round(1000 * dense_per_motion, 1),
        "dense_extrapolated_s": round(dense_per_motion * args.motions, 1),
        "speedup_vs_dense": round(dense_per_motion * args.motions / fast_s, 1),
        "subset_counts_identical": bool(np.array_equal(dense, fast_sub)),
        "subset_fast_ms_per_motion": round(1000 * fast_sub_s / max(nd, 1), 3),
        "non_collision": {str(k): round(float(v), 4) for k, v in res["per_radius"].items()},
        "non_collision_ave": round(float(res["mean"]), 4),
        "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        **(old or {}),
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
