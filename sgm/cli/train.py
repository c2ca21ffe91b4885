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
    _hold_run_dir(cfg)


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
    except KeyboardInterrupt as e:  # SIGTERM / SIGINT (sgm.training.interrupt): one line, 128 + the signal
        _interrupted(e, cfg)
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


def _hold_run_dir(cfg: DictConfig) -> None:
    """Before Hydra writes its files into run_dir: remember what the folder held, and take its lock
    (one writer per run_dir: a second sgm-train fails here, in one line naming the holder)."""
    from sgm.training.run_dir import acquire, note_before, state_of

    before = state_of(cfg.run_dir)
    acquire(cfg.run_dir)  # first: a command refused here never cleans up after another's run
    note_before(cfg.run_dir, before)


def _interrupted(e: KeyboardInterrupt, cfg: DictConfig) -> None:
    from sgm.training.interrupt import TrainingInterrupted

    from pathlib import Path

    if not isinstance(e, TrainingInterrupted):
        e = TrainingInterrupted(2)
    last = Path(str(cfg.run_dir)) / "checkpoints" / "last.ckpt"
    if not e.saved and last.is_file():  # stopped outside the training loop (start-up, the final files)
        e = TrainingInterrupted(e.signum, cfg.run_dir, last, e.batches)
    if e.saved:
        print(f"sgm-train: {e.describe()}; resume with: {resume_command(_ARGV, cfg.run_dir)}", file=sys.stderr)
    else:
        print(f"sgm-train: {e.describe()}; run the same command again to start over", file=sys.stderr)
    sys.exit(e.exit_code)


_ARGV: list[str] = []


def resume_command(argv: list[str], run_dir) -> str:
    """The command line that resumes this run: the same arguments without overwrite / init_from /
    ckpt_path / run_dir, then ``run_dir=<this run's> ckpt_path=last``."""
    import shlex

    drop = ("overwrite=", "init_from=", "ckpt_path=", "run_dir=", "+overwrite=", "+ckpt_path=")
    keep = [a for a in argv if not a.startswith(drop)]
    return " ".join(["sgm-train", *map(shlex.quote, keep), shlex.quote(f"run_dir={run_dir}"), "ckpt_path=last"])


def main(argv: list[str] | None = None) -> None:
    from sgm.training.run_dir import finish_command

    _ARGV[:] = list(sys.argv[1:] if argv is None else argv)
    ok = False
    try:
        hydra_cli("sgm-train", "train", _main, argv, precheck)
        ok = True
    except SystemExit as e:
        ok = e.code in (0, None)
        raise
    finally:
        finish_command(ok)  # a failed start leaves a run_dir as it was; the run_dir lock given back


if __name__ == "__main__":
    main()
