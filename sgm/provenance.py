"""Where a number came from: the code revision it was produced with."""

from __future__ import annotations

from pathlib import Path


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
