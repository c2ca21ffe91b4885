"""``train(cfg)``: the one training path shared by ``sgm-train``, the tests and the sweeps."""

from __future__ import annotations

import copy
import logging
import os
import signal
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import Checkpoint
from omegaconf import DictConfig, OmegaConf

from sgm.ablation import check_name as check_ablation_name
from sgm.atomic import CorruptFileError, record_written, share_if_identical, write_json
from sgm.data.datamodule import SceneMotionDataModule
from sgm.data.ground import BevSpec
from sgm.data.io import read_index
from sgm.data.windows import check_root, sequence_path
from sgm.errors import ConfigError, first_line
from sgm.metrics.motion_stats import compare_statistics, motion_statistics
from sgm.models.build import check_arch
from sgm.safe_load import load as safe_load
from sgm.safe_load import safe_globals
from sgm.training.callbacks import make_callbacks
from sgm.training.checkpoint_io import AtomicCheckpointIO
from sgm.training.checks import check_creatable, check_finite, get_checked
from sgm.training.interrupt import LastCheckpoint, StopSignals, TrainingInterrupted, _Stop
from sgm.training.module import SGMModule, absolute, describe, needs_bev, real_motion
from sgm.training.run_dir import check_not_busy, check_replaceable_run, previous_run, replace_previous_run, resume_hint
from sgm.training.schedules import check_schedules
from sgm.training.scene_terms import check_path_terms_train

log = logging.getLogger("sgm.training.train")

ABLATION_KEYS = ("name", "separate", "depth", "projection", "context", "motion_critic")


def _image_size(root: Path) -> tuple[int, int]:
    index = read_index(root)
    if not index["sequences"]:
        raise ConfigError(f"data.root={root} holds no sequences")
    path = sequence_path(root, index["sequences"][0])
    try:
        with np.load(path, allow_pickle=False) as z:
            h, w = z["depth"].shape[1:3]
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise ConfigError(f"{path}: not a readable sequence file ({type(e).__name__}: {first_line(e)})") from None
    return int(h), int(w)


def check_accelerator(cfg: DictConfig) -> None:
    """``trainer.accelerator=gpu`` on a machine without one fails here, in one line."""
    t = cfg.trainer
    acc = str(t.get("accelerator", "auto")).lower()
    if acc in ("gpu", "cuda"):
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ConfigError(f"trainer.accelerator={t.accelerator} but this machine has no CUDA GPU "
                              "(use trainer=cpu)")
        dev = t.get("devices", 1)
        if isinstance(dev, int) and not isinstance(dev, bool) and dev > n:
            raise ConfigError(f"trainer.devices={dev} but this machine has {n} GPU(s)")


#: Trainer arguments that train() sets itself, and where to give them instead
MANAGED_TRAINER_KEYS = {
    "callbacks": "Lightning callbacks come from the callbacks group: callbacks=lr_monitor, "
                 "'callbacks=[lr_monitor,early_stopping]' or +callbacks.<name>._target_=<class>",
    "logger": "the logger comes from the logger group: logger=wandb, logger=csv or logger=none",
    "default_root_dir": "the run's folder is run_dir=...",
    "enable_checkpointing": "checkpoints are train()'s own (checkpoint_every=..., callbacks=best_checkpoint)",
}
#: Trainer arguments Lightning refuses under manual optimisation (every SGM row optimises by hand:
#: n_critic critic steps, then one generator step, per batch)
MANUAL_OPTIMISATION_REFUSES = {"gradient_clip_val": lambda v: v is not None and v > 0,
                               "accumulate_grad_batches": lambda v: v != 1}


def check_trainer_keys(cfg: DictConfig) -> None:
    """``trainer.*`` keys are Lightning Trainer arguments (``+trainer.detect_anomaly=true`` is a
    legitimate addition); a key that is not one, one that train() sets itself
    (``trainer.callbacks``: use the callbacks group) or one that Lightning refuses under manual
    optimisation (``+trainer.gradient_clip_val=1``: every row optimises by hand) fails here, in one
    line, rather than inside the Trainer."""
    import inspect

    known = set(inspect.signature(L.Trainer.__init__).parameters) - {"self"}
    for k in cfg.trainer:
        if k in MANAGED_TRAINER_KEYS:
            raise ConfigError(f"trainer.{k} is set by sgm-train itself: {MANAGED_TRAINER_KEYS[k]}")
        if k in MANUAL_OPTIMISATION_REFUSES and MANUAL_OPTIMISATION_REFUSES[k](cfg.trainer[k]):
            raise ConfigError(f"trainer.{k}={cfg.trainer[k]}: Lightning supports it only under automatic "
                              f"optimisation, and SGM's GAN step optimises manually (n_critic critic steps, then "
                              f"one generator step per batch); leave trainer.{k} out")
        if k not in known:
            import difflib

            near = difflib.get_close_matches(str(k), sorted(known), n=1)
            raise ConfigError(f"trainer.{k} is not a Lightning Trainer argument"
                              f"{f' (did you mean trainer.{near[0]}?)' if near else ''}")


def check_run_dir(cfg: DictConfig) -> Path:
    """``run_dir`` must be creatable, and must not hold another run unless ``overwrite=true`` or the
    run is resumed (``ckpt_path``): two runs' checkpoints and results never share a folder."""
    run_dir = Path(str(cfg.run_dir))
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run_dir={run_dir} is a file, not a folder")
    check_creatable(run_dir, "run_dir")
    check_not_busy(run_dir)  # another sgm-train writing there: one line naming its pid
    if previous_run(run_dir) and not cfg.get("overwrite") and cfg.get("ckpt_path") is None:
        raise ConfigError(f"run_dir={run_dir} holds another run ({previous_run(run_dir)}): choose another "
                          f"run_dir, resume it with {resume_hint(run_dir)}, or replace it with overwrite=true")
    if previous_run(run_dir) and cfg.get("overwrite") and cfg.get("ckpt_path") is None:
        check_replaceable_run(run_dir, files_read(cfg))
    return run_dir


def files_read(cfg: DictConfig) -> dict[str, Any]:
    """The files this training command reads (``overwrite=true`` never deletes them)."""
    q = cfg.get("quick_eval") or {}
    return {"init_from": cfg.get("init_from"), "ckpt_path": cfg.get("ckpt_path") if cfg.get("ckpt_path") != "last" else None,
            "model.scene_encoder.pretrained_path": OmegaConf.select(cfg, "model.scene_encoder.pretrained_path"),
            "quick_eval.bundle_path": q.get("bundle_path"), "data.root": cfg.data.root}


def _prepare_run_dir(cfg: DictConfig) -> Path:
    run_dir = check_run_dir(cfg)
    if cfg.get("overwrite") and cfg.get("ckpt_path") is None and previous_run(run_dir):
        log.warning("%s", replace_previous_run(run_dir, files_read(cfg)))
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"run_dir={run_dir} cannot be created ({e.strerror or first_line(e)})") from None
    return run_dir


def check_resume(cfg: DictConfig, module: SGMModule, ckpt: str) -> None:
    """A resume checkpoint must exist, be a weights-only readable Lightning checkpoint and fit the
    model this configuration builds (not another ablation's or size's)."""
    p = Path(ckpt)
    state = _load_resume(p)
    mine = module.state_dict()
    theirs = state["state_dict"]
    missing = sorted(set(mine) - set(theirs))
    extra = sorted(set(theirs) - set(mine))
    shape = sorted(k for k in set(mine) & set(theirs)
                   if torch.is_tensor(theirs[k]) and tuple(theirs[k].shape) != tuple(mine[k].shape))
    if missing or extra or shape:
        hp = state.get("hyper_parameters") or {}
        was = (hp.get("ablation") or {}).get("name") if isinstance(hp, dict) else None
        what = (f"{len(missing)} missing weights (e.g. {missing[0]})" if missing else
                f"{len(extra)} unexpected weights (e.g. {extra[0]})" if extra else
                f"{len(shape)} weights of another shape (e.g. {shape[0]})")
        raise ConfigError(f"ckpt_path={p} does not fit this configuration (ablation={cfg.ablation.name}"
                          f"{f', checkpoint of ablation={was}' if was else ''}): {what}")


def validate_config(cfg: DictConfig) -> None:
    """Check every value that would otherwise fail late (or silently); one line per problem."""
    m, a, d = cfg.model, cfg.ablation, cfg.data
    check_finite(OmegaConf.to_container(cfg, resolve=False))  # NaN / inf in any key, trainer.* too
    for k in ABLATION_KEYS:
        if k not in a:
            raise ConfigError(f"ablation.{k} is missing (ablation options: csgn, csgn_split, m, md, mdp, mdc, mdpc, "
                              f"hp_gan, two_stage, deterministic)")
    check_ablation_name(OmegaConf.to_container(a, resolve=True))  # a hand-set name must be the flags' row
    try:
        arch = check_arch(OmegaConf.to_container(m, resolve=True), OmegaConf.to_container(a, resolve=True))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if a.context and not a.depth:
        raise ConfigError("ablation.context=true needs ablation.depth=true: the context critic reads the "
                          "encoder's estimated depth map (C without D is not a valid row)")
    if a.projection and OmegaConf.select(cfg, "model.critic.proj_depth") and not a.depth:
        raise ConfigError("model.critic.proj_depth=true needs ablation.depth=true: the projection critic then reads "
                          "the encoder's estimated depth map")
    get_checked(cfg, "model.alpha", float)
    get_checked(cfg, "model.sigma_min", float)
    get_checked(cfg, "model.sigma_max", float)
    get_checked(cfg, "data.window_length", int, 2)
    get_checked(cfg, "model.T0", int, 1)
    get_checked(cfg, "model.K", int, 0)
    get_checked(cfg, "data.crop_size", int)
    if not m.alpha > 0:
        raise ConfigError(f"model.alpha must be > 0 (metres/frame), got {m.alpha}")
    if not (m.sigma_min > 0 and m.sigma_max > 0):
        raise ConfigError(f"model.sigma_min and model.sigma_max must be > 0, got {m.sigma_min}, {m.sigma_max}")
    if m.sigma_min > m.sigma_max:
        raise ConfigError(f"model.sigma_min={m.sigma_min} is larger than model.sigma_max={m.sigma_max}")
    T = int(d.window_length) - 1
    if arch in ("sgm", "deterministic") and T != int(m.T0) * 2 ** int(m.K):  # the recurrent baselines run any T
        raise ConfigError(f"data.window_length - 1 = {T} generated frames must equal model.T0 * 2^model.K = "
                          f"{m.T0} * 2^{m.K} = {int(m.T0) * 2 ** int(m.K)}")
    if int(d.crop_size) < 16:
        raise ConfigError(f"data.crop_size must be >= 16 pixels, got {d.crop_size}")
    cc = m.context.crop_size
    if cc is not None and not 0 < int(cc) <= int(d.crop_size):
        raise ConfigError(f"model.context.crop_size={cc} must lie in [1, data.crop_size={d.crop_size}]")
    if not 0 <= get_checked(cfg, "model.ema.decay", float) < 1:
        raise ConfigError(f"model.ema.decay must lie in [0, 1), got {m.ema.decay}")
    get_checked(cfg, "model.ema.warmup", int, 1)
    get_checked(cfg, "model.ema.start", int, 0)
    get_checked(cfg, "model.optim.n_critic", int, 1)
    get_checked(cfg, "model.optim.critic_warmup", int, 0)
    get_checked(cfg, "max_batches", int, 1, nullable=True)
    get_checked(cfg, "model.optim.lr", float, 0, above=True)
    get_checked(cfg, "model.optim.lr_critic", float, 0, above=True, nullable=True)
    betas = m.optim.betas
    if len(betas) != 2 or not all(isinstance(b, (int, float)) and 0 <= b < 1 for b in betas):
        raise ConfigError(f"model.optim.betas must be two numbers in [0, 1), got {list(betas)}")
    get_checked(cfg, "seed", int)
    get_checked(cfg, "val_samples", int, 1)
    get_checked(cfg, "checkpoint_every", int, 1, nullable=True)
    get_checked(cfg, "last_checkpoint_minutes", float, 0, nullable=True)
    get_checked(cfg, "data.batch_size", int, 1)
    if int(d.batch_size) < 2:
        raise ConfigError(f"data.batch_size must be >= 2, got {d.batch_size} (the scene encoder's batch norm needs "
                          "at least two windows per training batch)")
    get_checked(cfg, "data.num_workers", int, 0)
    get_checked(cfg, "data.window_step", int, 1)
    get_checked(cfg, "data.crop_px", int, 1, nullable=True)
    check_scene_terms(cfg)
    check_schedules(OmegaConf.to_container(cfg.model, resolve=True))  # sgm.training.schedules
    check_accelerator(cfg)
    check_trainer_keys(cfg)
    make_callbacks(cfg)  # every callbacks.* entry builds (one line naming a bad _target_)
    if cfg.logger.kind not in ("wandb", "csv", "none"):
        raise ConfigError(f"logger.kind={cfg.logger.kind!r} is not one of wandb, csv, none")
    pre = m.scene_encoder.pretrained_path
    if pre is not None and not Path(str(pre)).expanduser().is_file():
        raise ConfigError(f"model.scene_encoder.pretrained_path={pre} does not exist (a local torchvision "
                          "resnet18 state dict; nothing is downloaded)")
    root = Path(str(d.root))
    if not root.is_dir():
        raise ConfigError(f"data.root={root} does not exist (build it: sgm-data source=synth out={root})")
    try:
        check_root(root)
        h, w = _image_size(root)
    except (FileNotFoundError, ValueError) as e:
        raise ConfigError(f"data.root={root}: {e}") from None
    if d.crop_px is not None and int(d.crop_px) > min(h, w):
        raise ConfigError(f"data.crop_px={d.crop_px} is larger than the images ({h}x{w}) in data.root={root}")
    from sgm.data.windows import split_entries

    index = read_index(root)
    present = sorted({e.get("split") for e in index["sequences"]})
    if not split_entries(index, d.train_split):
        raise ConfigError(f"data.train_split={d.train_split!r} has no sequences in data.root={root} "
                          f"(splits present: {', '.join(map(str, present))})")
    n_max = max_train_windows(cfg)
    if n_max < int(d.batch_size):
        raise ConfigError(f"data.batch_size={d.batch_size} is larger than the {n_max} windows of the "
                          f"{d.train_split!r} split of data.root={root} (no batch would be trained)")


def max_train_windows(cfg: DictConfig) -> int:
    """Windows of the training split before the validity filter (an upper bound, from the index)."""
    from sgm.data.windows import WindowSpec, split_entries, window_starts

    d = cfg.data
    spec = WindowSpec(int(d.window_length), int(d.window_step))
    return sum(len(window_starts(int(e["num_frames"]), spec)) for e in split_entries(read_index(d.root), d.train_split))


def resume_path(cfg: DictConfig) -> Path | None:
    ckpt = cfg.get("ckpt_path")
    if ckpt is None:
        return None
    return Path(str(cfg.run_dir)) / "checkpoints" / "last.ckpt" if ckpt == "last" else Path(str(ckpt))


def check_resume_file(cfg: DictConfig) -> None:
    """Before any work: the resume checkpoint exists, loads weights-only and is of this ablation."""
    p = resume_path(cfg)
    if p is None:
        return
    state = _load_resume(p)
    hp = state.get("hyper_parameters") if isinstance(state.get("hyper_parameters"), dict) else {}
    was = hp.get("ablation")
    want = OmegaConf.to_container(cfg.ablation, resolve=True)
    if isinstance(was, dict) and was != want:
        diff = sorted(k for k in set(was) | set(want) if was.get(k) != want.get(k))
        raise ConfigError(f"ckpt_path={p} is a checkpoint of ablation={was.get('name')}, not "
                          f"ablation={want.get('name')} (differs in {', '.join(diff)})")
    # a copy restarted after batch s cannot be rebuilt from a checkpoint past s whose copy did not restart
    start = int(OmegaConf.select(cfg, "model.ema.start", default=0) or 0)
    seen = (state.get("sgm_state") or {}).get("batches_seen")
    ema_was = ((hp.get("model") or {}).get("ema") or {}) if isinstance(hp.get("model"), dict) else {}
    if start > 0 and isinstance(seen, int) and seen > start and int(ema_was.get("start", 0)) != start:
        raise ConfigError(f"model.ema.start={start}: ckpt_path={p} is of batch {seen} and its EMA copy did not "
                          f"restart at batch {start}; resume from a checkpoint of batch {start} or before")


def _load_resume(p: Path) -> dict:
    if not p.is_file():
        raise ConfigError(f"ckpt_path={p} does not exist")
    try:
        state = safe_load(p, mmap=True)  # verified first (every record's CRC-32); tensors mapped, not read
    except CorruptFileError as e:
        raise ConfigError(f"ckpt_path={e} (resume from another checkpoint of the run)") from None
    except Exception as e:
        raise ConfigError(f"ckpt_path={p} is not a loadable checkpoint ({type(e).__name__}: {first_line(e)[:200]})") from None
    if not isinstance(state, dict) or not isinstance(state.get("state_dict"), dict):
        raise ConfigError(f"ckpt_path={p} is not a Lightning checkpoint (no state_dict)")
    return state


def check_scene_terms(cfg: DictConfig) -> None:
    """model.scene_terms (beyond the paper; absent from the baselines' model configs)."""
    if OmegaConf.select(cfg, "model.scene_terms") is None:
        return
    for key in ("clearance_weight", "floor_weight", "skate_weight", "radius", "judge_weight", "pace_weight",
                "reach_weight", "jitter_weight"):
        get_checked(cfg, f"model.scene_terms.{key}", float, 0)
    get_checked(cfg, "model.scene_terms.margin", float, 0, above=True)
    get_checked(cfg, "model.scene_terms.vertical_scale", float, 0)
    get_checked(cfg, "model.scene_terms.skate_height", float, 0, above=True)
    get_checked(cfg, "model.scene_terms.skate_speed", float, 0)
    w = get_checked(cfg, "model.scene_terms.negatives", float, 0)
    if w >= 1:
        raise ConfigError(f"model.scene_terms.negatives={w} must be below 1 (a share of the scene critics' fakes)")
    yaw = get_checked(cfg, "model.scene_terms.negatives_min_yaw", float, 0)
    if yaw > 180:
        raise ConfigError(f"model.scene_terms.negatives_min_yaw={yaw} must be at most 180 (degrees)")
    st = cfg.model.scene_terms
    low, high = get_checked(cfg, "model.scene_terms.floor_low", float), get_checked(cfg, "model.scene_terms.floor_high", float)
    if not low < high:
        raise ConfigError(f"model.scene_terms.floor_low={low} must be below floor_high={high}")
    for key in ("ground_frame", "ground_heading", "bev_input"):
        if not isinstance(st[key], bool):
            raise ConfigError(f"model.scene_terms.{key}: expected true or false, got {st[key]!r}")
    if st["ground_heading"] and not st["ground_frame"]:
        raise ConfigError("model.scene_terms.ground_heading=true turns the ground frame's axes: it needs "
                          "model.scene_terms.ground_frame=true")
    moves = OmegaConf.select(cfg, "model.scene_terms.clearance_moves", default="all")
    if moves not in ("all", "path"):
        raise ConfigError(f"model.scene_terms.clearance_moves: expected all or path, got {moves!r}")
    get_checked(cfg, "model.scene_terms.clearance_body_frames", int, 0)
    separate = bool(OmegaConf.select(cfg, "ablation.separate", default=True))
    arch = OmegaConf.select(cfg, "model.arch", default="sgm")
    try:
        check_path_terms_train(OmegaConf.to_container(st, resolve=True), arch == "sgm" and separate)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    signed = OmegaConf.select(cfg, "model.scene_terms.bev.signed", default=False)
    if not isinstance(signed, bool):
        raise ConfigError(f"model.scene_terms.bev.signed: expected true or false, got {signed!r}")
    get_checked(cfg, "model.scene_terms.bev_patch.size", int, 4)
    get_checked(cfg, "model.scene_terms.bev_patch.span", float, 0, above=True)
    get_checked(cfg, "model.scene_terms.bev_patch.height", float, 0)
    try:
        BevSpec.from_config(st.bev)
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"model.scene_terms.bev: {first_line(e)}") from None


def make_datamodule(cfg: DictConfig) -> SceneMotionDataModule:
    d = cfg.data
    st = OmegaConf.select(cfg, "model.scene_terms")
    return SceneMotionDataModule(
        root=str(d.root), batch_size=int(d.batch_size), num_workers=int(d.num_workers),
        window_length=int(d.window_length), window_step=int(d.window_step),
        crop_px=None if d.crop_px is None else int(d.crop_px), crop_size=int(d.crop_size),
        train_split=d.train_split, val_split=d.val_split, test_splits=tuple(d.test_splits), seed=int(cfg.seed),
        flip=bool(d.flip), bev=OmegaConf.to_container(st.bev) if needs_bev(cfg.model) else None)


def make_module(cfg: DictConfig, dm: SceneMotionDataModule, sample_dir: Path | None) -> SGMModule:
    m = OmegaConf.to_container(cfg.model, resolve=True)
    return SGMModule(
        model=m, ablation=OmegaConf.to_container(cfg.ablation, resolve=True), loss=m["loss"], optim=m["optim"],
        joint_set=dm.joint_set, window_length=int(cfg.data.window_length), crop_size=int(cfg.data.crop_size),
        fps=dm.fps, seed=int(cfg.seed), val_samples=int(cfg.val_samples),
        sample_dir=None if sample_dir is None else str(sample_dir),
        data={"window_step": int(cfg.data.window_step), "crop_px": None if cfg.data.crop_px is None else int(cfg.data.crop_px)})


def _sgm_state(ckpt: str | Path | None) -> dict:
    """A checkpoint's ``sgm_state`` ({} without a checkpoint or an unreadable one)."""
    if ckpt is None or not Path(str(ckpt)).is_file():
        return {}
    try:
        return safe_load(str(ckpt), mmap=True).get("sgm_state") or {}
    except Exception:  # an unreadable checkpoint fails with its own message when Lightning loads it
        return {}


def make_loggers(cfg: DictConfig, run_dir: Path, resume_id: str | None = None, resume_step: int | None = None):
    """The loggers of ``cfg.logger``. A resumed run (``resume_id``: the id its checkpoint
    recorded) continues the same wandb run (resume="allow"); with csv, ``resume_step`` (its
    batch count) keeps the rows that the earlier processes logged before it."""
    kind = cfg.logger.kind
    if kind == "none":
        return False
    if kind == "csv":
        from sgm.training.csv_log import ResumableCSVLogger

        return [ResumableCSVLogger(save_dir=str(run_dir), name="csv", version="", resume_step=resume_step)]
    if kind == "wandb":
        os.environ.setdefault("WANDB_SILENT", "true")
        os.environ.setdefault("WANDB_DISABLE_GIT", "true")
        from lightning.pytorch.loggers import WandbLogger

        from sgm.training.wandb_run import new_run_id, run_group

        tags = [str(cfg.ablation.name), Path(str(cfg.data.root)).name, *map(str, cfg.logger.tags)]
        if cfg.get("group"):
            tags.append(str(cfg.group))
        run_id = resume_id or new_run_id()  # known before the run starts: the default group names it
        kw: dict[str, Any] = {"id": run_id, "resume": "allow"} if resume_id else {"id": run_id}
        return [WandbLogger(project=cfg.logger.project, save_dir=str(run_dir), offline=bool(cfg.logger.offline),
                            name=str(cfg.name), group=run_group(cfg, run_id), job_type=str(cfg.logger.job_type),
                            tags=list(dict.fromkeys(tags)), config=OmegaConf.to_container(cfg, resolve=True), **kw)]
    raise ConfigError(f"logger.kind={kind!r} is not one of wandb, csv, none")


def _trainer_kwargs(cfg: DictConfig) -> dict[str, Any]:
    t = OmegaConf.to_container(cfg.trainer, resolve=True)
    return {k: v for k, v in t.items() if v is not None or k in ("max_time",)}


def make_trainer(cfg: DictConfig, run_dir: Path, loggers, callbacks: list, fast: bool) -> L.Trainer:
    """The Lightning Trainer of ``cfg.trainer``; its refusals name the ``trainer.*`` key."""
    kw = _trainer_kwargs(cfg)
    kw.setdefault("plugins", [AtomicCheckpointIO()])  # every checkpoint save atomic, every load verified
    try:
        return L.Trainer(default_root_dir=str(run_dir), logger=loggers, callbacks=callbacks,
                         enable_checkpointing=not fast, **kw)
    except TypeError as e:
        bad = [k for k in kw if f"'{k}'" in str(e)]
        if bad:
            raise ConfigError(f"trainer.{bad[0]} is not a Lightning Trainer argument") from None
        raise
    except (ValueError, MisconfigurationException) as e:
        keys = [k for k in kw if k in str(e)] or ["accelerator", "devices", "precision"]
        raise ConfigError(f"trainer ({', '.join(f'trainer.{k}={kw.get(k)}' for k in keys)}): "
                          f"{first_line(e)}") from None


@torch.no_grad()
def early_stop_record(callbacks: list, batch: int) -> dict[str, Any] | None:
    """What stopped the run when an ``EarlyStopping`` callback did (its monitor, best value and the
    batch it stopped at), so that a converged run says so in ``result.json``; None otherwise."""
    from lightning.pytorch.callbacks import EarlyStopping

    for cb in callbacks:
        reason = getattr(cb, "stopping_reason", None)
        if isinstance(cb, EarlyStopping) and reason is not None and reason.name != "NOT_STOPPED":
            best = cb.best_score
            return {"monitor": cb.monitor, "reason": reason.name.lower(), "message": cb.stopping_reason_message,
                    "best": float(best) if torch.is_tensor(best) else best, "patience": int(cb.patience),
                    "min_delta": abs(float(cb.min_delta)), "at_batch": int(batch)}
    return None


def statistics_on(module: SGMModule, loader, max_batches: int = 8, seed: int = 0) -> dict[str, float]:
    """Generated-vs-real motion statistics (sgm.metrics.motion_stats) on a few batches."""
    was_training = module.training
    module.eval()
    fakes, reals = [], []
    for i, batch in enumerate(loader):
        if i >= max_batches:
            break
        batch = {k: v.to(module.device) if torch.is_tensor(v) else v for k, v in batch.items()}
        fakes.append(module.sample(batch, 1, seed=seed + i)["motion"][:, 0].float().cpu())
        reals.append(absolute(real_motion(batch), batch["start_root"]).float().cpu())
    module.train(was_training)
    js, fps = module.js.name, module.fps
    return compare_statistics(motion_statistics(torch.cat(fakes), js, fps), motion_statistics(torch.cat(reals), js, fps))


class BatchCheckpoints(L.Callback):
    """``<dir>/batch_000200.ckpt`` ... every ``every`` generator steps (beside last / final), so
    that any point of a run can be evaluated with sgm-eval (choose it from ``val_history``)."""

    def __init__(self, dirpath: Path, every: int):
        self.dirpath, self.every = Path(dirpath), int(every)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        n = pl_module.batches_seen
        if n % self.every == 0 and trainer.is_global_zero:
            trainer.save_checkpoint(self.dirpath / f"batch_{n:06d}.ckpt")


class StopAfterBatches(L.Callback):
    """Stop after ``max_batches`` generator steps (the module's own counter): Lightning's
    ``max_steps`` counts every optimizer step, n_critic + 1 per batch."""

    def __init__(self, max_batches: int):
        self.max_batches = int(max_batches)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if pl_module.batches_seen >= self.max_batches:
            trainer.should_stop = True


class StopState(Checkpoint):
    """The checkpoint of the batch at whose end the run was told to stop (``max_batches``, the Timer
    of ``trainer.max_time``, a sweep's time budget), as ``trainer.save_checkpoint`` would have
    written it then; ``train`` writes it as ``final.ckpt`` / ``last.ckpt``. Once Lightning has
    stopped it counts the epoch as completed, so a checkpoint saved after ``fit`` resumes into a
    new epoch, and a run extended past its end (``max_batches`` or ``max_time`` raised,
    ``ckpt_path=last``) would train on other windows than the longer run from scratch
    (docs/results/scene_probes.md, round 13).

    A ``Checkpoint`` subclass only so that Lightning calls it after every other callback, the
    Timer it appends for ``max_time`` included (callback connector: checkpoint callbacks last)."""

    def __init__(self):
        self.state: dict[str, Any] | None = None
        self.batches: int | None = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.should_stop and self.state is None:  # copied: nothing may change it after this batch
            self.state = copy.deepcopy(trainer._checkpoint_connector.dump_checkpoint())
            self.batches = int(pl_module.batches_seen)

    def of_batch(self, batches: int) -> dict[str, Any] | None:
        """The kept state if the run's last batch is the one it was kept at (a stop request that
        Lightning overrode, e.g. below ``min_steps``, trained on: then None)."""
        return self.state if self.batches == int(batches) else None


def train(cfg: DictConfig, callbacks: list[L.Callback] | None = None, finish_wandb: bool = True) -> dict[str, Any]:
    """``_train`` (below), and a wandb run it left open when it failed after fitting is finished."""
    try:
        return _train(cfg, callbacks, finish_wandb)
    except BaseException:
        import wandb

        if wandb.run is not None:
            wandb.finish()
        raise


def _train(cfg: DictConfig, callbacks: list[L.Callback] | None = None, finish_wandb: bool = True) -> dict[str, Any]:
    """Validate, build data/model/trainer from ``cfg``, fit, save, and return a summary dict (``_run``).

    ``callbacks`` are added to the trainer's (the sweep driver passes its pruning and budget
    callbacks). With ``finish_wandb=False`` the wandb run stays open (``result["wandb_run"]``)
    so that the caller can log evaluation results into the same run and finish it.

    The run holds its run_dir's lock throughout (``sgm.training.run_dir``); SIGTERM / SIGINT save
    ``last.ckpt`` and raise ``TrainingInterrupted`` (``sgm.training.interrupt``).
    """
    from sgm.training.run_dir import session

    validate_config(cfg)
    with StopSignals() as signals, session(check_run_dir(cfg)):
        return _run(cfg, callbacks, finish_wandb, signals)


def _run(cfg: DictConfig, callbacks: list[L.Callback] | None, finish_wandb: bool, signals: StopSignals) -> dict[str, Any]:
    L.seed_everything(int(cfg.seed), workers=True)
    run_dir = _prepare_run_dir(cfg)
    dm = make_datamodule(cfg)
    dm.setup("fit")  # fails here, before any training, on an empty split
    n_train = len(dm.train_set)
    if n_train < int(cfg.data.batch_size):
        # drop_last would leave no batch: a run of 0 steps that writes an untrained final.ckpt
        raise ConfigError(f"data.batch_size={cfg.data.batch_size} is larger than the {n_train} windows of the "
                          f"{cfg.data.train_split!r} split of data.root={cfg.data.root}")
    fast = bool(cfg.trainer.get("fast_dev_run"))
    module = make_module(cfg, dm, None if fast else run_dir / "samples")
    init_report = None
    if cfg.get("init_from"):
        from sgm.training.init_from import init_from_checkpoint

        if cfg.get("ckpt_path"):
            raise ConfigError("give init_from (weights only, a new run) or ckpt_path (resume), not both")
        init_report = init_from_checkpoint(module, cfg.init_from)
    log.info("SGM %s (model.arch=%s): %s parameters %s", cfg.ablation.name, module.arch, dm.joint_set,
             describe(module))
    ckpt = cfg.get("ckpt_path")
    if ckpt == "last":
        ckpt = str(run_dir / "checkpoints" / "last.ckpt")
    loggers = _recorded_loggers(cfg, run_dir, ckpt)
    callbacks = list(callbacks or [])
    if cfg.get("max_batches"):
        callbacks.append(StopAfterBatches(int(cfg.max_batches)))
    quick = None
    if not fast:
        from lightning.pytorch.callbacks import ModelCheckpoint

        callbacks.append(ModelCheckpoint(dirpath=str(run_dir / "checkpoints"), save_last=True, save_top_k=0,
                                         enable_version_counter=False))  # last.ckpt is LastCheckpoint's too
        stop_state = StopState()
        callbacks.append(stop_state)
    last = LastCheckpoint(None if fast else run_dir / "checkpoints" / "last.ckpt", cfg.get("last_checkpoint_minutes"),
                          signals)
    callbacks.append(last)
    if not fast:
        if cfg.get("checkpoint_every"):
            callbacks.append(BatchCheckpoints(run_dir / "checkpoints", int(cfg.checkpoint_every)))
        q = cfg.get("quick_eval")
        if q is not None and int(q.windows) > 0 and dm.val_set is not None:
            from sgm.config import compose
            from sgm.metrics.erd import default_bundle_path
            from sgm.training.quick_eval import QuickEval

            ev = compose("eval")  # the radii and quality thresholds of sgm-eval, so val/ and test/ agree
            quick = QuickEval(windows=int(q.windows), num_samples=int(q.num_samples),
                              reference_windows=int(q.reference_windows), batch_size=int(cfg.data.batch_size),
                              bundle_path=q.bundle_path or default_bundle_path(cfg.data.root), seed=int(cfg.seed),
                              amp=q.amp, radii_mm=tuple(ev.collision.radii_mm),
                              thresholds=tuple(ev.collision.thresholds),
                              quality={k: float(v) for k, v in ev.quality.items()})
            callbacks.append(quick)
    callbacks += make_callbacks(cfg)  # the callbacks group's (configs/callbacks/), after the built-in ones
    trainer = make_trainer(cfg, run_dir, loggers, callbacks, fast)
    if ckpt is not None:
        check_resume(cfg, module, str(ckpt))
    result: dict[str, Any] = {"run_dir": str(run_dir), "ablation": cfg.ablation.name}
    if init_report is not None:
        result["init_from"] = init_report
    evidence = not fast and bool(cfg.sample_sheet) and dm.val_set is not None
    if evidence and ckpt is None:
        result["stats_at_init"] = statistics_on(module, dm.val_dataloader(), seed=int(cfg.seed))
    t0 = time.time()
    try:
        with safe_globals():  # resume runs no code from the file
            _fit(trainer, module, dm, ckpt, last, signals, run_dir)
    finally:
        result["fit_seconds"] = time.time() - t0
        result["batches_seen"] = module.batches_seen
        wandb_run = None
        for lg in loggers or []:
            if type(lg).__name__ == "WandbLogger":
                import wandb

                wandb_run = lg.experiment
                if sys.exc_info()[0] is not None:  # else it stays open for the run's artifacts (below)
                    wandb.finish()
                    wandb_run = None
    result["metrics"] = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}
    if quick is not None:
        result["val_history"] = quick.history
    stopped = early_stop_record(trainer.callbacks, module.batches_seen)
    if stopped:
        result["stopped_early"] = stopped
    if not fast:
        final = run_dir / "checkpoints" / "final.ckpt"
        state = stop_state.of_batch(module.batches_seen)
        if state is not None:  # told to stop mid-run: the last batch's state, so that an extension continues its epoch
            for path in (final.with_name("last.ckpt"), final):
                trainer.strategy.save_checkpoint(state, path)
            trainer.strategy.barrier("final.ckpt")
        else:
            trainer.save_checkpoint(final)
        # last.ckpt of the last batch usually holds the same bytes: one file on disk, two names
        share_if_identical(final, final.with_name("last.ckpt"))
        result["checkpoint"] = str(final)
        io_seconds = trainer.strategy.checkpoint_io.seconds if isinstance(trainer.strategy.checkpoint_io,
                                                                         AtomicCheckpointIO) else []
        result["checkpoint_write_seconds"] = [round(x, 3) for x in io_seconds]
    if evidence:
        result["stats_final"] = statistics_on(module, dm.val_dataloader(), seed=int(cfg.seed))
        result["sample_sheet"] = str(write_sample_sheet(module, dm, run_dir / "samples" / "final.png", int(cfg.seed)))
    if not fast:
        write_json(run_dir / "result.json", {k: v for k, v in result.items() if k != "wandb_run"}, indent=1, default=str)
    if wandb_run is not None:
        _finish_wandb(wandb_run, run_dir, result, finish_wandb)
    return result


def _finish_wandb(run, run_dir: Path, result: dict[str, Any], finish: bool) -> None:
    """The run's outputs as wandb artifacts (sgm.training.wandb_run); then finish the run, or hand
    it to the caller as ``result["wandb_run"]`` (``finish_wandb=False``)."""
    import wandb

    from sgm.training.wandb_run import log_training_outputs

    try:
        log_training_outputs(run, run_dir, result)
    finally:
        if finish:
            wandb.finish()
        else:
            result["wandb_run"] = run


def _fit(trainer: L.Trainer, module: SGMModule, dm, ckpt, last: LastCheckpoint, signals: StopSignals,
         run_dir: Path) -> None:
    """``trainer.fit`` where a stop signal (SIGTERM / SIGINT) ends in ``TrainingInterrupted`` with
    ``last.ckpt`` saved at the end of the batch it arrived in (``sgm.training.interrupt``)."""
    try:
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt, weights_only=True)
    except (_Stop, TrainingInterrupted, SystemExit) as e:  # Lightning turns a KeyboardInterrupt into sys.exit(1)
        if signals.signum is None and not isinstance(e, _Stop):
            raise
        raise TrainingInterrupted(signals.signum or signal.SIGINT, run_dir, last.saved, module.batches_seen) from None
    if signals.signum is not None:  # the signal came after the last batch: save where the loop ended
        last.save(trainer)
        raise TrainingInterrupted(signals.signum, run_dir, last.saved, module.batches_seen)


def _recorded_loggers(cfg: DictConfig, run_dir: Path, ckpt):
    """``make_loggers``, with what the loggers create in run_dir listed in its manifest."""
    from sgm.training.run_dir import record_new

    if cfg.logger.kind == "csv":
        for f in ("metrics.csv", "hparams.yaml"):
            record_written(run_dir / "csv" / f)
    before = {p.name for p in (run_dir / "wandb").iterdir()} if (run_dir / "wandb").is_dir() else set()
    state = _sgm_state(ckpt) if cfg.logger.kind in ("wandb", "csv") else {}  # only these loggers resume
    resume_step = int(state["batches_seen"]) if "batches_seen" in state else None
    loggers = make_loggers(cfg, run_dir, resume_id=state.get("wandb_id") if cfg.logger.kind == "wandb" else None,
                           resume_step=resume_step)
    for lg in loggers or []:
        if type(lg).__name__ == "WandbLogger":
            _ = lg.experiment  # wandb creates its run folder now
            record_new(run_dir, "wandb", before)
    return loggers


@torch.no_grad()
def write_sample_sheet(module: SGMModule, dm: SceneMotionDataModule, path: Path, seed: int = 0) -> Path:
    """Samples for the first windows of the first test split (val if none), drawn on the crops."""
    from sgm.viz import sample_sheet

    loaders = dm.test_dataloader() or [dm.val_dataloader()]
    batch = next(iter(loaders[0]))
    module.eval()
    batch = {k: v.to(module.device) if torch.is_tensor(v) else v for k, v in batch.items()}
    out = module.sample(batch, 4, seed=seed)
    real = absolute(real_motion(batch), batch["start_root"])
    sample_sheet(batch["rgb"].float().cpu().numpy(), batch["intrinsics"].float().cpu().numpy(),
                 real.float().cpu().numpy(), out["motion"].float().cpu().numpy(), module.js.name, path,
                 title=f"{module.hparams.ablation['name']}: 4 samples per test condition")
    return path
