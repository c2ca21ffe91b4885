"""Shared bits of the console scripts: one-line errors instead of tracebacks."""

from __future__ import annotations

import functools
import logging
import sys

from sgm.data.format import DataFormatError

#: Errors that are the user's input, reported as one line (exit status 2).
USER_ERRORS = (ValueError, KeyError, FileNotFoundError, FileExistsError, NotADirectoryError,
               DataFormatError, PermissionError)


def one_line_errors(prog: str):
    """Decorator: user errors print ``<prog>: error: <message>`` and exit with status 2."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except USER_ERRORS as e:
                msg = e.args[0] if isinstance(e, KeyError) and e.args else e
                logging.getLogger(prog).debug("user error", exc_info=True)
                print(f"{prog}: error: {msg}", file=sys.stderr)
                sys.exit(2)

        return inner

    return wrap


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
        for v in value.split(",") if multirun else [value]:
            if v != "null" and not (group / f"{v}.yaml").is_file():
                options = ", ".join(sorted(p.stem for p in group.glob("*.yaml")))
                print(f"{prog}: error: {key}={v!r} is not a known {key} option; choose one of {options}",
                      file=sys.stderr)
                sys.exit(2)
