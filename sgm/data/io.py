"""Writing processed datasets safely: a temporary folder renamed into place, and the index.

A processed root looks like::

    <root>/index.json            what is in it (source, config, one entry per sequence)
    <root>/sequences/<name>.npz  one canonical sequence each (sgm.data.format)
    <root>/stats.json            normalisation statistics of the training split
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from sgm.data.format import FORMAT_VERSION, DataFormatError, Sequence

INDEX_NAME = "index.json"
SEQUENCE_DIR = "sequences"


@contextlib.contextmanager
def atomic_output_dir(out: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling folder of ``out``; on success it replaces ``out``.

    On any exception the temporary folder is removed and ``out`` is left as it was, so a
    failed or interrupted build never leaves a half-written dataset behind.
    """
    out = Path(out).resolve()
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (pass overwrite=true to replace it)")
    check_replaceable(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with _sigterm_as_interrupt():  # installed before the temporary folder exists
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            yield tmp
            if out.exists():
                old = out.with_name(f".{out.name}.old-{os.getpid()}")
                os.replace(out, old)
                os.replace(tmp, out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def is_processed_root(path: str | os.PathLike) -> bool:
    """A folder that sgm-data wrote: it holds ``index.json``."""
    return (Path(path) / INDEX_NAME).is_file()


def check_replaceable(out: Path) -> None:
    """``overwrite`` replaces only a processed root (or an empty folder): never a folder of other
    files that ``out`` happens to name (a typo such as ``out=.`` or ``out=~``)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise FileExistsError(f"out={out} is a file, not a processed dataset folder: not replacing it")
    if not is_processed_root(out) and any(out.iterdir()):
        raise FileExistsError(f"out={out} is not a processed dataset (no {INDEX_NAME}): overwrite=true only "
                              "replaces a folder that sgm-data wrote; choose another out")


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler, ``kill``) takes Ctrl-C's path: the build's worker processes are stopped
    and the exception unwinds through ``atomic_output_dir``, which removes the temporary folder."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    owner = os.getpid()

    def handler(signum, frame):
        if os.getpid() != owner:  # a forked build worker inherited this handler: just end
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        for child in multiprocessing.active_children():
            child.terminate()
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def index_entry(seq: Sequence, file: str) -> dict[str, Any]:
    return {"file": file, "name": seq.name, "split": seq.split, "scene_id": seq.scene_id,
            "num_frames": seq.num_frames, "fps": seq.fps, "joint_set": seq.joint_set}


def write_index(root: Path, source: str, entries: list[dict[str, Any]], info: dict[str, Any]) -> Path:
    index = {"format_version": FORMAT_VERSION, "source": source, "info": info,
             "sequences": sorted(entries, key=lambda e: e["name"])}
    path = Path(root) / INDEX_NAME
    path.write_text(json.dumps(index, indent=1, sort_keys=True))
    return path


def conversion_summary(out: str | os.PathLike, source: str, entries: list[dict[str, Any]],
                       skipped: list, **extra: Any) -> dict[str, Any]:
    """What an adapter's ``convert`` returns (and ``sgm-data`` prints): counts per split, the
    scenes and sequence names converted, the skipped sequences with their reasons."""
    split_counts: dict[str, int] = {}
    for e in entries:
        split_counts[e["split"]] = split_counts.get(e["split"], 0) + 1
    return {"out": str(Path(out).resolve()), "source": source, "converted": len(entries),
            "skipped": len(skipped), "skip_reasons": skipped, "splits": split_counts,
            "scenes": sorted({e["scene_id"] for e in entries}),
            "sequences": sorted(e["name"] for e in entries), **extra}


def read_index(root: str | os.PathLike) -> dict[str, Any]:
    """Read ``<root>/index.json``; DataFormatError if missing or malformed."""
    path = Path(root) / INDEX_NAME
    if not path.is_file():
        raise DataFormatError(path, None, "missing: not a processed sgm dataset (run sgm-data first)")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataFormatError(path, None, f"not valid JSON ({e})") from None
    for k in ("format_version", "source", "sequences"):
        if k not in index:
            raise DataFormatError(path, k, "missing")
    if index["format_version"] != FORMAT_VERSION:
        raise DataFormatError(path, "format_version", f"unknown version {index['format_version']}")
    return index
