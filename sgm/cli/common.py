"""Shared bits of the console scripts: one-line errors instead of tracebacks."""

from __future__ import annotations

import functools
import logging
import sys
from typing import Any, Callable

from omegaconf import DictConfig

from sgm.errors import user_message


def one_line_errors(prog: str):
    """Decorator: user errors (``sgm.errors.user_message``) print ``<prog>: error: <message>``
    and exit with status 2; anything else is a bug and keeps its traceback."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as e:
                msg = user_message(e)
                if msg is None:
                    raise
                logging.getLogger(prog).debug("user error", exc_info=True)
                print(f"{prog}: error: {msg}", file=sys.stderr)
                sys.exit(2)

        return inner

    return wrap


def hydra_cli(prog: str, config_name: str, hydra_main: Callable[[], Any], argv: list[str] | None = None,
              precheck: Callable[[DictConfig], None] | None = None) -> Any:
    """Run a ``@hydra.main`` entry point on ``argv`` (default ``sys.argv[1:]``) so that bad input
    ends in one line: the overrides are first composed here (Hydra's own composition errors span
    many lines and exit 1), checked against the YAML defaults (``sgm.training.checks``), and given to
    ``precheck`` -- all before Hydra creates its output folder. With ``-m``/``--cfg``/``--help``
    and other flags Hydra takes the arguments as they are."""
    argv = list(sys.argv[1:] if argv is None else argv)
    check_group_overrides(prog, argv)
    if not any(a.startswith("-") for a in argv):
        one_line_errors(prog)(_precompose)(config_name, argv, precheck)
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        return hydra_main()
    finally:
        sys.argv = saved


def _precompose(config_name: str, argv: list[str], precheck: Callable[[DictConfig], None] | None) -> None:
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import open_dict

    from sgm.config import compose
    from sgm.training.checks import check_composed

    GlobalHydra.instance().clear()
    try:
        try:
            cfg = compose(config_name, argv, hydra_config=True)
        except Exception as e:
            raise _composition_error(config_name, argv, e) from None
        check_composed(config_name, cfg)
    finally:
        GlobalHydra.instance().clear()
    if precheck is not None:
        with open_dict(cfg):
            del cfg["hydra"]
        precheck(cfg)


def check_group_overrides(prog: str, argv: list[str]) -> None:
    """Fail in one line on ``group=option`` overrides naming an option that has no config file
    (Hydra's own message spans many lines). With ``-m`` / ``--multirun`` a comma-separated list
    (``ablation=md,mdp``) is a sweep: each of its options must exist; Hydra's sweep functions
    (``choice(...)``, ``glob(...)``) are left to Hydra."""
    from sgm import CONFIG_DIR

    multirun = any(a in ("-m", "--multirun") for a in argv)
    for arg in argv:
        if "=" not in arg or arg.startswith(("-", "+", "~", "hydra")):
            continue
        key, value = arg.split("=", 1)
        group = CONFIG_DIR / key
        if "." in key or not group.is_dir() or value in ("null", "") or (multirun and "(" in value):
            continue
        several = value.startswith("[") and value.endswith("]")  # several options of one group: callbacks=[a,b]
        options_given = [v.strip() for v in value[1:-1].split(",") if v.strip()] if several else \
            value.split(",") if multirun else [value]
        for v in options_given:
            if v != "null" and not (group / f"{v}.yaml").is_file():
                options = ", ".join(sorted(p.stem for p in group.glob("*.yaml")))
                print(f"{prog}: error: {key}={v!r} is not a known {key} option; choose one of {options}",
                      file=sys.stderr)
                sys.exit(2)


def _composition_error(config_name: str, argv: list[str], e: Exception) -> Exception:
    """Hydra's composition error as one line naming the override (and a near key for a typo)."""
    from hydra.errors import ConfigCompositionException, OverrideParseException

    from sgm.config import compose
    from sgm.training.checks import near_key
    from sgm.errors import ConfigError, hydra_message

    if isinstance(e, OverrideParseException):
        from hydra.core.override_parser.overrides_parser import OverridesParser

        parser = OverridesParser.create()
        for a in argv:
            try:
                parser.parse_override(a)
            except Exception:
                return ConfigError(f"cannot parse the override {a!r}: {hydra_message(e)}")
        return ConfigError(hydra_message(e))
    if not isinstance(e, ConfigCompositionException):
        return e
    msg = hydra_message(e)
    if msg.endswith("is not a config key"):
        key = msg.split()[0]
        rest = [a for a in argv if a.split("=", 1)[0].lstrip("+~") != key]
        try:
            hint = near_key(compose(config_name, rest), key)
        except Exception:
            hint = None
        msg += f" (did you mean {hint}?)" if hint else ""
    return ConfigError(msg)
