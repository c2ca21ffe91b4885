"""``python -m sgm <command> [args ...]``: the five console scripts without their entry points
(``python -m sgm train data.root=...`` is ``sgm-train data.root=...``)."""

from __future__ import annotations

import importlib
import sys

#: command -> (module, function) of the console script of the same name (pyproject.toml)
COMMANDS = {
    "data": ("sgm.cli.data", "main"),
    "train": ("sgm.cli.train", "main"),
    "eval": ("sgm.cli.eval", "main"),
    "sweep": ("sgm.cli.sweep", "main"),
    "report": ("sgm.cli.sweep", "report_main"),
}
USAGE = "usage: python -m sgm {" + ",".join(COMMANDS) + "} [args ...]"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, file=sys.stdout if argv else sys.stderr)
        sys.exit(0 if argv else 2)
    if argv[0] not in COMMANDS:
        print(f"sgm: error: unknown command {argv[0]!r}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        sys.exit(2)
    module, func = COMMANDS[argv[0]]
    sys.argv = [f"sgm-{argv[0]}", *argv[1:]]  # the command's own argv, as its console script sees it
    getattr(importlib.import_module(module), func)()


if __name__ == "__main__":
    main()
