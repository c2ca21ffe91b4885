"""What counts as the user's mistake, and its one-line message (``sgm-*: error: <message>``).

The console scripts (``sgm.cli.common.one_line_errors``) print :func:`user_message` of an
exception and exit with status 2 when it returns a message; any other exception is a bug and
keeps its traceback. Library code raises :class:`ConfigError` (a bad configuration value, the
message names the key) or another ``ValueError`` / ``OSError`` naming the file.
"""

from __future__ import annotations

import pickle
import zipfile


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key."""


def first_line(e: BaseException | str) -> str:
    """The first non-empty line of an exception's (or a string's) text."""
    text = e if isinstance(e, str) else str(e.args[0] if isinstance(e, KeyError) and e.args else e)
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return lines[0] if lines else (type(e).__name__ if not isinstance(e, str) else "")


def _os_message(e: OSError) -> str:
    if e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}"
    return first_line(e)


def user_message(e: BaseException) -> str | None:
    """One line for an exception that is a user error, or None when it is not one."""
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(e, (KeyError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile)):
        return first_line(e)
    if isinstance(e, OSError):  # FileNotFoundError, PermissionError, disk full, read-only folders ...
        return _os_message(e)
    if isinstance(e, OmegaConfBaseException):
        key = getattr(e, "full_key", None)
        msg = first_line(getattr(e, "msg", None) or str(e))
        return f"{key}: {msg}" if key and key not in msg else msg
    try:
        from hydra.errors import HydraException
    except ImportError:  # pragma: no cover
        return None
    if isinstance(e, HydraException):
        return hydra_message(e)
    return None


def hydra_message(e: BaseException) -> str:
    """Hydra's composition errors span several lines; keep the line that says what is wrong.

    ``Could not override 'model.alpah'`` is followed by Hydra's suggestion to append the key with
    ``+`` (which sgm refuses too, see ``sgm.training.checks``); its cause says why."""
    lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
    if not lines:
        return type(e).__name__
    head = lines[0]
    if head.startswith("Could not override") and head.count("'") >= 2:
        key = head.split("'")[1]
        cause = e.__cause__
        why = first_line(getattr(cause, "msg", None) or str(cause)) if cause is not None else ""
        if "not in struct" in why or not why:
            return f"{key} is not a config key"
        return f"{key}: {why}"
    return head
