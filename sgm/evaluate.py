"""``evaluate(cfg)``: sample a trained model on test windows and compute the paper's metrics.

Per evaluated split: K samples per test window, then
- Motion FID (ERD features; short / mid / long / ave as the paper) of the generated motions
  against a *reference* of real training windows; the "GT" row is the real test motions
  against the same reference (so it shows the floor that sampling noise and the
  train/test shift leave). Because N*K generated clips against N GT clips is not an equal
  comparison, ``motion_fid_k1`` is the generated FID with one sample (the first) per window:
  the same count as the GT row (counts and feature dimensions are stated in ``counts``);
- the non-collision ratio (30/45/60 mm x 40/60/80/100 points) of generated and real motions
  against each window's scene point cloud (the condition depth map back-projected);
- diversity: the paper's Fig. 7 trajectory std over time (K samples per condition), APD,
  ADE/FDE (min over K) and mean-speed error against the window's ground truth; for GT the APD
  of the real futures of similar starts (``sgm.metrics.multimodal``);
- what a viewer sees (``sgm.metrics.motion_quality``): foot skating, joints below the floor,
  within-motion bone-length spread, jitter; and, where the scene geometry is stored (the
  synthetic benchmark), the exact bone-capsule collision rate with boxes and walls
  (``sgm.metrics.exact_collision``; null for real datasets);
- scene-agnostic reference rows built from the real test motions (``sgm.metrics.
  reference_rows``: straight walk, random yaw, standing still) under the same metrics.

Writes ``results.json``, ``results.md`` (the paper-format table and a table of the metrics
above) and plots into ``out``.
"""

from __future__ import annotations

import json
import logging
import pickle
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
from sgm.metrics.exact_collision import exact_collisions, summarise_collisions
from sgm.metrics.motion_fid import MotionFID, select_motions
from sgm.metrics.motion_quality import motion_quality, summarise
from sgm.metrics.multimodal import multimodal_gt_apd
from sgm.metrics.reference_rows import REFERENCE_LABELS, REFERENCE_ROWS, reference_motions
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.module import SGMModule, absolute, real_motion

log = logging.getLogger("sgm.eval")


def load_model(ckpt: str | Path, map_location: str = "cpu") -> SGMModule:
    p = Path(str(ckpt))
    if not p.is_file():
        raise FileNotFoundError(f"ckpt={p} does not exist")
    try:
        # weights only: a checkpoint a user was handed must not run code when it is read
        model = SGMModule.load_from_checkpoint(str(p), map_location=map_location, weights_only=True)
    except (KeyError, RuntimeError, ValueError, TypeError, pickle.UnpicklingError) as e:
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
    """Rows in the paper's layout: Motion FID short/mid/long/ave, then non-collision 30/45/60/ave.
    A row without a ``motion_fid`` (or ``non_collision``) shows "-" there."""
    head = ("| run | FID short | FID mid | FID long | FID ave | NC 30mm | NC 45mm | NC 60mm | NC ave |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        f, c = r.get("motion_fid") or {}, r.get("non_collision") or {"per_radius": {}}
        lines.append("| " + " | ".join([r["name"], *(_fmt(f.get(k), 1) for k in ("short", "mid", "long", "ave")),
                                         *(_fmt(c["per_radius"].get(str(k)), 3) for k in (30, 45, 60)),
                                         _fmt(c.get("mean"), 3)]) + " |")
    return "\n".join(lines) + "\n"


QUALITY_COLUMNS = ("FID ave (N·K)", "FID ave (N)", "NC ave", "exact coll.", "below floor", "skating",
                   "bone spread (mm)", "jitter (m/s²)", "APD (m)")


def table_rows(split_result: dict[str, Any]) -> list[dict[str, Any]]:
    """One flat dict per row of a split's results (model, GT, reference rows) with the values of
    ``QUALITY_COLUMNS``: fid_nk (generated: all N*K samples), fid_n (one motion per window:
    the generated ``motion_fid_k1``, GT and reference rows), nc, exact, below, skating,
    bone_std_mm, jitter, apd (generated APD; GT: multimodal GT APD) and apd_n (its windows)."""
    out = []
    g, gt = split_result["generated"], split_result["gt"]
    rows = [(g, "gen"), (gt, "gt")] + [(r, "ref") for r in split_result.get("references", {}).values()]
    for r, kind in rows:
        q = r.get("quality") or {}
        sc = r.get("scene_collision")
        fid = (r.get("motion_fid") or {}).get("ave")
        d: dict[str, Any] = {"name": r["name"], "kind": kind,
                             "fid_nk": fid if kind == "gen" else None,
                             "fid_n": (r.get("motion_fid_k1") or {}).get("ave") if kind == "gen" else fid,
                             "nc": (r.get("non_collision") or {}).get("mean"),
                             "exact": None if sc is None else sc["rate"], "below": q.get("below_floor"),
                             "skating": q.get("skating"),
                             "bone_std_mm": None if q.get("bone_len_std") is None else 1000.0 * q["bone_len_std"],
                             "jitter": q.get("jitter"), "apd": None, "apd_n": None}
        if kind == "gen":
            d["apd"] = r["diversity"]["apd"]
        elif kind == "gt":
            mm = (r.get("diversity") or {}).get("multimodal") or {}
            d["apd"], d["apd_n"] = mm.get("apd"), mm.get("windows_used")
        out.append(d)
    return out


def quality_table(rows: list[dict[str, Any]]) -> str:
    """The rows of ``table_rows`` as a markdown table (``QUALITY_COLUMNS``; "-" = no value)."""
    lines = ["| run | " + " | ".join(QUALITY_COLUMNS) + " |", "|---" * (len(QUALITY_COLUMNS) + 1) + "|"]
    for r in rows:
        apd_s = _fmt(r["apd"], 3)
        if r["apd_n"] is not None and r["apd"] is not None:
            apd_s += f" (multimodal GT, {r['apd_n']} windows)"
        cells = [r["name"], _fmt(r["fid_nk"], 1), _fmt(r["fid_n"], 1), _fmt(r["nc"], 3), _fmt(r["exact"], 3),
                 _fmt(r["below"], 3), _fmt(r["skating"], 3), _fmt(r["bone_std_mm"], 2), _fmt(r["jitter"], 2), apd_s]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plain_fid(res: dict[str, Any]) -> dict[str, Any]:
    out = {k: (float(res[k]) if res[k] is not None and np.isfinite(float(res[k])) else None)
           for k in ("short", "mid", "long", "ave")}
    out["per_pair"] = {k: float(v) for k, v in res["fid"].items()}
    out["n_real"], out["n_fake"] = res["n_real"], res["n_fake"]
    out["any_rank_deficient"] = bool(res["any_rank_deficient"])
    return out


def _plain_nc(res: dict[str, Any]) -> dict[str, Any]:
    return {"table": res["table"].tolist(), "per_radius": {str(k): float(v) for k, v in res["per_radius"].items()},
            "mean": float(res["mean"]), "num_motions": int(res["num_motions"])}


#: flat_metrics prefixes of the reference rows.
REFERENCE_PREFIX = {"straight_walk": "walk_", "random_yaw": "yaw_", "standing_still": "still_"}


def flat_metrics(results: dict[str, Any]) -> dict[str, float]:
    """``evaluate`` results -> flat scalar metrics ``<split>/<name>`` (the keys sweeps optimise):
    fid_{short,mid,long,ave}, fid_k1_ave (one generated sample per window), nc_{30,45,60}mm,
    nc_ave, apd, traj_std (mean over time), traj_std_last (last frame), ade, fde, speed_error,
    skating, below_floor, exact_collision, bone_spread (m), jitter (m/s^2); the ground-truth row
    as gt_fid_ave, gt_nc_ave, gt_skating, gt_below_floor, gt_exact_collision, gt_bone_spread, gt_jitter, gt_apd_multimodal (and
    gt_apd_multimodal_windows); the reference rows as walk_*, yaw_*, still_* (fid_ave, nc_ave,
    skating, below_floor, exact_collision, bone_spread, jitter). A rank-deficient (missing) FID is
    NaN; values that need stored scene geometry or a floor (exact_collision, below_floor,
    skating) are left out where the data has none."""
    out: dict[str, float] = {}

    def fid(v):
        return float("nan") if v is None else float(v)

    def quality(prefix: str, row: dict[str, Any]) -> None:
        q = row.get("quality")
        if q:
            for key, name in (("skating", "skating"), ("below_floor", "below_floor"), ("bone_len_std", "bone_spread"),
                              ("jitter", "jitter")):
                if q.get(key) is not None:
                    out[f"{prefix}{name}"] = float(q[key])
        sc = row.get("scene_collision")
        if sc is not None:
            out[f"{prefix}exact_collision"] = float(sc["rate"])

    for split, r in results["splits"].items():
        g, gt = r["generated"], r["gt"]
        for k in ("short", "mid", "long", "ave"):
            out[f"{split}/fid_{k}"] = fid(g["motion_fid"][k])
        if "motion_fid_k1" in g:
            out[f"{split}/fid_k1_ave"] = fid(g["motion_fid_k1"]["ave"])
        for rad, v in g["non_collision"]["per_radius"].items():
            out[f"{split}/nc_{rad}mm"] = float(v)
        out[f"{split}/nc_ave"] = float(g["non_collision"]["mean"])
        d = g["diversity"]
        if d.get("traj_std_curve_m"):
            out[f"{split}/traj_std_last"] = float(d["traj_std_curve_m"][-1])
        out.update({f"{split}/apd": d["apd"], f"{split}/traj_std": d["traj_std_mean_m"], f"{split}/ade": d["ade"],
                    f"{split}/fde": d["fde"], f"{split}/speed_error": d["speed_error_m_s"]})
        quality(f"{split}/", g)
        out[f"{split}/gt_fid_ave"] = fid(gt["motion_fid"]["ave"])
        out[f"{split}/gt_nc_ave"] = float(gt["non_collision"]["mean"])
        quality(f"{split}/gt_", gt)
        mm = (gt.get("diversity") or {}).get("multimodal")
        if mm is not None:
            out[f"{split}/gt_apd_multimodal_windows"] = float(mm["windows_used"])
            if mm["apd"] is not None:
                out[f"{split}/gt_apd_multimodal"] = float(mm["apd"])
        for name, row in r.get("references", {}).items():
            p = f"{split}/{REFERENCE_PREFIX.get(name, name + '_')}"
            if row.get("motion_fid") is not None:
                out[f"{p}fid_ave"] = fid(row["motion_fid"]["ave"])
            if row.get("non_collision") is not None:
                out[f"{p}nc_ave"] = float(row["non_collision"]["mean"])
            quality(p, row)
    return out


def _settings(cfg: DictConfig) -> dict[str, Any]:
    """The quality / multimodal / reference settings of eval.yaml (their one home) as plain values."""
    q = {k: float(v) for k, v in cfg.quality.items()}
    mm = dict(cfg.multimodal)
    rf = {k: (list(v) if k == "rows" else v) for k, v in cfg.references.items()}
    unknown = [r for r in rf["rows"] if r not in REFERENCE_ROWS]
    if unknown:
        raise ValueError(f"references.rows: unknown rows {unknown}; known: {', '.join(REFERENCE_ROWS)}")
    return {"quality": q, "multimodal": mm, "references": rf}


#: eval.yaml's value for "the checkpoint's training setting"
FROM_CKPT = "ckpt"


def window_settings(cfg: DictConfig, hp) -> dict[str, Any]:
    """How the test windows are cut: the checkpoint's training ``window_step`` and ``crop_px``
    (``data.window_step=ckpt``, ``data.crop_px=ckpt``, the default) unless a value is given on
    purpose; the crop size and window length always come from the checkpoint (the network's)."""
    trained = hp.get("data") or {}
    out: dict[str, Any] = {"window_length": int(hp.window_length), "crop_size": int(hp.crop_size)}
    for key in ("window_step", "crop_px"):
        value = cfg.data[key]
        if value == FROM_CKPT:
            if key not in trained:
                raise ValueError(f"ckpt={cfg.ckpt} does not record its training data.{key} (an older checkpoint): "
                                 f"give data.{key}=<value> explicitly")
            out[key], out[f"{key}_from"] = trained[key], "ckpt"
        else:
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"data.{key} must be {FROM_CKPT!r}, a positive integer"
                                 + (" or null" if key == "crop_px" else "") + f", got {value!r}")
            if value is None and key == "window_step":
                raise ValueError(f"data.window_step must be {FROM_CKPT!r} or a positive integer, got null")
            out[key], out[f"{key}_from"] = value, "override"
            if key in trained and trained[key] != value:
                log.warning("data.%s=%s differs from the checkpoint's training value %s (override)", key, value,
                            trained[key])
    return out


class _Timer:
    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def __call__(self, key: str):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer.s[key] = timer.s.get(key, 0.0) + time.perf_counter() - self.t0

        return _Ctx()


def _quality(motions: torch.Tensor, js: str, fps: float, geom: WindowGeometry, q: dict[str, Any],
             t: _Timer) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    with t("quality"):
        per = motion_quality(motions, js, fps, geom.floor, contact_height_m=q["contact_height_m"],
                             ankle_offset_m=q["ankle_offset_m"], speed_threshold_m_s=q["skating_speed_m_s"],
                             support_tie_m=q["support_tie_m"], below_floor_tol_m=q["below_floor_tol_m"])
    with t("exact_collision"):
        col = exact_collisions(motions, js, geom, radius_m=q["bone_radius_m"])
    return per, col


def _cat(parts: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]} if parts else {}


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
    windows = window_settings(cfg, hp)
    spec = WindowSpec(int(hp.window_length), windows["window_step"], windows["crop_px"], int(hp.crop_size))
    out_dir = Path(str(cfg.out)) if cfg.out else Path(str(cfg.ckpt)).resolve().parent.parent / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    K = int(cfg.num_samples)
    js, fps = model.js.name, float(model.fps)
    st = _settings(cfg)
    q, ref_cfg = st["quality"], st["references"]
    ref_rows = list(ref_cfg["rows"])
    gen = torch.Generator().manual_seed(int(cfg.seed))
    t_all = _Timer()
    with t_all("reference_load"):
        ref, _ = load_window_motions(root, "train", spec, max_windows=int(cfg.reference_windows), seed=int(cfg.seed))
    ref = torch.from_numpy(ref)
    name = str(cfg.name or f"{hp.ablation['name']}")
    dims = {f"erd{e}": int(bundle.feature_dim(e)) for e in bundle.lengths}
    results: dict[str, Any] = {"ckpt": str(cfg.ckpt), "data_root": str(root), "windows": windows, "num_samples": K,
                               "reference_windows": int(ref.shape[0]), "feature_dim": dims, "settings": st,
                               "warnings": [], "splits": {}}
    if int(ref.shape[0]) <= max(dims.values()):
        msg = (f"Motion FID reference: {int(ref.shape[0])} training windows <= the ERD feature dimension "
               f"{max(dims.values())}: the reference covariance of the longest clips is rank-deficient "
               f"(raise reference_windows)")
        log.warning(msg)
        results["warnings"].append(msg)
    with t_all("reference_fid"):
        fid_base = MotionFID(bundle)
        fid_base.update(ref, real=True)
    for split in cfg.splits:
        t = _Timer()
        ds = WindowDataset(root, split, spec)
        n = min(len(ds), int(cfg.max_windows))
        idx = torch.randperm(len(ds), generator=gen)[:n].sort().values.tolist()
        geom = WindowGeometry.from_dataset(ds, idx)
        with t("fid"):
            fid_fake = fid_base.clone()  # the reference statistics are computed once, for all splits
            fid_gt = fid_base.clone()
            fid_k1 = fid_base.clone()
            fid_ref = {r: fid_base.clone() for r in ref_rows} if ref_cfg["fid"] else {}
        radii, thr = tuple(cfg.collision.radii_mm), tuple(cfg.collision.thresholds)
        nc_fake = NonCollisionRatio(radii, thr, bones=js)
        nc_gt = NonCollisionRatio(radii, thr, bones=js)
        nc_ref = {r: NonCollisionRatio(radii, thr, bones=js) for r in ref_rows} if ref_cfg["non_collision"] else {}
        acc: dict[str, list] = {k: [] for k in ("gen", "gt", *ref_rows)}
        std_curves, apds, ades, fdes, speed_err = [], [], [], [], []
        bs = int(cfg.batch_size)
        for s in tqdm(range(0, n, bs), desc=f"eval {split}", disable=not cfg.progress):
            with t("data"):
                items = [ds[i] for i in idx[s:s + bs]]
                batch = collate_windows(items)
                clouds = [ds.scene_points(i, stride=int(cfg.collision.stride)) for i in idx[s:s + bs]]
            with t("sample"):
                out = model.sample(batch, K, seed=int(cfg.seed) * 7919 + s)
            fake = out["motion"]  # (B, K, T, J, 3)
            B = fake.shape[0]
            fake_flat = fake.flatten(0, 1)  # sample-major within a window: b * K + k
            real = absolute(real_motion(batch), batch["start_root"])  # (B, T, J, 3)
            g = geom[list(range(s, s + B))]
            with t("fid"):
                feats = fid_fake.features(fake_flat)
                fid_fake.update_features(feats, real=False)
                fid_k1.update_features(select_motions(feats, range(0, B * K, K)), real=False)
                fid_gt.update(real, real=False)
            with t("non_collision"):
                nc_fake.update(fake_flat, [c for c in clouds for _ in range(K)])
                nc_gt.update(real, clouds)
            acc["gen"].append(_quality(fake_flat, js, fps, g.repeat_interleave(K), q, t))
            acc["gt"].append(_quality(real, js, fps, g, q, t))
            if ref_rows:
                with t("references"):
                    full = batch["poses"].double() + (batch["start_root"].double()[:, None]
                                                      + batch["traj"].double())[:, :, None]
                    refs = reference_motions(full, js, fps, idx[s:s + B], seed=int(cfg.seed), up=g.floor[:, :3],
                                             rows=ref_rows)
                for r, m in refs.items():  # float64: a rigid reference keeps exactly 0 jitter / bone spread
                    if r in fid_ref:
                        with t("fid_references"):
                            fid_ref[r].update(m, real=False)
                    if r in nc_ref:
                        with t("non_collision_references"):
                            nc_ref[r].update(m, clouds)
                    acc[r].append(_quality(m, js, fps, g, q, t))
            with t("diversity"):
                for b in range(B):
                    if K > 1:
                        std_curves.append(trajectory_std_over_time(out["traj"][b]))
                        apds.append(float(apd(fake[b].flatten(1))))
                    a, f = ade_fde(fake[b], real[b])
                    ades.append(float(a))
                    fdes.append(float(f))
                    speed_err.append(float(mean_speed_error(fake[b][:, :, model.js.root], real[b][:, model.js.root],
                                                            fps)))
        mm_cfg = st["multimodal"]
        multimodal = None
        if mm_cfg["enabled"]:
            with t("multimodal"):
                multimodal = multimodal_gt_apd(ds, idx, float(mm_cfg["start_radius_m"]),
                                               float(mm_cfg["pose_threshold_m"]), bool(mm_cfg["exclude_overlapping"]),
                                               bool(mm_cfg["same_view"]), int(mm_cfg["max_futures"]), int(cfg.seed))

        def row_quality(key: str) -> dict[str, Any]:
            if not acc[key]:
                return {"quality": None, "scene_collision": None}
            per = _cat([p for p, _ in acc[key]])
            col = _cat([c for _, c in acc[key]])
            return {"quality": summarise(per), "scene_collision": summarise_collisions(col)}

        with t("fid"):
            res_fake, res_k1, res_gt = fid_fake.compute(), fid_k1.compute(), fid_gt.compute()
            res_ref = {r: m.compute() for r, m in fid_ref.items()}
        std_curve = torch.stack(std_curves).mean(0).tolist() if std_curves else []
        references = {}
        for r in ref_rows:
            references[r] = {"name": REFERENCE_LABELS[r],
                             "motion_fid": _plain_fid(res_ref[r]) if r in res_ref else None,
                             "non_collision": _plain_nc(nc_ref[r].compute()) if r in nc_ref else None,
                             **row_quality(r)}
        results["splits"][split] = {
            "windows": n,
            "counts": {"generated_motions": n * K, "generated_motions_k1": n, "gt_motions": n,
                       "reference_windows": int(ref.shape[0]), "feature_dim": dims,
                       "reference_exceeds_feature_dim": bool(int(ref.shape[0]) > max(dims.values())),
                       "windows_with_geometry": int(geom.has_geometry.sum())},
            "generated": {"name": name, "motion_fid": _plain_fid(res_fake), "motion_fid_k1": _plain_fid(res_k1),
                          "non_collision": _plain_nc(nc_fake.compute()),
                          "diversity": {"traj_std_mean_m": float(np.mean(std_curve)) if std_curve else 0.0,
                                        "traj_std_curve_m": std_curve, "apd": float(np.mean(apds)) if apds else 0.0,
                                        "ade": float(np.mean(ades)), "fde": float(np.mean(fdes)),
                                        "speed_error_m_s": float(np.mean(speed_err))},
                          **row_quality("gen")},
            "gt": {"name": "GT", "motion_fid": _plain_fid(res_gt), "non_collision": _plain_nc(nc_gt.compute()),
                   "diversity": {"multimodal": multimodal}, **row_quality("gt")},
            "references": references,
            "seconds": {k: round(v, 3) for k, v in t.s.items()},
        }
    results["seconds"] = {k: round(v, 3) for k, v in t_all.s.items()}
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    (out_dir / "results.md").write_text(results_markdown(results))
    plot_results(results, out_dir)
    results["out"] = str(out_dir)
    return results


def results_markdown(results: dict[str, Any]) -> str:
    """results.md: per split, the paper-format table (model, GT, reference rows) and the table
    of what users see (``quality_table``), with the counts behind them."""
    K = results["num_samples"]
    st = results.get("settings") or {}
    q = st.get("quality", {})
    md = []
    for split, r in results["splits"].items():
        refs = list(r.get("references", {}).values())
        md.append(f"### {split} ({r['windows']} windows, K = {K} samples each; Motion FID reference: "
                  f"{results['reference_windows']} training windows)\n")
        md.append(markdown_table([r["generated"], r["gt"], *refs]))
        md.append(quality_table(table_rows(r)))
        c = r.get("counts")
        if c:
            dim = max(c["feature_dim"].values())
            ok = ("> " if c["reference_exceeds_feature_dim"] else "<= ") + f"the ERD feature dimension {dim}"
            notes = [f"FID ave (N·K): {c['generated_motions']} generated motions; FID ave (N): {c['gt_motions']} "
                     f"motions per row (generated: the first of the K samples of each window), both against the "
                     f"same {c['reference_windows']} reference windows ({ok}"
                     f"{'' if c['reference_exceeds_feature_dim'] else ': rank-deficient, raise reference_windows'})"
                     + (f"; {c['gt_motions']} motions <= {dim}: the (N) rows' covariances of the longest clips are "
                        f"rank-deficient (raise max_windows)." if c["gt_motions"] <= dim else ".")]
            if c["windows_with_geometry"]:
                notes.append(f"Exact collision: a bone capsule of radius {1000 * q.get('bone_radius_m', 0.045):.0f} mm "
                             f"enters a box or a wall ({c['windows_with_geometry']} of {r['windows']} windows have "
                             f"stored geometry).")
            else:
                notes.append("Exact collision, below floor, skating: no stored scene geometry / floor (\"-\").")
            notes.append(f"Below floor: any joint > {100 * q.get('below_floor_tol_m', 0.02):.0f} cm below the floor. "
                         f"Skating: share of (ankle, step) pairs where the supporting ankle is within "
                         f"{100 * q.get('contact_height_m', 0.05):.0f} cm of the floor (ankle height minus "
                         f"{100 * q.get('ankle_offset_m', 0.08):.0f} cm) and moves horizontally faster than "
                         f"{q.get('skating_speed_m_s', 0.25):g} m/s. Bone spread: std over time of each bone's length, "
                         f"mean over bones.")
            mm = r["gt"].get("diversity", {}).get("multimodal")
            if mm is not None:
                ms = mm["settings"]
                notes.append(f"GT APD: real futures of test windows in the same scene starting within "
                             f"{ms['start_radius_m']:g} m and {ms['pose_threshold_m']:g} m mean joint distance "
                             f"(start-aligned), over the {mm['windows_used']} of {mm['windows']} windows with >= 2 "
                             f"(mean set size {mm['mean_futures']:.1f}).")
            md.append("\n".join(notes) + "\n")
    return "\n".join(md)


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
