"""An evaluation in wandb: ``sgm-eval``'s own run beside the training run, and what a sweep
trial logs into its training run.

``log_evaluation`` puts one evaluation into an open run: every flat metric as
``eval/<split>/<metric>`` (history and summary), the paper's table as ``eval/results`` and the
table of what users see (model, GT, scene-agnostic rows) as ``eval/quality`` (``wandb.Table``),
``plots.png`` as the image ``eval/plots``, and ``results.json`` + ``results.md`` as an artifact
of type ``evaluation``.

``log_eval_run`` is ``sgm-eval``'s: a run with ``job_type=eval`` in the training run's group and
project (both recorded in the checkpoint; ``wandb.group`` / ``wandb.project`` in eval.yaml
override them), written offline under ``<out>/wandb/`` by default (``wandb.offline``), tagged with
the row, the data root's folder name and ``eval``. ``wandb.enabled=false`` logs nothing.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf


def log_evaluation(run, results: dict[str, Any], eval_dir: Path, metrics: dict[str, float] | None = None) -> None:
    """One evaluation (``evaluate``'s results, written into ``eval_dir``) into the open ``run``."""
    import wandb

    from sgm.eval.columns import flat_metrics, wandb_quality_rows, wandb_rows
    from sgm.training.wandb_run import artifact_name

    metrics = flat_metrics(results) if metrics is None else metrics
    run.log({f"eval/{k}": v for k, v in metrics.items() if math.isfinite(v)})
    for k, v in metrics.items():
        run.summary[f"eval/{k}"] = v
    cols, data = wandb_rows(results)
    qcols, qdata = wandb_quality_rows(results)
    media: dict[str, Any] = {"eval/results": wandb.Table(columns=cols, data=data),
                             "eval/quality": wandb.Table(columns=qcols, data=qdata)}
    if (eval_dir / "plots.png").is_file():
        media["eval/plots"] = wandb.Image(str(eval_dir / "plots.png"))
    run.log(media)
    files = [eval_dir / n for n in ("results.json", "results.md") if (eval_dir / n).is_file()]
    if files:
        art = wandb.Artifact(artifact_name(f"eval-{run.name or run.id}"), type="evaluation",
                             metadata={"ckpt": results.get("ckpt"), "data_root": results.get("data_root"),
                                       "splits": list(results.get("splits", {}))},
                             description="sgm-eval results (results.json, results.md)")
        for f in files:
            art.add_file(str(f), name=f.name)
        run.log_artifact(art, aliases=["latest"])


def training_run_of(ckpt: str | Path) -> dict[str, str]:
    """The wandb id, group and project a checkpoint's training run logged under (those it has)."""
    from sgm.safe_load import load as safe_load

    try:
        state = safe_load(str(ckpt), mmap=True).get("sgm_state") or {}
    except Exception:
        return {}
    return {k[len("wandb_"):]: str(v) for k, v in state.items() if k in ("wandb_id", "wandb_group", "wandb_project")}


def log_eval_run(cfg: DictConfig, results: dict[str, Any]) -> Path | None:
    """``sgm-eval``'s wandb run (see the module docstring); returns its folder (None: off)."""
    w = cfg.get("wandb")
    if w is None or not w.enabled:
        return None
    os.environ.setdefault("WANDB_SILENT", "true")
    os.environ.setdefault("WANDB_DISABLE_GIT", "true")
    import wandb

    out = Path(results["out"])
    train_run = training_run_of(cfg.ckpt)
    row = str(results["splits"][next(iter(results["splits"]))]["generated"]["name"])
    group = w.group or train_run.get("group")
    name = f"{group or row}-eval"
    tags = list(dict.fromkeys([row, Path(str(results.get("data_root", cfg.data.root))).name, "eval"]))
    config = {"eval": OmegaConf.to_container(cfg, resolve=True), "ckpt": str(cfg.ckpt),
              "train_run_id": train_run.get("id")}
    run = wandb.init(project=str(w.project or train_run.get("project") or "sgm"), group=group, job_type="eval",
                     name=name, tags=tags, dir=str(out), mode="offline" if w.offline else "online", config=config)
    folder = Path(run.dir).parent  # <out>/wandb/offline-run-<time>-<id>
    try:
        log_evaluation(run, results, out)
    finally:
        run.finish()
    return folder
