"""Composed configs checked against the YAML defaults: no unknown key, no value of the wrong kind.

No schema is written down twice: the *reference* is the same config composed with the same
group options but none of the value overrides, so every key a YAML file holds (today's or one a
later change adds) is known, and its default says what kind of value it takes. A key that is
only in the composed config was added by a ``+key=value`` override (Hydra's own suggestion for a
typo such as ``+model.alpah=0.1``) and would be ignored without a word: it fails instead.

Exempt: ``hydra.*``, ``trainer.*`` whose keys are Lightning ``Trainer`` arguments (that
class rejects unknown ones itself, see ``sgm.training.train``), and ``callbacks.*``, Hydra
``_target_`` entries whose arguments the target's own signature checks
(``sgm.training.callbacks``). An empty mapping in the defaults
(``gta_im.splits: {}``) is free-form. A default of null, or an interpolation, accepts anything.
"""

from __future__ import annotations

import difflib
import tempfile
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from sgm.config import compose
from sgm.errors import ConfigError, first_line

#: Top-level keys not checked here (see the module docstring).
EXEMPT = ("hydra", "trainer", "callbacks")


_REFERENCES: dict[tuple, DictConfig] = {}


def reference_config(config_name: str, choices: dict[str, Any]) -> DictConfig:
    """``config_name`` composed with only the group options ``choices`` (``{"ablation": "mdp"}``);
    remembered per process (the YAML files do not change while it runs)."""
    from sgm import CONFIG_DIR

    picks = tuple(sorted(f"{g}={c}" for g, c in choices.items() if c is not None and not g.startswith("hydra")))
    key = (str(CONFIG_DIR), config_name, picks)
    if key not in _REFERENCES:
        _REFERENCES[key] = compose(config_name, list(picks))
    return _REFERENCES[key]


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean (true/false)"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, (list, ListConfig)):
        return "a list"
    if isinstance(v, (dict, DictConfig)):
        return "a mapping"
    return "a string"


def _fits(default: Any, value: Any) -> bool:
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, str):
        return not isinstance(value, (list, dict))
    return True


def _is_interpolation(v: Any) -> bool:
    return isinstance(v, str) and "${" in v


def _show(v: Any) -> str:
    return repr(v) if isinstance(v, str) else ("null" if v is None else str(v))


def check_against(cfg: DictConfig, reference: DictConfig, exempt: tuple[str, ...] = EXEMPT) -> None:
    """Raise ConfigError naming the first key of ``cfg`` that ``reference`` lacks or whose value is
    of another kind than the reference's (``model.alpha: expected a float, got 'abc'``)."""
    ref = OmegaConf.to_container(reference, resolve=False)
    got = OmegaConf.to_container(cfg, resolve=False)
    check_finite(got)
    _walk(got, ref, "", exempt)


def check_finite(node: Any, prefix: str = "", skip: tuple[str, ...] = ("hydra",)) -> None:
    """Every number in a config is finite: ConfigError naming the first key that holds NaN or an
    infinity (``model.alpha: expected a finite number, got nan``), ``trainer.*`` included. No key
    of the suite means "no limit" by infinity (null does)."""
    import math

    if isinstance(node, dict):
        for k, v in node.items():
            if not prefix and k in skip:
                continue
            check_finite(v, f"{prefix}{k}.", skip)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            check_finite(v, f"{prefix[:-1]}[{i}].", skip)
    elif isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(f"{prefix[:-1]}: expected a finite number, got {node}")


def _walk(got: Any, ref: Any, prefix: str, exempt: tuple[str, ...]) -> None:
    if isinstance(ref, dict) and isinstance(got, dict):
        if not ref and prefix:  # free-form mapping
            return
        for k, v in got.items():
            key = f"{prefix}{k}"
            if not prefix and k in exempt:
                continue
            if k not in ref:
                near = difflib.get_close_matches(str(k), [str(x) for x in ref], n=1)
                hint = f" (did you mean {prefix}{near[0]}?)" if near else ""
                raise ConfigError(f"{key} is not a config key{hint}: unknown keys are refused, not ignored")
            _walk(v, ref[k], key + ".", exempt)
        return
    key = prefix[:-1]
    if ref is None or got is None or _is_interpolation(ref) or _is_interpolation(got):
        return
    if isinstance(ref, list):
        if not isinstance(got, list):
            raise ConfigError(f"{key}: expected a list, got {_show(got)}")
        if ref and not isinstance(ref[0], (list, dict)) and all(_fits(ref[0], x) for x in ref):
            for i, x in enumerate(got):
                if x is not None and not _is_interpolation(x) and not _fits(ref[0], x):
                    raise ConfigError(f"{key}[{i}]: expected {_kind(ref[0])}, got {_show(x)}")
        return
    if isinstance(ref, dict):
        raise ConfigError(f"{key}: expected a mapping, got {_show(got)}")
    if not _fits(ref, got):
        raise ConfigError(f"{key}: expected {_kind(ref)}, got {_show(got)}")


def near_key(cfg: DictConfig, key: str) -> str | None:
    """The key of ``cfg`` closest to the unknown dotted ``key`` (a typo's likely meaning)."""
    *parents, last = key.split(".")
    node = OmegaConf.select(cfg, ".".join(parents)) if parents else cfg
    if not isinstance(node, DictConfig):
        return None
    near = difflib.get_close_matches(last, [str(k) for k in node.keys()], n=1)
    return ".".join([*parents, near[0]]) if near else None


def compose_checked(config_name: str, overrides: list[str]) -> DictConfig:
    """``sgm.config.compose`` checked against the YAML defaults (``check_composed``), without the
    ``hydra`` node: how the sweep driver composes every trial's configs."""
    from omegaconf import open_dict

    cfg = compose(config_name, overrides, hydra_config=True)
    check_composed(config_name, cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def check_composed(config_name: str, cfg: DictConfig, choices: dict[str, Any] | None = None) -> None:
    """Check ``cfg`` (composed from ``config_name``) against its reference. ``choices`` are the group
    options it was composed with (default: its own ``hydra.runtime.choices``)."""
    if choices is None:
        choices = OmegaConf.to_container(cfg.hydra.runtime.choices) if "hydra" in cfg else {}
    check_against(cfg, reference_config(config_name, choices))


def get_checked(cfg: DictConfig, key: str, kind: type, low: float | None = None, *, above: bool = False,
         nullable: bool = False) -> Any:
    """``cfg[key]`` checked to be of ``kind`` (int or float) and >= ``low`` (> with ``above``)."""
    v = OmegaConf.select(cfg, key, throw_on_missing=False)
    if v is None and nullable:
        return None
    ok = isinstance(v, (int, float)) if kind is float else isinstance(v, int)
    if not ok or isinstance(v, bool):
        what = "a number" if kind is float else "an integer"
        raise ConfigError(f"{key}: expected {what}{' or null' if nullable else ''}, got {v!r}")
    if isinstance(v, float) and v != v or v in (float("inf"), float("-inf")):
        raise ConfigError(f"{key}: expected a finite number, got {v}")
    if low is not None and (v <= low if above else v < low):
        raise ConfigError(f"{key} must be {'>' if above else '>='} {low:g}, got {v}")
    return v


def check_creatable(folder: Path, key: str) -> None:
    """Fail in one line when ``folder`` cannot be created or written, leaving nothing behind: the
    missing folders are made and removed again, a file is made in an existing one and removed."""
    missing = []
    p = folder
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    made: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            made.append(d)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise ConfigError(f"{key}={folder} cannot be created or written ({e.strerror or first_line(e)}"
                          f"{': ' + str(e.filename) if e.filename else ''})") from None
    finally:
        for d in reversed(made):
            d.rmdir()
