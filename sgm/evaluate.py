"""``evaluate(cfg)``: sample a trained model on test windows and compute the paper's metrics.

Per evaluated split: K samples per test window, then
- Motion FID (ERD features; short / mid / long / ave as the paper) of the generated motions
  against a *reference* of real training windows; the "GT" row is the real test motions
  against the same reference (so it shows the floor that sampling noise and the
  train/test shift leave);
- the non-collision ratio (30/45/60 mm x 40/60/80/100 points) of generated and real motions
  against each window's scene point cloud (the condition depth map back-projected);
- diversity: the paper's Fig. 7 trajectory std over time (K samples per condition), APD,
  ADE/FDE (min over K) and mean-speed error against the window's ground truth.

Writes ``results.json``, ``results.md`` (paper-format table) and plots into ``out``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.io import read_index
from sgm.data.windows import WindowSpec, check_root
from sgm.metrics.collision import NonCollisionRatio
from sgm.metrics.diversity import ade_fde, apd, mean_speed_error, trajectory_std_over_time
from sgm.metrics.erd import default_bundle_path, load_erd_bundle, load_window_motions, train_erd_bundle
from sgm.metrics.motion_fid import MotionFID
from sgm.module import SGMModule, absolute, real_motion

log = logging.getLogger("sgm.eval")


def load_model(ckpt: str | Path, map_location: str = "cpu") -> SGMModule:
    p = Path(str(ckpt))
    if not p.is_file():
        raise FileNotFoundError(f"ckpt={p} does not exist")
    try:
        model = SGMModule.load_from_checkpoint(str(p), map_location=map_location, weights_only=False)
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise ValueError(f"ckpt={p} is not a loadable SGM checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    return model.eval()


def train_erd(cfg: DictConfig) -> dict[str, Any]:
    root = check_root(str(cfg.data.root))
    e = cfg.erd
    path = Path(str(e.path)) if e.path else default_bundle_path(root)
    t0 = time.time()
    _, saved = train_erd_bundle(root, tuple(e.lengths), epochs=int(e.epochs), seed=int(cfg.seed),
                                path=path, progress=bool(cfg.progress))
    return {"erd_bundle": str(saved), "seconds": time.time() - t0}


def _fmt(x: float | None, nd: int) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Rows in the paper's layout: Motion FID short/mid/long/ave, then non-collision 30/45/60/ave."""
    head = ("| run | FID short | FID mid | FID long | FID ave | NC 30mm | NC 45mm | NC 60mm | NC ave |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        f, c = r["motion_fid"], r["non_collision"]
        lines.append("| " + " | ".join([r["name"], *(_fmt(f[k], 1) for k in ("short", "mid", "long", "ave")),
                                         *(_fmt(c["per_radius"][str(k)], 3) for k in (30, 45, 60)),
                                         _fmt(c["mean"], 3)]) + " |")
    return "\n".join(lines) + "\n"


def _plain_fid(res: dict[str, Any]) -> dict[str, Any]:
    out = {k: (float(res[k]) if res[k] is not None else None) for k in ("short", "mid", "long", "ave")}
    out["per_pair"] = {k: float(v) for k, v in res["fid"].items()}
    out["n_real"], out["n_fake"] = res["n_real"], res["n_fake"]
    out["any_rank_deficient"] = bool(res["any_rank_deficient"])
    return out


def _plain_nc(res: dict[str, Any]) -> dict[str, Any]:
    return {"table": res["table"].tolist(), "per_radius": {str(k): float(v) for k, v in res["per_radius"].items()},
            "mean": float(res["mean"]), "num_motions": int(res["num_motions"])}


def flat_metrics(results: dict[str, Any]) -> dict[str, float]:
    """``evaluate`` results -> flat scalar metrics ``<split>/<name>`` (the keys sweeps optimise):
    fid_{short,mid,long,ave}, nc_{30,45,60}mm, nc_ave, apd, traj_std, ade, fde, speed_error, and
    the ground-truth row as gt_fid_ave, gt_nc_ave. Missing values (a rank-deficient FID) are NaN."""
    out: dict[str, float] = {}
    for split, r in results["splits"].items():
        g, gt = r["generated"], r["gt"]
        for k in ("short", "mid", "long", "ave"):
            v = g["motion_fid"][k]
            out[f"{split}/fid_{k}"] = float("nan") if v is None else float(v)
        for rad, v in g["non_collision"]["per_radius"].items():
            out[f"{split}/nc_{rad}mm"] = float(v)
        out[f"{split}/nc_ave"] = float(g["non_collision"]["mean"])
        d = g["diversity"]
        out.update({f"{split}/apd": d["apd"], f"{split}/traj_std": d["traj_std_mean_m"], f"{split}/ade": d["ade"],
                    f"{split}/fde": d["fde"], f"{split}/speed_error": d["speed_error_m_s"]})
        v = gt["motion_fid"]["ave"]
        out[f"{split}/gt_fid_ave"] = float("nan") if v is None else float(v)
        out[f"{split}/gt_nc_ave"] = float(gt["non_collision"]["mean"])
    return out


@torch.no_grad()
def evaluate(cfg: DictConfig) -> dict[str, Any]:
    model = load_model(cfg.ckpt)
    hp = model.hparams
    root = check_root(str(cfg.data.root))
    bundle_path = Path(str(cfg.erd.path)) if cfg.erd.path else default_bundle_path(root)
    if not bundle_path.is_file():
        raise FileNotFoundError(f"no ERD feature extractors at {bundle_path}: train them first with "
                                f"sgm-eval task=train_erd data.root={root}")
    data_js = {e["joint_set"] for e in read_index(root)["sequences"]}
    if data_js != {model.js.name}:
        raise ValueError(f"ckpt={cfg.ckpt} was trained on {model.js.name} motions but data.root={root} holds "
                         f"{', '.join(sorted(data_js))}")
    bundle = load_erd_bundle(bundle_path, joint_set=model.js.name)
    spec = WindowSpec(int(hp.window_length), 5 if cfg.data.window_step is None else int(cfg.data.window_step),
                      None if cfg.data.crop_px is None else int(cfg.data.crop_px), int(hp.crop_size))
    out_dir = Path(str(cfg.out)) if cfg.out else Path(str(cfg.ckpt)).resolve().parent.parent / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    K = int(cfg.num_samples)
    gen = torch.Generator().manual_seed(int(cfg.seed))
    ref, _ = load_window_motions(root, "train", spec, max_windows=int(cfg.reference_windows), seed=int(cfg.seed))
    ref = torch.from_numpy(ref)
    name = str(cfg.name or f"{hp.ablation['name']}")
    results: dict[str, Any] = {"ckpt": str(cfg.ckpt), "data_root": str(root), "num_samples": K,
                               "reference_windows": int(ref.shape[0]), "splits": {}}
    for split in cfg.splits:
        ds = WindowDataset(root, split, spec)
        n = min(len(ds), int(cfg.max_windows))
        idx = torch.randperm(len(ds), generator=gen)[:n].sort().values.tolist()
        fid_fake = MotionFID(bundle)
        fid_fake.update(ref, real=True)
        fid_gt = fid_fake.clone()  # the reference statistics are computed once
        radii, thr = tuple(cfg.collision.radii_mm), tuple(cfg.collision.thresholds)
        nc_fake = NonCollisionRatio(radii, thr, bones=model.js.name)
        nc_gt = NonCollisionRatio(radii, thr, bones=model.js.name)
        std_curves, apds, ades, fdes, speed_err = [], [], [], [], []
        bs = int(cfg.batch_size)
        for s in tqdm(range(0, n, bs), desc=f"eval {split}", disable=not cfg.progress):
            items = [ds[i] for i in idx[s:s + bs]]
            batch = collate_windows(items)
            out = model.sample(batch, K, seed=int(cfg.seed) * 7919 + s)
            fake = out["motion"]  # (B, K, T, J, 3)
            real = absolute(real_motion(batch), batch["start_root"])  # (B, T, J, 3)
            fid_fake.update(fake.flatten(0, 1), real=False)
            fid_gt.update(real, real=False)
            clouds = [ds.scene_points(i, stride=int(cfg.collision.stride)) for i in idx[s:s + bs]]
            nc_fake.update(fake.flatten(0, 1), [c for c in clouds for _ in range(K)])
            nc_gt.update(real, clouds)
            for b in range(fake.shape[0]):
                if K > 1:
                    std_curves.append(trajectory_std_over_time(out["traj"][b]))
                    apds.append(float(apd(fake[b].flatten(1))))
                a, f = ade_fde(fake[b], real[b])
                ades.append(float(a))
                fdes.append(float(f))
                speed_err.append(float(mean_speed_error(fake[b][:, :, model.js.root], real[b][:, model.js.root], model.fps)))
        std_curve = torch.stack(std_curves).mean(0).tolist() if std_curves else []
        results["splits"][split] = {
            "windows": n,
            "generated": {"name": name, "motion_fid": _plain_fid(fid_fake.compute()),
                          "non_collision": _plain_nc(nc_fake.compute()),
                          "diversity": {"traj_std_mean_m": float(np.mean(std_curve)) if std_curve else 0.0,
                                        "traj_std_curve_m": std_curve, "apd": float(np.mean(apds)) if apds else 0.0,
                                        "ade": float(np.mean(ades)), "fde": float(np.mean(fdes)),
                                        "speed_error_m_s": float(np.mean(speed_err))}},
            "gt": {"name": "GT", "motion_fid": _plain_fid(fid_gt.compute()), "non_collision": _plain_nc(nc_gt.compute())},
        }
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    md = []
    for split, r in results["splits"].items():
        md.append(f"### {split} ({r['windows']} windows, K = {K} samples each; Motion FID reference: "
                  f"{results['reference_windows']} training windows)\n")
        md.append(markdown_table([r["generated"], r["gt"]]))
    (out_dir / "results.md").write_text("\n".join(md))
    plot_results(results, out_dir)
    results["out"] = str(out_dir)
    return results


def plot_results(results: dict[str, Any], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for split, r in results["splits"].items():
        curve = r["generated"]["diversity"]["traj_std_curve_m"]
        if curve:
            axes[0].plot(np.arange(1, len(curve) + 1), curve, label=split)
        for row, style in ((r["generated"], "-o"), (r["gt"], "--s")):
            pr = row["non_collision"]["per_radius"]
            axes[1].plot([int(k) for k in pr], list(pr.values()), style, label=f"{row['name']} ({split})")
    axes[0].set(xlabel="frame", ylabel="std of K trajectories (m)", title="diversity (paper Fig. 7)")
    axes[1].set(xlabel="cylinder radius (mm)", ylabel="non-collision ratio", title="non-collision per radius",
                ylim=(0, 1.02))
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "plots.png", dpi=110)
    plt.close(fig)
