"""``sgm-train``: train SGM with Hydra configs (``configs/train.yaml``)."""

from __future__ import annotations

import json
import logging
import sys

import hydra
from omegaconf import DictConfig

from sgm import CONFIG_DIR
from sgm.cli.common import hydra_cli, one_line_errors

log = logging.getLogger("sgm-train")


def precheck(cfg: DictConfig) -> None:
    """Everything that can fail without training, before Hydra writes into ``run_dir``."""
    from sgm.training.train import check_resume_file, check_run_dir, validate_config

    validate_config(cfg)
    check_run_dir(cfg)
    check_resume_file(cfg)


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="train")
@one_line_errors("sgm-train")
def _main(cfg: DictConfig) -> None:
    from sgm.training.checks import check_composed
    from sgm.training.module import DivergenceError
    from sgm.training.train import train

    check_composed("train", cfg, _choices())  # again per job (a multirun skips the precheck)
    _multirun_job_dir(cfg)
    try:
        result = train(cfg)
    except DivergenceError as e:
        print(f"sgm-train: error: {e}", file=sys.stderr)
        sys.exit(3)
    keep = ("run_dir", "checkpoint", "sample_sheet", "fit_seconds", "batches_seen")
    print(json.dumps({k: result[k] for k in keep if k in result}, default=str))


def _choices() -> dict:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    return OmegaConf.to_container(HydraConfig.get().runtime.choices)


def _multirun_job_dir(cfg: DictConfig) -> None:
    """Under ``-m`` every job trains in its own folder, Hydra's job folder
    (``hydra.sweep.dir/<job number>_<name>``), unless the sweep sets ``run_dir`` itself."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get()
    if hc.mode == RunMode.MULTIRUN and not any(o.split("=", 1)[0] == "run_dir" for o in hc.overrides.task):
        cfg.run_dir = hc.runtime.output_dir


def main(argv: list[str] | None = None) -> None:
    hydra_cli("sgm-train", "train", _main, argv, precheck)


if __name__ == "__main__":
    main()
