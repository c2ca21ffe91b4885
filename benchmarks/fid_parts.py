"""Which part of a generated motion does Motion FID charge: the path or the body?

A trained checkpoint's samples for a split's windows are scored by sgm-eval's Motion FID
(the data's ERD bundle, the cached reference of training windows) four ways, each on the same
windows and latents:

* ``generated``: the samples as they are;
* ``generated body on the real path``: the samples' root-relative poses placed on each window's
  real trajectory;
* ``real body on the generated path``: each window's real root-relative poses placed on the
  samples' trajectories;
* ``GT``: the real motions.

Motion FID's frame features are the root-relative pose and the root velocity
(``sgm.metrics.erd``), so the two hybrids say how much of the gap to GT each part carries.
Beside them, a few body and path statistics against the data's (mean root speed along the
floor, whether the body walks the way it faces, hand distance from the root, lowest joint height above the floor) and where the jitter
sits (mean acceleration of the root path, of the root-relative ankles and of the hands).

    python benchmarks/fid_parts.py --ckpt runs/.../final.ckpt --data-root data/synth_views
        [--split val] [--windows 300] [--samples 1] [--seed 0] [--erd BUNDLE] [--weights ema|live] [--out PATH]
    python benchmarks/fid_parts.py --table "NAME=PATH.json" ...    # one markdown table of saved runs
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.root import DataRoot
from sgm.eval import load_model, trained_window_spec
from sgm.metrics.erd import default_bundle_path, load_erd_bundle
from sgm.metrics.heading import heading_alignment
from sgm.metrics.motion_fid import reference_fid
from sgm.metrics.motion_stats import acceleration
from sgm.metrics.protocol import pick_windows
from sgm.provenance import publish, run_record
from sgm.skeleton import JointSet
from sgm.training.module import absolute, needs_bev, real_motion
from sgm.training.scene_terms import floor_speeds

ROWS = {"gen": "generated", "gen_body_real_path": "generated body on the real path",
        "real_body_gen_path": "real body on the generated path", "gt": "GT"}


def hybrids(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], K: int) -> dict[str, torch.Tensor]:
    """The four rows (``ROWS``) as (B * K, T, J, 3) camera-frame motions (GT: (B, T, J, 3)) from
    ``out`` = ``SGMModule.sample(batch, K)``: sample-major within a window, like sgm-eval."""
    real = real_motion(batch)
    start = batch["start_root"].repeat_interleave(K, 0)[:, None]
    traj, poses = out["traj"].flatten(0, 1), out["poses"].flatten(0, 1)
    rt, rp = real.traj.repeat_interleave(K, 0), real.poses.repeat_interleave(K, 0)
    return {"gen": out["motion"].flatten(0, 1),
            "gen_body_real_path": poses + (start + rt)[:, :, None],
            "real_body_gen_path": rp + (start + traj)[:, :, None],
            "gt": absolute(real, batch["start_root"])}


def _stats(X: torch.Tensor, floor: torch.Tensor, root: int, hands: list[int], ankles: list[int],
           fps: float, js: JointSet | None = None) -> dict[str, float]:
    """Mean horizontal root speed (m/s), whether the body walks where it faces
    (``sgm.metrics.heading``, given the skeleton ``js``: the share of moving windows that start
    forwards, the median angle between facing and walking direction), hand-root distance (m),
    lowest joint above the floor (m), and where the jitter sits: the mean acceleration (m/s^2, ``sgm.metrics.motion_stats``) of the
    root path and of the root-relative ankles and hands (their mean over every joint is sgm-eval's
    ``jitter``)."""
    r = X[:, :, root]
    rel = X - r[:, :, None]
    h = (X * floor[:, None, None, :3]).sum(-1) + floor[:, None, None, 3]
    head = {}
    if js is not None:  # a skeleton with hips
        head = heading_alignment(X, floor[:, :3] / floor[:, :3].norm(dim=-1, keepdim=True), js, fps)
        head = {k: head[k] for k in ("start_forward", "facing_offset_deg")}
    return {"speed_m_s": float(floor_speeds(r, floor, fps).mean()), **head,
            "hand_root_m": float(rel[:, :, hands].norm(dim=-1).mean()),
            "hand_height_m": float(h[:, :, hands].mean()),
            "lowest_joint_m": float(h.amin(-1).mean()),
            "jitter_root": float(acceleration(r, fps).mean()),
            "jitter_ankles": float(acceleration(rel[:, :, ankles], fps).mean()),
            "jitter_hands": float(acceleration(rel[:, :, hands], fps).mean())}


STATS = {"speed_m_s": "speed m/s", "start_forward": "starts forwards", "facing_offset_deg": "facing - walking deg",
         "hand_height_m": "wrist height m", "hand_root_m": "wrist - root m",
         "jitter_root": "jitter root m/s^2", "jitter_ankles": "jitter ankles", "jitter_hands": "jitter wrists"}


def table(named: list[str]) -> str:
    """A markdown table of saved runs (``NAME=PATH.json``), one row each, GT's values in brackets."""
    lines = ["| row | " + " | ".join(f"FID ave: {n}" for n in list(ROWS.values())[:3]) + " | FID ave GT | "
             + " | ".join(f"{v} (GT)" for v in STATS.values()) + " |"]
    lines.append("|---" * (5 + len(STATS)) + "|")
    for item in named:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"--table wants NAME=PATH.json, got {item!r}")
        try:
            r = json.loads(Path(path).read_text())["rows"]
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"{path}: not a fid_parts result ({e})") from None
        fid = [f"{r[k]['fid_ave']:.1f}" for k in ROWS]
        st = [f"{r['gen'][k]:.2f} ({r['gt'][k]:.2f})" if k in r["gen"] else "-" for k in STATS]  # older runs lack some
        lines.append(f"| {name} | " + " | ".join(fid + st) + " |")
    return "\n".join(lines)


@torch.no_grad()
def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table", nargs="+", metavar="NAME=PATH.json", help="print saved runs as one table; no model")
    p.add_argument("--ckpt")
    p.add_argument("--data-root")
    p.add_argument("--split", default="val")
    p.add_argument("--windows", type=int, default=300)
    p.add_argument("--samples", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reference-windows", type=int, default=4000, help="sgm-eval's reference_windows")
    p.add_argument("--erd", default=None, help="ERD bundle (default: the data root's, as sgm-eval)")
    p.add_argument("--weights", choices=("ema", "live"), default="ema",
                   help="sample the EMA copy (sgm-eval's choice) or the live generators, to see what averaging buys")
    p.add_argument("--out", default=None, help="write <out>.json")
    a = p.parse_args(argv)
    if a.table:
        print(table(a.table))
        return {}
    if not (a.ckpt and a.data_root):
        p.error("--ckpt and --data-root are required (or --table)")
    torch.set_num_threads(1)
    t0 = time.time()
    model = load_model(a.ckpt)
    if a.weights == "ema" and model.ema is None:  # before the reference statistics are computed
        raise SystemExit(f"{a.ckpt}: the model keeps no EMA copy (model.ema.decay=0); use --weights live")
    use_ema = a.weights == "ema"
    hp = model.hparams
    root = DataRoot.open(a.data_root)
    path = Path(a.erd) if a.erd else default_bundle_path(root)
    if not path.is_file():
        raise SystemExit(f"no ERD bundle at {path}: sgm-eval task=train_erd data.root={a.data_root}")
    bundle = load_erd_bundle(path, joint_set=model.js.name)
    spec = trained_window_spec(model)
    base, _ = reference_fid(bundle, path, root, spec, a.reference_windows, 0)  # sgm-eval's cached reference
    fids = {k: base.clone() for k in ROWS}
    ds = WindowDataset(root, a.split, spec, bev=model.bev_spec if needs_bev(hp.model) else None)
    idx = pick_windows(len(ds), a.windows, torch.Generator().manual_seed(a.seed))
    js = model.js
    hands = [js.names.index(n) for n in js.names if "hand" in n.lower() or "wrist" in n.lower()]
    ankles = [js.names.index(n) for n in js.names if "ankle" in n.lower()]
    K, stats = a.samples, {k: [] for k in ("gen", "gt")}
    for s in range(0, len(idx), 32):
        batch = collate_windows([ds[i] for i in idx[s:s + 32]])
        out = model.sample(batch, K, seed=a.seed + s, depth=False, use_ema=use_ema)
        rows = hybrids(out, batch, K)
        for k, X in rows.items():
            fids[k].update(X.float(), real=False)
        floor = batch["floor"]
        ok = torch.isfinite(floor).all(-1)
        stats["gen"].append((rows["gen"][ok.repeat_interleave(K)], floor[ok].repeat_interleave(K, 0)))
        stats["gt"].append((rows["gt"][ok], floor[ok]))
    res: dict = {"rows": {}}
    for k, name in ROWS.items():
        res["rows"][k] = {"name": name, "fid_ave": float(fids[k].compute()["ave"])}
    for k in ("gen", "gt"):
        X = torch.cat([x for x, _ in stats[k]]).float()
        fl = torch.cat([f for _, f in stats[k]]).float()
        st = _stats(X, fl, js.root, hands, ankles, float(model.fps), js)
        res["rows"][k].update({m: round(v, 3) for m, v in st.items()})
    res.update({"ckpt": a.ckpt, "weights": a.weights, "split": a.split, "windows": len(idx), "samples": K, "seed": a.seed,
                "hand_joints": [js.names[i] for i in hands], "ankle_joints": [js.names[i] for i in ankles],
                **run_record(argv, t0)})
    publish(res, a.out)
    return res


if __name__ == "__main__":
    main()
