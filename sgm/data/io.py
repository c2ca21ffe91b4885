"""Writing processed datasets safely: a temporary folder renamed into place, and the index.

A processed root looks like::

    <root>/index.json            what is in it (source, config, one entry per sequence)
    <root>/sequences/<name>.npz  one canonical sequence each (sgm.data.format)
    <root>/stats.json            normalisation statistics of the training split
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from sgm.data.format import FORMAT_VERSION, DataFormatError, Sequence

log = logging.getLogger(__name__)

INDEX_NAME = "index.json"
SEQUENCE_DIR = "sequences"


#: What sgm-data writes into a processed root (besides the sequences its index lists): an older
#: root without a manifest is taken to hold these (``overwrite=true`` replaces only them).
DATA_FILES = (INDEX_NAME, "stats.json", "summary.json", "contact_sheet.png")
#: The ERD bundle's folder (``sgm-eval task=train_erd``): kept by ``overwrite=true`` unless asked.
ERD_DIR = "erd"


@contextlib.contextmanager
def atomic_output_dir(out: str | os.PathLike, overwrite: bool | str = False) -> Iterator[Path]:
    """Yield a temporary sibling folder of ``out``; on success it replaces ``out``.

    On any exception the temporary folder is removed and ``out`` is left as it was, so a
    failed or interrupted build never leaves a half-written dataset behind. Replacing an existing
    root (``overwrite``) replaces only what sgm-data wrote there (its manifest, see
    :func:`own_entries`): everything else in it -- and its ``erd/`` bundle unless ``overwrite`` is
    ``"all"`` -- is moved into the new root, and named in one logged line.
    """
    from sgm.atomic import normal_mode, start_manifest

    out = Path(out).resolve()
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (pass overwrite=true to replace it)")
    check_replaceable(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with _sigterm_as_interrupt():  # installed before the temporary folder exists
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            os.chmod(tmp, normal_mode(folder=True))  # mkdtemp's 0o700 would make the dataset private
            start_manifest(tmp, "sgm-data")
            yield tmp
            if out.exists():
                kept = _carry_over(out, tmp, keep_erd=overwrite != "all")
                old = out.with_name(f".{out.name}.old-{os.getpid()}")
                os.replace(out, old)
                os.replace(tmp, out)
                shutil.rmtree(old, ignore_errors=True)
                if kept:
                    log.warning("overwrite=true: replaced the processed dataset in %s; kept %s", out, kept)
            else:
                os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def own_entries(root: Path) -> set[str]:
    """The top-level entries and sequence files sgm-data wrote in ``root``: its manifest's, or
    (an older root) the index, statistics, summary and the sequences the index lists."""
    from sgm.atomic import manifest_entries

    listed = manifest_entries(root)
    if listed:
        return {e.rstrip("/") for e in listed}
    own = set(DATA_FILES)
    try:
        index = json.loads((root / INDEX_NAME).read_text())
        own |= {e["file"] if "/" in e["file"] else f"{SEQUENCE_DIR}/{e['file']}" for e in index.get("sequences", [])}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return own


def _carry_over(old: Path, new: Path, keep_erd: bool) -> str:
    """Move what sgm-data did not write in ``old`` (and ``erd/`` when ``keep_erd``) into ``new``;
    returns the words naming what was kept ("" for nothing)."""
    from sgm.atomic import MANIFEST, record_written

    own = own_entries(old)

    def is_own(rel: str) -> bool:
        return rel in own or any(rel.startswith(o + "/") for o in own)

    keep: list[str] = []
    for p in sorted(old.iterdir()):
        if p.name == MANIFEST:
            continue
        if p.name == ERD_DIR:
            if keep_erd:
                keep.append(ERD_DIR)
        elif p.name == SEQUENCE_DIR and p.is_dir() and not p.is_symlink():
            keep += [f"{SEQUENCE_DIR}/{q.name}" for q in sorted(p.iterdir()) if not is_own(f"{SEQUENCE_DIR}/{q.name}")]
        elif not is_own(p.name):
            keep.append(p.name)
    moved, renamed = [], []
    for rel in keep:
        target = new / rel
        if target.exists() or target.is_symlink():
            target = target.with_name(target.name + ".kept")
            renamed.append(f"{rel} -> {target.relative_to(new).as_posix()}")
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(old / rel, target)
        if rel == ERD_DIR:
            record_written(target, folder=True)
        else:
            moved.append(rel + ("/" if target.is_dir() else ""))
    words = []
    if ERD_DIR in keep:
        words.append(f"{ERD_DIR}/ (the ERD bundle, trained on the previous data: train it again with sgm-eval "
                     f"task=train_erd data.root={old}, or let overwrite replace it too with keep_erd=false)")
    if moved:
        words.append(f"{len(moved)} {'entry' if len(moved) == 1 else 'entries'} sgm-data did not write: "
                     + ", ".join(moved[:6])
                     + (f" (+{len(moved) - 6} more)" if len(moved) > 6 else ""))
    if renamed:
        words.append("renamed beside the new files of the same name: " + ", ".join(renamed))
    return "; ".join(words)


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
    from sgm.atomic import write_json

    index = {"format_version": FORMAT_VERSION, "source": source, "info": info,
             "sequences": sorted(entries, key=lambda e: e["name"])}
    return write_json(Path(root) / INDEX_NAME, index, indent=1, sort_keys=True)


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
