"""The one way the package composes its Hydra configs (``configs/``) outside a Hydra app's
own entry: the CLIs' pre-checks, the sweep driver, sgm-study, the tests and the notebooks.
Inside a running Hydra app the app's initialised search path is used; otherwise a fresh one
for this call only."""

from __future__ import annotations

from omegaconf import DictConfig


def compose(config_name: str, overrides: list[str] | tuple[str, ...] = (), hydra_config: bool = False) -> DictConfig:
    """``config_name`` (train, eval, data, fig7, study) with ``overrides``; ``hydra_config`` keeps
    the ``hydra`` node (``sgm.training.checks.check_composed`` reads its group choices)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from sgm import CONFIG_DIR

    def run() -> DictConfig:
        return hydra_compose(config_name=config_name, overrides=list(overrides), return_hydra_config=hydra_config)

    if GlobalHydra.instance().is_initialized():
        return run()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return run()
