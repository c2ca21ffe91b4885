"""What a training run puts into wandb beyond Lightning's logger: its group, and its outputs as
artifacts once the run is done.

- **Group.** Every training run is in a wandb group, so that its evaluations (``sgm-eval``,
  ``job_type=eval``) appear beside it: ``group=...`` when given (the sweep driver gives the sweep's
  name), else the run's own ``<name>-<wandb id>``. The checkpoint records the group and the project
  (``sgm_state``), and ``sgm-eval`` logs into them.
- **Artifacts.** The final checkpoint (type ``model``, aliases ``latest`` and ``final``) with the
  run's ``result.json``, and the final sample sheet as ``samples/final`` (an image). The
  checkpoint is referenced, not copied (``policy="immutable"``): offline, ``wandb sync`` uploads
  it from ``<run_dir>/checkpoints/final.ckpt``, so keep that file until then.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from omegaconf import DictConfig


def new_run_id() -> str:
    """A fresh wandb run id (8 lowercase letters and digits, as wandb's own)."""
    import secrets
    import string

    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


def run_group(cfg: DictConfig, run_id: str) -> str:
    """The wandb group of a training run: ``cfg.group`` or the run's own ``<name>-<id>``."""
    return str(cfg.group) if cfg.get("group") else f"{cfg.name}-{run_id}"


def artifact_name(text: str) -> str:
    """A wandb artifact name (letters, digits, ``-``, ``_``, ``.``) from a run name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_.") or "run"


def log_training_outputs(run, run_dir: Path, result: dict[str, Any]) -> None:
    """The final checkpoint (+ result.json) as a ``model`` artifact and the final sample sheet as
    an image, into the open wandb ``run``."""
    import wandb

    if type(run).__name__ == "DummyExperiment":  # a DDP rank other than 0 logs nothing
        return
    final = Path(result.get("checkpoint") or "")
    if final.is_file():
        meta = {k: result[k] for k in ("ablation", "batches_seen", "fit_seconds", "run_dir") if k in result}
        art = wandb.Artifact(artifact_name(f"model-{run.name or run.id}"), type="model", metadata=meta,
                             description="final checkpoint of an sgm-train run (sgm-eval ckpt=<it>)")
        art.add_file(str(final), name="final.ckpt", policy="immutable")
        if (run_dir / "result.json").is_file():
            art.add_file(str(run_dir / "result.json"), name="result.json")
        run.log_artifact(art, aliases=["latest", "final"])
    sheet = result.get("sample_sheet")
    if sheet and Path(sheet).is_file():
        run.log({"samples/final": wandb.Image(str(sheet), caption="4 samples per test condition, after training")})
