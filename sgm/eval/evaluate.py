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

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.root import DataRoot
from sgm.data.summary import data_fingerprint
from sgm.data.windows import WindowSpec, check_root
from sgm.eval import load_model
from sgm.eval.families import (CollisionFamily, DiversityFamily, FidFamily, QualityFamily, Timer, bootstrap, plain_fid,
                               plain_nc, reference_bootstrap)
from sgm.eval.report import results_markdown, write_results  # noqa: F401 (results_markdown: sgm.eval.html reads it here)
from sgm.metrics.bootstrap import group_fold_assignment
from sgm.metrics.controls import CONTROL_LABELS, CONTROLS, other_view_partners, turned, with_scene_of
from sgm.metrics.erd import default_bundle_path, load_erd_bundle, train_erd_bundle
from sgm.metrics.motion_fid import MotionFID, reference_fid
from sgm.metrics.multimodal import multimodal_gt_apd
from sgm.metrics.protocol import pick_windows, sample_seed
from sgm.metrics.reference_rows import REFERENCE_LABELS, REFERENCE_ROWS, reference_motions
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.training.module import SGMModule, absolute, needs_bev, real_motion

log = logging.getLogger("sgm.eval")


def train_erd(cfg: DictConfig) -> dict[str, Any]:
    root = check_root(str(cfg.data.root))
    e = cfg.erd
    path = Path(str(e.path)) if e.path else default_bundle_path(root)
    t0 = time.time()
    _, saved = train_erd_bundle(root, tuple(e.lengths), epochs=int(e.epochs), seed=int(cfg.seed),
                                path=path, progress=bool(cfg.progress), workers=int(e.workers))
    return {"erd_bundle": str(saved), "seconds": time.time() - t0}


def validate_eval_config(cfg: DictConfig, files: bool = True) -> None:
    """Check eval.yaml's values before any work (one line naming the key); with ``files`` also that
    ``ckpt`` (task=eval) and ``data.root`` exist. The sweep driver runs it before any trial."""
    from sgm.training.checks import check_creatable, check_finite, get_checked
    from sgm.data.format import SPLITS
    from sgm.errors import ConfigError

    check_finite(OmegaConf.to_container(cfg, resolve=False))  # NaN / inf in any key

    for key in ("data.window_step", "data.crop_px"):  # "ckpt" (the training value), or a number
        if OmegaConf.select(cfg, key) != FROM_CKPT:
            get_checked(cfg, key, int, 1, nullable=key == "data.crop_px")
    for key, kind, low, nullable in (("num_samples", int, 1, False), ("max_windows", int, 1, False),
                                     ("reference_windows", int, 1, False), ("batch_size", int, 1, False),
                                     ("seed", int, None, False), ("collision.stride", int, 1, False),
                                     ("collision.workers", int, 1, False),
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
    longest = WindowSpec().length - 1  # the generated frames of a window: the longest ERD clip
    for i, v in enumerate(OmegaConf.select(cfg, "erd.lengths") or []):
        if not (isinstance(v, int) and 2 <= v <= longest):
            raise ConfigError(f"erd.lengths[{i}]={v}: an ERD is trained on clips of 2 to {longest} frames (the "
                              "generated frames of a window)")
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
    ctl = {"rows": list(cfg.controls.rows)}
    unknown = [r for r in ctl["rows"] if r not in CONTROLS]
    if unknown:
        raise ValueError(f"controls.rows: unknown rows {unknown}; known: {', '.join(CONTROLS)}")
    bs = dict(cfg.bootstrap)
    if int(bs["replicates"]) < 0 or int(bs["folds"]) < 2 or not 0 < float(bs["level"]) < 1:
        raise ValueError(f"bootstrap: replicates must be >= 0, folds >= 2 and 0 < level < 1, got {bs}")
    if int(bs["replicates"]) and int(bs["folds"]) > int(cfg.max_windows):
        raise ValueError(f"bootstrap.folds={bs['folds']} exceeds max_windows={cfg.max_windows}")
    return {"quality": q, "multimodal": mm, "references": rf, "controls": ctl, "bootstrap": bs}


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
    root = DataRoot.open(str(cfg.data.root))  # checked and read once, handed to every reader below
    bundle_path = Path(str(cfg.erd.path)) if cfg.erd.path else default_bundle_path(root)
    if not bundle_path.is_file():
        raise FileNotFoundError(f"no ERD feature extractors at {bundle_path}: train them first with "
                                f"sgm-eval task=train_erd data.root={root}")
    data_js = root.joint_sets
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
    t_all = Timer()
    with t_all("reference_fid"):
        fid_base, ref_info = reference_fid(bundle, bundle_path, root, spec, int(cfg.reference_windows), int(cfg.seed),
                                           amp=amp, num_threads=None, cache=bool(cfg.cache_reference),
                                           progress=bool(cfg.progress))
    n_ref = int(ref_info["windows"])
    name = str(cfg.name or f"{hp.ablation['name']}")
    dims = {f"erd{e}": int(bundle.feature_dim(e)) for e in bundle.lengths}
    results: dict[str, Any] = {"ckpt": str(cfg.ckpt), "data_root": str(root), "data_fingerprint": data_fingerprint(root),
                               "windows": windows, "num_samples": K,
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
        for split in cfg.splits:  # the windows of every split are drawn in turn from one generator
            ds = WindowDataset(root, split, spec, bev=model.bev_spec if needs_bev(hp.model) else None)
            idx = pick_windows(len(ds), int(cfg.max_windows), gen)
            results["splits"][split] = _evaluate_split(cfg, model, ds, idx, fid_base, n_ref, dims, st, name, pool)
            results["warnings"] += results["splits"][split]["warnings"]
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    results["seconds"] = t_all.rounded()
    write_results(results, out_dir)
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


def _evaluate_split(cfg: DictConfig, model: SGMModule, ds: WindowDataset, idx: list[int], fid_base: MotionFID,
                    n_ref: int, dims: dict[str, int], st: dict[str, Any], name: str,
                    pool: ThreadPoolExecutor | None) -> dict[str, Any]:
    """One split of ``evaluate`` on the windows ``idx`` of ``ds``: wire the metric families
    (``sgm.eval.families``) batch by batch, then collect their summaries (the
    ``results["splits"]`` entry)."""
    K, seed, n = int(cfg.num_samples), int(cfg.seed), len(idx)
    js, fps = model.js.name, float(model.fps)
    ref_cfg, bs_cfg = st["references"], st["bootstrap"]
    ref_rows, ctl_rows = list(ref_cfg["rows"]), list(st["controls"]["rows"])
    t = Timer()
    geom = WindowGeometry.from_dataset(ds, idx)
    sequences = [ds.sequence_name(i) for i in idx]
    folds, F, warnings = None, None, []
    if int(bs_cfg["replicates"]) > 0:
        if len(set(sequences)) >= 2:
            folds, F = group_fold_assignment(sequences, int(bs_cfg["folds"]), seed)
            if F < int(bs_cfg["folds"]):
                warnings.append(f"{ds.split}: bootstrap.folds={bs_cfg['folds']} > the {F} sequences of the "
                                f"evaluated windows: {F} folds of one or more whole sequences")
        else:
            warnings.append(f"{ds.split}: no bootstrap: the evaluated windows come from one sequence")
    partners = (other_view_partners([ds.scene_name(i) for i in idx], sequences, range(n), seed)
                if "other_view" in ctl_rows else None)
    with t("fid"):
        fid = FidFamily(fid_base, K, ref_rows if ref_cfg["fid"] else [], F)
    nc = CollisionFamily(tuple(cfg.collision.radii_mm), tuple(cfg.collision.thresholds), js,
                         ref_rows if ref_cfg["non_collision"] else [], F or 1, ctl_rows,
                         workers=int(cfg.collision.workers))
    quality = QualityFamily(js, fps, st["quality"], t)
    diversity = DiversityFamily(K, model.js.root, fps)
    pending = []
    runner = pool if pool is not None else _Inline()
    bsz = int(cfg.batch_size)
    for s in tqdm(range(0, n, bsz), desc=f"eval {ds.split}", disable=not cfg.progress):
        with t("data"):
            items = [ds[i] for i in idx[s:s + bsz]]
            batch = collate_windows(items)
            clouds = [ds.scene_points(i, stride=int(cfg.collision.stride)) for i in idx[s:s + bsz]]
        with t("sample"):
            out = model.sample(batch, K, seed=sample_seed(seed, s), depth=False)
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
                refs = reference_motions(full, js, fps, idx[s:s + B], seed=seed, up=g.floor[:, :3], rows=ref_rows)
        wf = folds[s:s + B] if folds is not None else torch.zeros(B, dtype=torch.long)
        mf = wf.repeat_interleave(K)
        pending.append(runner.submit(fid.update, fake_flat, real, refs, mf, B))
        with t("non_collision"):
            nc.update_model(fake_flat, real, clouds, K, mf)
        start = batch["start_root"][:, None] + batch["init_pose"]  # (B, J, 3) frame 0, for the start jerk
        quality.update("gen", fake_flat, g.repeat_interleave(K), start.repeat_interleave(K, 0))
        quality.update("gt", real, g, start)
        for r, m in _controls(ctl_rows, model, batch, fake_flat, K, js, idx[s:s + B], seed, sample_seed(seed, s), g,
                              ds, [idx[p] for p in partners[s:s + B]] if partners else None, t).items():
            with t("non_collision_controls"):
                nc.update_control(r, m, clouds, K, mf)
            # a turned sample no longer continues its condition pose: no start jerk
            quality.update(r, m, g.repeat_interleave(K), start.repeat_interleave(K, 0) if r == "other_view" else None)
        for r, m in refs.items():  # float64: a rigid reference keeps exactly 0 jitter / bone spread
            with t("non_collision_references"):
                nc.update_reference(r, m, clouds, wf)
            quality.update(r, m, g)
        with t("diversity"):
            diversity.update(out["traj"], fake, real)
        if len(pending) > 4:  # bound the motions waiting for the feature thread
            with t("wait_features"):
                pending.pop(0).result()
    with t("wait_features"):
        for p in pending:
            p.result()
    t.s["fid_features_thread"] = fid.seconds
    mm_cfg = st["multimodal"]
    multimodal = None
    if mm_cfg["enabled"]:
        with t("multimodal"):
            multimodal = multimodal_gt_apd(ds, idx, float(mm_cfg["start_radius_m"]), float(mm_cfg["pose_threshold_m"]),
                                           bool(mm_cfg["exclude_overlapping"]), bool(mm_cfg["same_view"]),
                                           int(mm_cfg["max_futures"]), seed)
    with t("fid"):
        fid_res = fid.compute()
    boot = None
    if folds is not None:
        with t("bootstrap"):
            boot = bootstrap(fid, fid_res, nc, quality, folds, F, K, bs_cfg, seed)
            if ref_rows:  # the same draws: differences to a reference row are paired
                boot["references"] = reference_bootstrap(ref_rows, nc, quality, folds, F, bs_cfg, seed)
            boot["sequences"] = len(set(sequences))
    references = {r: {"name": REFERENCE_LABELS[r], "motion_fid": plain_fid(fid_res[r]) if r in fid.refs else None,
                      "non_collision": plain_nc(nc.merged(r).compute()) if r in nc.refs else None,
                      **quality.summary(r)} for r in ref_rows}
    return {
        "windows": n,
        "window_index": idx,
        "counts": {"generated_motions": n * K, "generated_motions_k1": n, "gt_motions": n,
                   "reference_windows": n_ref, "feature_dim": dims,
                   "reference_exceeds_feature_dim": bool(n_ref > max(dims.values())),
                   "windows_with_geometry": int(geom.has_geometry.sum())},
        "generated": {"name": name, "motion_fid": plain_fid(fid_res["gen"]), "motion_fid_k1": plain_fid(fid_res["k1"]),
                      "non_collision": plain_nc(nc.merged("gen").compute()), "diversity": diversity.summary(),
                      **quality.summary("gen")},
        "gt": {"name": "GT", "motion_fid": plain_fid(fid_res["gt"]), "non_collision": plain_nc(nc.gt.compute()),
               "diversity": {"multimodal": multimodal}, **quality.summary("gt")},
        "references": references,
        "controls": {r: {"name": CONTROL_LABELS[r], "non_collision": plain_nc(nc.merged(r).compute()),
                         **quality.summary(r)} for r in ctl_rows},
        "bootstrap": boot,
        "warnings": warnings,
        "seconds": t.rounded(),
    }


def _controls(rows: list[str], model: SGMModule, batch: dict[str, torch.Tensor], fake_flat: torch.Tensor, K: int,
              js: str, window_ids: list[int], seed: int, latent_seed: int, geom: WindowGeometry, ds: WindowDataset,
              partner_windows: list[int] | None, t: Timer) -> dict[str, torch.Tensor]:
    """The control rows of one batch (``sgm.metrics.controls``): the model's samples turned by a
    random yaw about the start root, and its samples for the same latents and initial poses
    conditioned on the partner windows' images. (B * K, T, J, 3) each, grouped per window."""
    out: dict[str, torch.Tensor] = {}
    if "turned" in rows:
        with t("controls"):
            out["turned"] = turned(fake_flat, batch["start_root"].repeat_interleave(K, 0), js, window_ids, seed,
                                   up=geom.floor[:, :3].repeat_interleave(K, 0), per_window=K)
    if "other_view" in rows:
        with t("data"):
            partner = collate_windows([ds[i] for i in partner_windows])
        with t("sample"):
            other = model.sample(with_scene_of(batch, partner), K, seed=latent_seed, depth=False)["motion"]
        out["other_view"] = other.flatten(0, 1)
    return out
