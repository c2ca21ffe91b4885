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
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.io import read_index
from sgm.data.windows import WindowSpec, check_root
from sgm.metrics.collision import NonCollisionRatio
from sgm.metrics.diversity import ade_fde, apd, mean_speed_error, trajectory_std_over_time
from sgm.metrics.erd import default_bundle_path, load_erd_bundle, train_erd_bundle
from sgm.metrics.exact_collision import exact_collisions, summarise_collisions
from sgm.metrics.bootstrap import (FoldedFeatureSums, bootstrap_weights, fid_replicates, fold_assignment,
                                   fold_sums, ratio_replicates)
from sgm.metrics.bootstrap import summary as bs_summary
from sgm.metrics.motion_fid import reference_fid, select_motions
from sgm.metrics.motion_quality import motion_quality, summarise
from sgm.metrics.multimodal import multimodal_gt_apd
from sgm.metrics.reference_rows import REFERENCE_LABELS, REFERENCE_ROWS, reference_motions
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.module import SGMModule, absolute, real_motion
from sgm.safe_load import safe_globals
from sgm.study.safety import defuse_links

log = logging.getLogger("sgm.eval")


def load_model(ckpt: str | Path, map_location: str = "cpu") -> SGMModule:
    p = Path(str(ckpt))
    if not p.is_file():
        raise FileNotFoundError(f"ckpt={p} does not exist")
    try:
        # weights only: a checkpoint a user was handed must not run code when it is read
        with safe_globals():
            model = SGMModule.load_from_checkpoint(str(p), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - random bytes fail anywhere in the unpickler (IndexError ...)
        raise ValueError(f"ckpt={p} is not a loadable SGM checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    return model.eval()


def train_erd(cfg: DictConfig) -> dict[str, Any]:
    root = check_root(str(cfg.data.root))
    e = cfg.erd
    path = Path(str(e.path)) if e.path else default_bundle_path(root)
    t0 = time.time()
    _, saved = train_erd_bundle(root, tuple(e.lengths), epochs=int(e.epochs), seed=int(cfg.seed),
                                path=path, progress=bool(cfg.progress), workers=int(e.workers))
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


def metric_names(cfg: DictConfig) -> set[str]:
    """Every name :func:`flat_metrics` can produce for an evaluation with ``cfg`` (eval.yaml): what a
    sweep's objective and constraints may name, known before any trial runs. Names that need a
    floor or stored scene geometry are included; a dataset without them leaves them out."""
    quality = ("skating", "below_floor", "bone_spread", "jitter", "exact_collision")
    per_split = {f"fid_{k}" for k in ("short", "mid", "long", "ave")} | {"fid_k1_ave", "nc_ave", "traj_std_last",
                                                                          "apd", "traj_std", "ade", "fde",
                                                                          "speed_error", *quality}
    per_split |= {f"nc_{int(r) if float(r).is_integer() else r}mm" for r in cfg.collision.radii_mm}
    per_split |= {"gt_fid_ave", "gt_nc_ave", "gt_apd_multimodal", "gt_apd_multimodal_windows",
                  *(f"gt_{q}" for q in quality)}
    rows = _settings(cfg)["references"]["rows"]
    for r in rows:
        p = REFERENCE_PREFIX.get(r, r + "_")
        per_split |= {f"{p}fid_ave", f"{p}nc_ave", *(f"{p}{q}" for q in quality)}
    return {f"{split}/{m}" for split in cfg.splits for m in per_split}


def validate_eval_config(cfg: DictConfig, files: bool = True) -> None:
    """Check eval.yaml's values before any work (one line naming the key); with ``files`` also that
    ``ckpt`` (task=eval) and ``data.root`` exist. The sweep driver runs it before any trial."""
    from sgm.config_check import check_creatable, get_checked
    from sgm.data.format import SPLITS
    from sgm.errors import ConfigError

    for key in ("data.window_step", "data.crop_px"):  # "ckpt" (the training value), or a number
        if OmegaConf.select(cfg, key) != FROM_CKPT:
            get_checked(cfg, key, int, 1, nullable=key == "data.crop_px")
    for key, kind, low, nullable in (("num_samples", int, 1, False), ("max_windows", int, 1, False),
                                     ("reference_windows", int, 1, False), ("batch_size", int, 1, False),
                                     ("seed", int, None, False), ("collision.stride", int, 1, False),
                                     ("erd.epochs", int, 1, False), ("threads", int, 1, True),
                                     ("erd.workers", int, 1, True), ("bootstrap.replicates", int, 0, True),
                                     ("bootstrap.folds", int, 2, True)):
        get_checked(cfg, key, kind, low, nullable=nullable)
    for key in ("quality", "multimodal"):
        for k, v in (cfg.get(key) or {}).items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0:
                raise ConfigError(f"{key}.{k} must be >= 0, got {v}")
    level = OmegaConf.select(cfg, "bootstrap.level")
    if level is not None and not (isinstance(level, (int, float)) and 0 < level < 1):
        raise ConfigError(f"bootstrap.level must lie in (0, 1), got {level!r}")
    if not list(cfg.splits):
        raise ConfigError("splits is empty: name the test splits to evaluate (e.g. [test, test_view])")
    for s in cfg.splits:
        if s not in SPLITS:
            raise ConfigError(f"splits: {s!r} is not a split; choose from {', '.join(SPLITS)}")
    for key in ("collision.radii_mm", "collision.thresholds", "erd.lengths"):
        vals = list(OmegaConf.select(cfg, key) or [])
        if not vals or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in vals):
            raise ConfigError(f"{key} must be a non-empty list of positive numbers, got {vals}")
    try:
        _settings(cfg)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if cfg.get("out"):
        check_creatable(Path(str(cfg.out)), "out")
    if files:
        if cfg.task == "eval":
            if cfg.ckpt is None:
                raise ConfigError("ckpt is required: the checkpoint to evaluate "
                                  "(e.g. runs/<name>/<time>/checkpoints/final.ckpt)")
            if not Path(str(cfg.ckpt)).is_file():
                raise ConfigError(f"ckpt={cfg.ckpt} does not exist")
        check_root(str(cfg.data.root))


def _settings(cfg: DictConfig) -> dict[str, Any]:
    """The quality / multimodal / reference settings of eval.yaml (their one home) as plain values."""
    q = {k: float(v) for k, v in cfg.quality.items()}
    mm = dict(cfg.multimodal)
    rf = {k: (list(v) if k == "rows" else v) for k, v in cfg.references.items()}
    unknown = [r for r in rf["rows"] if r not in REFERENCE_ROWS]
    if unknown:
        raise ValueError(f"references.rows: unknown rows {unknown}; known: {', '.join(REFERENCE_ROWS)}")
    bs = dict(cfg.bootstrap)
    if int(bs["replicates"]) < 0 or int(bs["folds"]) < 2 or not 0 < float(bs["level"]) < 1:
        raise ValueError(f"bootstrap: replicates must be >= 0, folds >= 2 and 0 < level < 1, got {bs}")
    if int(bs["replicates"]) and int(bs["folds"]) > int(cfg.max_windows):
        raise ValueError(f"bootstrap.folds={bs['folds']} exceeds max_windows={cfg.max_windows}")
    return {"quality": q, "multimodal": mm, "references": rf, "bootstrap": bs}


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
    """Evaluate ``cfg.ckpt`` on ``cfg.splits`` (see the module docstring); writes and returns the
    results. Runs with ``cfg.threads`` torch threads (restored afterwards)."""
    old = torch.get_num_threads()
    threads = cfg.threads
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _evaluate(cfg)
    finally:
        torch.set_num_threads(old)


def _evaluate(cfg: DictConfig) -> dict[str, Any]:
    model = load_model(cfg.ckpt)
    hp = model.hparams
    root = check_root(str(cfg.data.root))
    bundle_path = Path(str(cfg.erd.path)) if cfg.erd.path else default_bundle_path(root)
    if not bundle_path.is_file():
        raise FileNotFoundError(f"no ERD feature extractors at {bundle_path}: train them first with "
                                f"sgm-eval task=train_erd data.root={root}")
    data_js = {e["joint_set"] for e in read_index(root)["sequences"]}
    if data_js != {model.js.name}:
        raise ValueError(f"data.root={root} holds joint set(s) {', '.join(sorted(data_js))}, the checkpoint was "
                         f"trained on {model.js.name}")
    bundle = load_erd_bundle(bundle_path, joint_set=model.js.name)
    windows = window_settings(cfg, hp)
    spec = WindowSpec(int(hp.window_length), windows["window_step"], windows["crop_px"], int(hp.crop_size))
    out_dir = Path(str(cfg.out)) if cfg.out else Path(str(cfg.ckpt)).resolve().parent.parent / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    K = int(cfg.num_samples)
    st = _settings(cfg)
    amp = cfg.erd.amp
    gen = torch.Generator().manual_seed(int(cfg.seed))
    t_all = _Timer()
    with t_all("reference_fid"):
        fid_base, ref_info = reference_fid(bundle, bundle_path, root, spec, int(cfg.reference_windows), int(cfg.seed),
                                           amp=amp, num_threads=None, cache=bool(cfg.cache_reference),
                                           progress=bool(cfg.progress))
    n_ref = int(ref_info["windows"])
    name = str(cfg.name or f"{hp.ablation['name']}")
    dims = {f"erd{e}": int(bundle.feature_dim(e)) for e in bundle.lengths}
    results: dict[str, Any] = {"ckpt": str(cfg.ckpt), "data_root": str(root), "windows": windows, "num_samples": K,
                               "reference_windows": n_ref, "reference_cached": bool(ref_info["cached"]),
                               "feature_dim": dims, "settings": st, "warnings": [], "splits": {}}
    if n_ref <= max(dims.values()):
        msg = (f"Motion FID reference: {n_ref} training windows <= the ERD feature dimension "
               f"{max(dims.values())}: the reference covariance of the longest clips is rank-deficient "
               f"(raise reference_windows)")
        log.warning(msg)
        results["warnings"].append(msg)
    # The ERD features run in a second thread, beside sampling and the collision counts of the main
    # thread: two independent one-thread streams use both cores without the barrier stalls that a
    # two-thread LSTM suffers when another process holds a core.
    pool = ThreadPoolExecutor(max_workers=1) if cfg.feature_thread else None
    try:
        for split in cfg.splits:
            results["splits"][split] = _evaluate_split(cfg, model, root, spec, split, fid_base, n_ref, dims, st,
                                                       name, gen, pool)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    results["seconds"] = {k: round(v, 3) for k, v in t_all.s.items()}
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    (out_dir / "results.md").write_text(defuse_links(results_markdown(results)))  # names: no script links
    plot_results(results, out_dir)
    results["out"] = str(out_dir)
    return results


class _Inline:
    """``ThreadPoolExecutor.submit`` stand-in that runs the call at once (``feature_thread=false``)."""

    class _Done:
        def __init__(self, fn, args):
            self.value = fn(*args)

        def result(self):
            return self.value

    def submit(self, fn, *args):
        return self._Done(fn, args)


def _evaluate_split(cfg: DictConfig, model: SGMModule, root: Path, spec: WindowSpec, split: str, fid_base,
                    n_ref: int, dims: dict[str, int], st: dict[str, Any], name: str, gen: torch.Generator,
                    pool: ThreadPoolExecutor | None) -> dict[str, Any]:
    """One split of ``evaluate``: sample, count, and summarise (the ``results["splits"]`` entry)."""
    K = int(cfg.num_samples)
    js, fps = model.js.name, float(model.fps)
    q, ref_cfg, bs_cfg = st["quality"], st["references"], st["bootstrap"]
    ref_rows = list(ref_cfg["rows"])
    t = _Timer()
    ds = WindowDataset(root, split, spec)
    n = min(len(ds), int(cfg.max_windows))
    idx = torch.randperm(len(ds), generator=gen)[:n].sort().values.tolist()
    geom = WindowGeometry.from_dataset(ds, idx)
    R, F = int(bs_cfg["replicates"]), int(bs_cfg["folds"])
    boot = R > 0
    folds = fold_assignment(n, F, int(cfg.seed)) if boot else None
    with t("fid"):
        fid_fake = fid_base.clone()  # the reference statistics are computed once, for all splits
        fid_gt = fid_base.clone()
        fid_k1 = fid_base.clone()
        fid_ref = {r: fid_base.clone() for r in ref_rows} if ref_cfg["fid"] else {}
        folded = FoldedFeatureSums(fid_fake, F) if boot else None
    radii, thr = tuple(cfg.collision.radii_mm), tuple(cfg.collision.thresholds)
    nc_fold = [NonCollisionRatio(radii, thr, bones=js) for _ in range(F if boot else 1)]
    nc_gt = NonCollisionRatio(radii, thr, bones=js)
    nc_ref = ({r: [NonCollisionRatio(radii, thr, bones=js) for _ in range(F if boot else 1)] for r in ref_rows}
              if ref_cfg["non_collision"] else {})
    acc: dict[str, list] = {k: [] for k in ("gen", "gt", *ref_rows)}
    std_curves, apds, ades, fdes, speed_err = [], [], [], [], []
    feature_time = [0.0]

    def features(fake_flat, real, refs, motion_folds, B):
        t0 = time.perf_counter()
        feats = fid_fake.features(fake_flat)
        if folded is not None:
            folded.update(feats, motion_folds)
        else:
            fid_fake.update_features(feats, real=False)
        fid_k1.update_features(select_motions(feats, range(0, B * K, K)), real=False)
        fid_gt.update(real, real=False)
        for r, m in refs.items():
            if r in fid_ref:
                fid_ref[r].update(m.float(), real=False)
        feature_time[0] += time.perf_counter() - t0

    pending = []
    runner = pool if pool is not None else _Inline()
    bsz = int(cfg.batch_size)
    for s in tqdm(range(0, n, bsz), desc=f"eval {split}", disable=not cfg.progress):
        with t("data"):
            items = [ds[i] for i in idx[s:s + bsz]]
            batch = collate_windows(items)
            clouds = [ds.scene_points(i, stride=int(cfg.collision.stride)) for i in idx[s:s + bsz]]
        with t("sample"):
            out = model.sample(batch, K, seed=int(cfg.seed) * 7919 + s, depth=False)
        fake = out["motion"]  # (B, K, T, J, 3)
        B = fake.shape[0]
        fake_flat = fake.flatten(0, 1)  # sample-major within a window: b * K + k
        real = absolute(real_motion(batch), batch["start_root"])  # (B, T, J, 3)
        g = geom[list(range(s, s + B))]
        refs: dict[str, torch.Tensor] = {}
        if ref_rows:
            with t("references"):
                full = batch["poses"].double() + (batch["start_root"].double()[:, None]
                                                  + batch["traj"].double())[:, :, None]
                refs = reference_motions(full, js, fps, idx[s:s + B], seed=int(cfg.seed), up=g.floor[:, :3],
                                         rows=ref_rows)
        wf = folds[s:s + B] if boot else torch.zeros(B, dtype=torch.long)
        mf = wf.repeat_interleave(K)
        pending.append(runner.submit(features, fake_flat, real, refs, mf, B))
        with t("non_collision"):
            motion_clouds = [c for c in clouds for _ in range(K)]
            for k in torch.unique(mf).tolist():
                sel = (mf == k).nonzero().flatten().tolist()
                nc_fold[k].update(fake_flat[sel], [motion_clouds[i] for i in sel])
            nc_gt.update(real, clouds)
        acc["gen"].append(_quality(fake_flat, js, fps, g.repeat_interleave(K), q, t))
        acc["gt"].append(_quality(real, js, fps, g, q, t))
        for r, m in refs.items():  # float64: a rigid reference keeps exactly 0 jitter / bone spread
            if r in nc_ref:
                with t("non_collision_references"):
                    for k in torch.unique(wf).tolist():
                        sel = (wf == k).nonzero().flatten().tolist()
                        nc_ref[r][k].update(m[sel], [clouds[i] for i in sel])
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
        if len(pending) > 4:  # bound the motions waiting for the feature thread
            with t("wait_features"):
                pending.pop(0).result()
    with t("wait_features"):
        for p in pending:
            p.result()
    t.s["fid_features_thread"] = feature_time[0]
    mm_cfg = st["multimodal"]
    multimodal = None
    if mm_cfg["enabled"]:
        with t("multimodal"):
            multimodal = multimodal_gt_apd(ds, idx, float(mm_cfg["start_radius_m"]), float(mm_cfg["pose_threshold_m"]),
                                           bool(mm_cfg["exclude_overlapping"]), bool(mm_cfg["same_view"]),
                                           int(mm_cfg["max_futures"]), int(cfg.seed))

    def row_quality(key: str) -> dict[str, Any]:
        if not acc[key]:
            return {"quality": None, "scene_collision": None}
        per = _cat([p for p, _ in acc[key]])
        col = _cat([c for _, c in acc[key]])
        return {"quality": summarise(per), "scene_collision": summarise_collisions(col)}

    nc_fake = _merge_nc(nc_fold)
    nc_ref_all = {r: _merge_nc(v) for r, v in nc_ref.items()}
    bootstrap = None
    with t("fid"):
        if folded is not None:
            folded.into(fid_fake)
        res_fake, res_k1, res_gt = fid_fake.compute(), fid_k1.compute(), fid_gt.compute()
        res_ref = {r: m.compute() for r, m in fid_ref.items()}
    if boot:
        with t("bootstrap"):
            bootstrap = _bootstrap(fid_base, folded, nc_fold, acc["gen"], folds, K, R, F, int(cfg.seed),
                                   float(bs_cfg["level"]), res_fake, nc_fake)
            w = bootstrap_weights(F, R, int(cfg.seed))
            for r in ref_rows:  # the same draws: differences to a reference row are paired
                ref_bs: dict[str, Any] = {}
                if r in nc_ref:
                    ref_bs["nc_ave"] = _nc_replicates(nc_ref[r], w, nc_ref_all[r], float(bs_cfg["level"]))
                col = _cat([c for _, c in acc[r]]) if acc[r] else {}
                if col and bool(torch.isfinite(col["any"]).any()):
                    num, den = fold_sums(col["any"], folds, F)
                    ref_bs["exact_collision"] = bs_summary(ratio_replicates(num, den, w), float(num.sum() / den.sum()),
                                                           float(bs_cfg["level"]))
                bootstrap.setdefault("references", {})[r] = ref_bs
    std_curve = torch.stack(std_curves).mean(0).tolist() if std_curves else []
    references = {}
    for r in ref_rows:
        references[r] = {"name": REFERENCE_LABELS[r],
                         "motion_fid": _plain_fid(res_ref[r]) if r in res_ref else None,
                         "non_collision": _plain_nc(nc_ref_all[r].compute()) if r in nc_ref else None,
                         **row_quality(r)}
    return {
        "windows": n,
        "window_index": idx,
        "counts": {"generated_motions": n * K, "generated_motions_k1": n, "gt_motions": n,
                   "reference_windows": n_ref, "feature_dim": dims,
                   "reference_exceeds_feature_dim": bool(n_ref > max(dims.values())),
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
        "bootstrap": bootstrap,
        "seconds": {k: round(v, 3) for k, v in t.s.items()},
    }


def _merge_nc(parts: list[NonCollisionRatio]) -> NonCollisionRatio:
    """One ``NonCollisionRatio`` holding the counts of all per-fold ones (a new object)."""
    out = parts[0].clone()
    for other in parts[1:]:
        out.collision_free = out.collision_free + other.collision_free
        out.total = out.total + other.total
    return out


def _nc_replicates(folds: list[NonCollisionRatio], w: torch.Tensor, merged: NonCollisionRatio,
                   level: float) -> dict[str, Any]:
    """Bootstrap summary of the mean non-collision ratio from per-fold counts (weights ``w``)."""
    cf = torch.stack([m.collision_free.double() for m in folds])  # (F, radii, thresholds)
    tot = torch.stack([m.total.double() for m in folds])  # (F,)
    ratio = (w @ cf.flatten(1)) / (w @ tot).clamp_min(1)[:, None]  # (R, radii * thresholds)
    return bs_summary(ratio.mean(1).numpy(), float(merged.compute()["mean"]), level)


def _bootstrap(fid_base, folded, nc_fold, gen_acc, folds, K, R, F, seed, level, res_fake, nc_fake):
    """Window-bootstrap replicates of the generated row's Motion FID (short/mid/long/ave), mean
    non-collision ratio and exact collision rate (``sgm.metrics.bootstrap``)."""
    w = bootstrap_weights(F, R, seed)
    fid = fid_replicates(fid_base, folded, w)
    out: dict[str, Any] = {"replicates": R, "folds": F, "seed": seed, "level": level,
                           "method": "fold bootstrap over test windows (reference side fixed)"}
    for g in ("short", "mid", "long", "ave"):
        point = res_fake[g]
        out[f"fid_{g}"] = bs_summary(fid[g], float("nan") if point is None else float(point), level)
    out["nc_ave"] = _nc_replicates(nc_fold, w, nc_fake, level)
    col = _cat([c for _, c in gen_acc]) if gen_acc else {}
    if col and bool(torch.isfinite(col["any"]).any()):
        num, den = fold_sums(col["any"], folds.repeat_interleave(K), F)
        out["exact_collision"] = bs_summary(ratio_replicates(num, den, w), float((num.sum() / den.sum())), level)
    return out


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
