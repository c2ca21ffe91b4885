"""Where and when a model's samples enter the furniture, and what the clearance hinge sees of it.

A checkpoint's K samples for a split's windows are checked by the exact capsule test against the
stored boxes (``sgm.metrics.exact_collision``) on their first t frames for a few t (so the share
that collides by frame t), and read in the obstacle field of each window's condition depth map
that the clearance term reads (``sgm.training.scene_terms.field_distance``, at the joint's height
minus the bone radius): how many box-colliding samples have a joint within the hinge's margin or
inside an obstacle, the mean hinge ``relu(margin - d)`` over joints and frames of colliding and
of free samples, and which joints are inside an obstacle in the colliding ones.

    python benchmarks/where_collisions.py --ckpt runs/.../final.ckpt --data-root data/synth_views
        [--split val] [--windows 128] [--samples 3] [--seed 0] [--out PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.ground import BevSpec
from sgm.metrics.exact_collision import BONE_RADIUS_M, exact_collisions
from sgm.metrics.protocol import pick_windows
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.provenance import publish, run_record
from sgm.skeleton import get_joint_set
from sgm.training.scene_terms import field_distance

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("floor", "ground", "bev", "bev_origin")


def profile(X: torch.Tensor, fields: dict[str, torch.Tensor], geometry: WindowGeometry, joint_set: str,
            spec: BevSpec, radius: float, frames: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Per motion of X (N, T, J, 3), camera frame, one ``fields`` / ``geometry`` row each:
    ``box`` / ``walls`` exact hits (N,), ``box_by`` (len(frames) + 1, N) the box hits of the first t
    frames and of all T, ``d`` (N, T, J) the field distances."""
    T = X.shape[1]
    whole = exact_collisions(X, joint_set, geometry, radius_m=BONE_RADIUS_M)
    box_by = [exact_collisions(X[:, :t], joint_set, geometry, radius_m=BONE_RADIUS_M)["box"].numpy()
              for t in frames if t < T] + [whole["box"].numpy()]
    d = field_distance(X.float(), fields["floor"], fields["ground"], fields["bev"], fields["bev_origin"], spec, radius)
    return {"box": whole["box"].numpy(), "walls": whole["walls"].numpy(), "box_by": np.stack(box_by), "d": d.numpy()}


def summary(p: dict[str, np.ndarray], frames: tuple[int, ...], margin: float, names: tuple[str, ...]) -> dict:
    """Shares and means of ``profile``'s arrays (see the module docstring)."""
    box, free = p["box"] == 1.0, (p["box"] == 0.0) & (p["walls"] == 0.0)
    dmin = p["d"].min(axis=(1, 2))
    hinge = np.maximum(margin - p["d"], 0).mean(axis=(1, 2))
    inside = p["d"].min(axis=1) < 0  # (N, J)
    T = p["d"].shape[1]
    ts = [t for t in frames if t < T] + [T]

    def share(a, where):
        return float(a[where].mean()) if where.any() else float("nan")

    return {"samples": int(len(box)), "box": float(box.mean()), "walls": float((p["walls"] == 1.0).mean()),
            "box_by_frame": {str(t): float((row == 1.0).mean()) for t, row in zip(ts, p["box_by"])},
            "within_margin_given_box": share(dmin < margin, box), "inside_given_box": share(dmin < 0, box),
            "within_margin_given_free": share(dmin < margin, free),
            "hinge_given_box": share(hinge, box), "hinge_given_free": share(hinge, free),
            "joint_inside_given_box": {n: share(inside[:, j], box) for j, n in enumerate(names)}}


def main(argv: list[str] | None = None) -> dict:
    from sgm.eval import load_model, trained_window_spec

    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--ckpt", required=True)
    a.add_argument("--data-root", required=True)
    a.add_argument("--split", default="val")
    a.add_argument("--windows", type=int, default=128)
    a.add_argument("--samples", type=int, default=3)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--frames", default="8,16,32,48", help="prefix lengths whose box hits are counted")
    a.add_argument("--out", default=None, help="write <out>.json")
    args = a.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    frames = tuple(int(f) for f in args.frames.split(","))
    st = yaml.safe_load((REPO / "configs/model/sgm.yaml").read_text())["scene_terms"]
    m = load_model(args.ckpt)
    spec = m.bev_spec or BevSpec.from_config(st["bev"])
    margin, radius = float(m.scene_terms.get("margin", st["margin"])), float(m.scene_terms.get("radius", st["radius"]))
    wspec = trained_window_spec(m)
    ds = WindowDataset(args.data_root, args.split, wspec, bev=spec)
    js = get_joint_set(ds.joint_set)
    idx = pick_windows(len(ds), args.windows, torch.Generator().manual_seed(args.seed))
    geom = WindowGeometry.from_dataset(ds, idx)
    K, parts = int(args.samples), []
    with torch.no_grad():
        for s in range(0, len(idx), 16):
            ids = idx[s:s + 16]
            batch = collate_windows([ds[i] for i in ids])
            X = m.sample(batch, K, seed=args.seed + s, depth=False)["motion"].flatten(0, 1)
            g = geom[[j for j in range(s, s + len(ids)) for _ in range(K)]]
            fields = {k: batch[k].repeat_interleave(K, 0) for k in FIELDS}
            parts.append(profile(X, fields, g, js.name, spec, radius, frames))
    p = {k: np.concatenate([q[k] for q in parts], axis=1 if k == "box_by" else 0) for k in parts[0]}
    res = {**summary(p, frames, margin, js.names), "ckpt": str(args.ckpt), "split": args.split,
           "windows": int(len(idx)), "samples_per_window": K, "margin": margin, **run_record(argv, t0)}
    publish(res, args.out)
    return res


if __name__ == "__main__":
    main()
