"""``train(cfg)``: the one training path shared by ``sgm-train``, the tests and the sweeps."""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from sgm.data.datamodule import SceneMotionDataModule
from sgm.data.io import read_index
from sgm.data.windows import check_root, sequence_path
from sgm.metrics.motion_stats import compare_statistics, motion_statistics
from sgm.module import SGMModule, absolute, describe, real_motion

log = logging.getLogger("sgm.train")

ABLATION_KEYS = ("name", "separate", "depth", "projection", "context", "motion_critic")


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key."""


def _image_size(root: Path) -> tuple[int, int]:
    index = read_index(root)
    if not index["sequences"]:
        raise ConfigError(f"data.root={root} holds no sequences")
    with np.load(sequence_path(root, index["sequences"][0]), allow_pickle=False) as z:
        h, w = z["depth"].shape[1:3]
    return int(h), int(w)


def validate_config(cfg: DictConfig) -> None:
    """Check every value that would otherwise fail late (or silently); one line per problem."""
    m, a, d = cfg.model, cfg.ablation, cfg.data
    for k in ABLATION_KEYS:
        if k not in a:
            raise ConfigError(f"ablation.{k} is missing (ablation options: csgn, csgn_split, m, md, mdp, mdc, mdpc)")
    if a.context and not a.depth:
        raise ConfigError("ablation.context=true needs ablation.depth=true: the context critic reads the "
                          "encoder's estimated depth map (C without D is not a valid row)")
    if not m.alpha > 0:
        raise ConfigError(f"model.alpha must be > 0 (metres/frame), got {m.alpha}")
    if not (m.sigma_min > 0 and m.sigma_max > 0):
        raise ConfigError(f"model.sigma_min and model.sigma_max must be > 0, got {m.sigma_min}, {m.sigma_max}")
    if m.sigma_min > m.sigma_max:
        raise ConfigError(f"model.sigma_min={m.sigma_min} is larger than model.sigma_max={m.sigma_max}")
    T = int(d.window_length) - 1
    if T != int(m.T0) * 2 ** int(m.K):
        raise ConfigError(f"data.window_length - 1 = {T} generated frames must equal model.T0 * 2^model.K = "
                          f"{m.T0} * 2^{m.K} = {int(m.T0) * 2 ** int(m.K)}")
    if int(d.crop_size) < 16:
        raise ConfigError(f"data.crop_size must be >= 16 pixels, got {d.crop_size}")
    cc = m.context.crop_size
    if cc is not None and not 0 < int(cc) <= int(d.crop_size):
        raise ConfigError(f"model.context.crop_size={cc} must lie in [1, data.crop_size={d.crop_size}]")
    if m.optim.n_critic < 1:
        raise ConfigError(f"model.optim.n_critic must be >= 1, got {m.optim.n_critic}")
    if cfg.get("max_batches") is not None and int(cfg.max_batches) < 1:
        raise ConfigError(f"max_batches must be >= 1 (or null), got {cfg.max_batches}")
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


def make_datamodule(cfg: DictConfig) -> SceneMotionDataModule:
    d = cfg.data
    return SceneMotionDataModule(
        root=str(d.root), batch_size=int(d.batch_size), num_workers=int(d.num_workers),
        window_length=int(d.window_length), window_step=int(d.window_step),
        crop_px=None if d.crop_px is None else int(d.crop_px), crop_size=int(d.crop_size),
        train_split=d.train_split, val_split=d.val_split, test_splits=tuple(d.test_splits), seed=int(cfg.seed))


def make_module(cfg: DictConfig, dm: SceneMotionDataModule, sample_dir: Path | None) -> SGMModule:
    m = OmegaConf.to_container(cfg.model, resolve=True)
    return SGMModule(
        model=m, ablation=OmegaConf.to_container(cfg.ablation, resolve=True), loss=m["loss"], optim=m["optim"],
        joint_set=dm.joint_set, window_length=int(cfg.data.window_length), crop_size=int(cfg.data.crop_size),
        fps=dm.fps, seed=int(cfg.seed), val_samples=int(cfg.val_samples),
        sample_dir=None if sample_dir is None else str(sample_dir),
        data={"window_step": int(cfg.data.window_step), "crop_px": None if cfg.data.crop_px is None else int(cfg.data.crop_px)})


def wandb_id_of(ckpt: str | Path | None) -> str | None:
    """The wandb run id a checkpoint was logged under (None: no checkpoint, or none recorded)."""
    if ckpt is None or not Path(str(ckpt)).is_file():
        return None
    try:
        state = torch.load(str(ckpt), map_location="cpu", weights_only=True, mmap=True).get("sgm_state") or {}
    except Exception:  # an unreadable checkpoint fails with its own message when Lightning loads it
        return None
    return state.get("wandb_id")


def make_loggers(cfg: DictConfig, run_dir: Path, resume_id: str | None = None):
    """The loggers of ``cfg.logger``. A resumed run (``resume_id``: the id its checkpoint
    recorded) continues the same wandb run (resume="allow")."""
    kind = cfg.logger.kind
    if kind == "none":
        return False
    if kind == "csv":
        from lightning.pytorch.loggers import CSVLogger

        return [CSVLogger(save_dir=str(run_dir), name="csv", version="")]
    if kind == "wandb":
        os.environ.setdefault("WANDB_SILENT", "true")
        os.environ.setdefault("WANDB_DISABLE_GIT", "true")
        from lightning.pytorch.loggers import WandbLogger

        tags = [str(cfg.ablation.name), Path(str(cfg.data.root)).name, *map(str, cfg.logger.tags)]
        if cfg.get("group"):
            tags.append(str(cfg.group))
        kw: dict[str, Any] = {"id": resume_id, "resume": "allow"} if resume_id else {}
        return [WandbLogger(project=cfg.logger.project, save_dir=str(run_dir), offline=bool(cfg.logger.offline),
                            name=str(cfg.name), group=cfg.get("group"), job_type=str(cfg.logger.job_type),
                            tags=list(dict.fromkeys(tags)), config=OmegaConf.to_container(cfg, resolve=True), **kw)]
    raise ConfigError(f"logger.kind={kind!r} is not one of wandb, csv, none")


def _trainer_kwargs(cfg: DictConfig) -> dict[str, Any]:
    t = OmegaConf.to_container(cfg.trainer, resolve=True)
    return {k: v for k, v in t.items() if v is not None or k in ("max_time",)}


@torch.no_grad()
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


def train(cfg: DictConfig, callbacks: list[L.Callback] | None = None, finish_wandb: bool = True) -> dict[str, Any]:
    """Validate, build data/model/trainer from ``cfg``, fit, save, and return a summary dict.

    ``callbacks`` are added to the trainer's (the sweep driver passes its pruning and budget
    callbacks). With ``finish_wandb=False`` the wandb run stays open (``result["wandb_run"]``)
    so that the caller can log evaluation results into the same run and finish it.
    """
    validate_config(cfg)
    L.seed_everything(int(cfg.seed), workers=True)
    run_dir = Path(str(cfg.run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    dm = make_datamodule(cfg)
    dm.setup("fit")  # fails here, before any training, on an empty split
    fast = bool(cfg.trainer.get("fast_dev_run"))
    module = make_module(cfg, dm, None if fast else run_dir / "samples")
    log.info("SGM %s: %s parameters %s", cfg.ablation.name, dm.joint_set, describe(module))
    ckpt = cfg.get("ckpt_path")
    if ckpt == "last":
        ckpt = str(run_dir / "checkpoints" / "last.ckpt")
    loggers = make_loggers(cfg, run_dir, resume_id=wandb_id_of(ckpt) if cfg.logger.kind == "wandb" else None)
    callbacks = list(callbacks or [])
    if cfg.get("max_batches"):
        callbacks.append(StopAfterBatches(int(cfg.max_batches)))
    quick = None
    if not fast:
        from lightning.pytorch.callbacks import ModelCheckpoint

        callbacks.append(ModelCheckpoint(dirpath=str(run_dir / "checkpoints"), save_last=True, save_top_k=0))
        if cfg.get("checkpoint_every"):
            callbacks.append(BatchCheckpoints(run_dir / "checkpoints", int(cfg.checkpoint_every)))
        q = cfg.get("quick_eval")
        if q is not None and int(q.windows) > 0 and dm.val_set is not None:
            from sgm.metrics.erd import default_bundle_path
            from sgm.val_metrics import QuickEval

            quick = QuickEval(windows=int(q.windows), num_samples=int(q.num_samples),
                              reference_windows=int(q.reference_windows), batch_size=int(cfg.data.batch_size),
                              bundle_path=q.bundle_path or default_bundle_path(cfg.data.root), seed=int(cfg.seed))
            callbacks.append(quick)
    trainer = L.Trainer(default_root_dir=str(run_dir), logger=loggers, callbacks=callbacks,
                        enable_checkpointing=not fast, **_trainer_kwargs(cfg))
    result: dict[str, Any] = {"run_dir": str(run_dir), "ablation": cfg.ablation.name}
    evidence = not fast and bool(cfg.sample_sheet) and dm.val_set is not None
    if evidence and ckpt is None:
        result["stats_at_init"] = statistics_on(module, dm.val_dataloader(), seed=int(cfg.seed))
    t0 = time.time()
    try:
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt, weights_only=True)  # resume runs no code from the file
    finally:
        result["fit_seconds"] = time.time() - t0
        result["batches_seen"] = module.batches_seen
        wandb_run = None
        for lg in loggers or []:
            if type(lg).__name__ == "WandbLogger":
                import wandb

                wandb_run = lg.experiment
                if finish_wandb or sys.exc_info()[0] is not None:
                    wandb.finish()
                    wandb_run = None
    if wandb_run is not None:
        result["wandb_run"] = wandb_run
    result["metrics"] = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}
    if quick is not None:
        result["val_history"] = quick.history
    if not fast:
        final = run_dir / "checkpoints" / "final.ckpt"
        trainer.save_checkpoint(final)
        result["checkpoint"] = str(final)
    if evidence:
        result["stats_final"] = statistics_on(module, dm.val_dataloader(), seed=int(cfg.seed))
        result["sample_sheet"] = str(write_sample_sheet(module, dm, run_dir / "samples" / "final.png", int(cfg.seed)))
    if not fast:
        (run_dir / "result.json").write_text(
            json.dumps({k: v for k, v in result.items() if k != "wandb_run"}, indent=1, default=str))
    return result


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
