"""``sgm-eval``: Motion FID, non-collision and diversity of a checkpoint; or train the ERDs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sgm import CONFIG_DIR
from sgm.cli.common import hydra_cli, one_line_errors

TASKS = ("eval", "train_erd")


def precheck(cfg: DictConfig) -> None:
    """The task and every eval.yaml value, before any model or data is loaded."""
    if cfg.task not in TASKS:
        raise ValueError(f"task={cfg.task!r} is not one of {', '.join(TASKS)}")
    from sgm.eval.evaluate import validate_eval_config

    validate_eval_config(cfg)


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="eval")
@one_line_errors("sgm-eval")
def _main(cfg: DictConfig) -> None:
    if cfg.task not in TASKS:
        raise ValueError(f"task={cfg.task!r} is not one of {', '.join(TASKS)}")
    if cfg.task == "train_erd":
        from sgm.eval.evaluate import train_erd

        print(json.dumps(train_erd(cfg)))
        return
    if cfg.ckpt is None:
        raise ValueError("ckpt is required: the checkpoint to evaluate (e.g. runs/<name>/<time>/checkpoints/final.ckpt)")
    from sgm.eval.evaluate import evaluate

    res = evaluate(cfg)
    print((Path(res["out"]) / "results.md").read_text())
    out = {"out": res["out"]}
    from sgm.eval.wandb_log import log_eval_run

    wandb_dir = log_eval_run(cfg, res)  # eval.yaml's wandb: a job_type=eval run in the training run's group
    if wandb_dir is not None:
        out["wandb"] = str(wandb_dir)
    if cfg.get("html"):
        from sgm.eval.html import eval_page

        out["html"] = str(eval_page(res["out"], samples=int(cfg.html_samples), seed=int(cfg.seed), ckpt=str(cfg.ckpt),
                                    data_root=str(cfg.data.root)))
    print(json.dumps(out), file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    hydra_cli("sgm-eval", "eval", _main, argv, precheck)


if __name__ == "__main__":
    main()
