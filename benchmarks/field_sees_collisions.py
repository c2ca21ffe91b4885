"""Does the bird's-eye obstacle field see the collisions that the exact metric counts?

Real motions of a split's windows, each turned by a random yaw about its start root
(``sgm.metrics.controls.turned``: about 40 % then enter a box or a wall), are checked twice: by
the exact capsule test against the stored boxes and walls (``sgm.metrics.exact_collision``) and
by the obstacle field of the window's condition depth map that the clearance term reads
(``sgm.data.ground``, ``sgm.training.scene_terms.field_distance``): a motion is flagged when
some joint, read at its height minus the bone radius, is closer than ``--margin`` (the
clearance hinge's) to an obstacle cell, i.e. where the hinge is active. The share of colliding
motions that the field flags is the most the clearance term can act on; the share of free ones
it flags is how often it pushes a motion that the metric would call clear.

    python benchmarks/field_sees_collisions.py --data-root data/synth_views [--split val]
        [--windows 256] [--seed 0] [--margin M] [--out PATH]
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
from sgm.metrics.controls import turned
from sgm.metrics.exact_collision import BONE_RADIUS_M, exact_collisions
from sgm.metrics.protocol import pick_windows
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.provenance import publish, run_record
from sgm.training.module import absolute, real_motion
from sgm.training.scene_terms import field_distance

REPO = Path(__file__).resolve().parents[1]


def field_flags(X: torch.Tensor, batch: dict, spec: BevSpec, radius: float, margin: float) -> np.ndarray:
    """(N,) whether some joint at some frame of X (N, T, J, 3) reads the field below ``margin``."""
    d = field_distance(X.float(), batch["floor"], batch["ground"], batch["bev"], batch["bev_origin"], spec, radius)
    return (d.amin(dim=(1, 2)) < margin).numpy()


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-root", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--windows", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--margin", type=float, default=None, help="metres (default: model.scene_terms.margin)")
    p.add_argument("--out", default=None, help="write <out>.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    st = yaml.safe_load((REPO / "configs/model/sgm.yaml").read_text())["scene_terms"]
    spec = BevSpec.from_config(st["bev"])
    radius, a.margin = float(st["radius"]), float(st["margin"] if a.margin is None else a.margin)
    ds = WindowDataset(a.data_root, a.split, bev=spec)
    js = ds.joint_set
    idx = pick_windows(len(ds), a.windows, torch.Generator().manual_seed(int(a.seed)))
    geom = WindowGeometry.from_dataset(ds, idx)
    hits, flags = [], []
    for s in range(0, len(idx), 32):
        ids = idx[s:s + 32]
        batch = collate_windows([ds[i] for i in ids])
        g = geom[list(range(s, s + len(ids)))]
        X = absolute(real_motion(batch), batch["start_root"])
        turn = turned(X, batch["start_root"], js, ids, a.seed, up=g.floor[:, :3]).float()
        hits.append(exact_collisions(turn, js, g, radius_m=BONE_RADIUS_M)["any"].numpy())
        flags.append(field_flags(turn, batch, spec, radius, a.margin))
    hit, flag = np.concatenate(hits) == 1.0, np.concatenate(flags)
    res = {"windows": int(len(hit)), "colliding": int(hit.sum()), "free": int((~hit).sum()),
           "flagged_given_colliding": float(flag[hit].mean()) if hit.any() else float("nan"),
           "flagged_given_free": float(flag[~hit].mean()) if (~hit).any() else float("nan"),
           "margin": a.margin, "split": a.split, "seed": a.seed,
           **run_record(argv, t0)}
    publish(res, a.out)
    return res


if __name__ == "__main__":
    main()
