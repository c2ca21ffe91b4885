"""Lightning callbacks from the config: the ``callbacks`` group (``configs/callbacks/``).

``cfg.callbacks`` maps a name to a Hydra ``_target_`` entry; each is built with
``hydra.utils.instantiate`` and added to the trainer after the built-in ones (checkpoints,
``max_batches``, the quick evaluation), which stay as they are. Choose shipped entries with
``callbacks=lr_monitor`` or ``'callbacks=[lr_monitor,early_stopping]'``, or add one of your own:
``+callbacks.swa._target_=lightning.pytorch.callbacks.StochasticWeightAveraging
+callbacks.swa.swa_lrs=1e-4``. An entry set to null (``callbacks.lr_monitor=null``) is left out.
A target that cannot be imported or built, or that is not a Lightning callback, is one line naming
the entry.
"""

from __future__ import annotations

from typing import Any

import lightning as L
from omegaconf import DictConfig, OmegaConf

from sgm.errors import ConfigError, first_line


def _entries(cfg: DictConfig) -> list[tuple[str, Any]]:
    node = cfg.get("callbacks")
    if node is None:
        return []
    if not isinstance(node, DictConfig):
        raise ConfigError(f"callbacks must be a mapping of name -> {{_target_: ...}}, got {node!r} (choose "
                          f"entries with callbacks=lr_monitor or +callbacks.<name>._target_=<class>)")
    return [(str(k), v) for k, v in node.items() if v is not None]


def make_callbacks(cfg: DictConfig) -> list[L.Callback]:
    """The callbacks of ``cfg.callbacks``, instantiated (ConfigError naming a bad entry)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    out = []
    for name, entry in _entries(cfg):
        key = f"callbacks.{name}"
        if not isinstance(entry, DictConfig) or "_target_" not in entry:
            raise ConfigError(f"{key} must be a mapping with a _target_ (a Lightning callback class), got "
                              f"{OmegaConf.to_container(entry) if isinstance(entry, DictConfig) else entry!r}")
        target = entry._target_
        try:
            cb = instantiate(entry)
        except InstantiationException as e:
            root: BaseException = e
            while root.__cause__ is not None:  # Hydra wraps the import or constructor error, maybe twice
                root = root.__cause__
            verb = "cannot import" if str(e).startswith("Error locating target") else "cannot build"
            detail = first_line(root) if root is not e else _hydra_reason(e)
            raise ConfigError(f"{key}: {verb} _target_={target} ({type(root).__name__}: {detail})") from None
        except Exception as e:
            raise ConfigError(f"{key}: cannot build _target_={target} ({type(e).__name__}: {first_line(e)})") from None
        if not isinstance(cb, L.Callback):
            raise ConfigError(f"{key}: _target_={target} is a {type(cb).__name__}, not a Lightning callback "
                              f"(lightning.pytorch.Callback)")
        out.append(cb)
    if cfg.logger.kind == "none":
        from lightning.pytorch.callbacks import LearningRateMonitor

        for (name, _), cb in zip(_entries(cfg), out):
            if isinstance(cb, LearningRateMonitor):
                raise ConfigError(f"callbacks.{name}: LearningRateMonitor logs to a logger, and logger=none has none "
                                  f"(use logger=wandb or logger=csv)")
    return out


def _hydra_reason(e: Exception) -> str:
    """Hydra's instantiation message without its multi-line tail (e.g. 'Error locating target ...')."""
    msg = str(e).strip().splitlines()
    return msg[0].rstrip(",:") if msg else type(e).__name__
