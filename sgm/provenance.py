"""Where a number came from: the code revision, command and machine it was produced with."""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

from sgm.atomic import write_json


def git_revision() -> str:
    """The checkout's commit (short), with "+uncommitted" when tracked files differ from it."""
    import subprocess

    cwd = Path(__file__).resolve().parent  # the package's folder: inside the checkout unless installed
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=cwd)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10, cwd=cwd)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if rev.returncode != 0:
        return "unknown"
    return rev.stdout.strip() + ("+uncommitted" if dirty.stdout.strip() else "")


def run_record(argv: list[str] | None, started: float) -> dict[str, object]:
    """The command line (``argv`` as a script's ``main`` received it; None: ``sys.argv``),
    revision, machine and seconds since ``started`` (``time.time()``) of a benchmark's result."""
    args = argv if argv is not None else sys.argv[1:]
    return {"command": "python " + " ".join([sys.argv[0], *args]), "revision": git_revision(),
            "machine": f"{platform.node()} ({platform.machine()})", "seconds": round(time.time() - started, 1)}


def publish(res: dict, out: str | Path | None) -> None:
    """Print a benchmark's result as JSON and, given ``out``, write it to ``<out>.json`` whole or not at all."""
    print(json.dumps(res, indent=1))
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        write_json(Path(out).with_suffix(".json"), res, indent=1)
