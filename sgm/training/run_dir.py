"""A run folder's safety: one writer at a time, a manifest of its own files, an ``overwrite`` that
deletes only those, and a failed start that leaves the folder as it was.

- **The lock** (``<run_dir>/.sgm.lock``, :func:`acquire`): ``fcntl.flock`` on the lock file, which
  the operating system releases when the process dies however it dies, so a killed run never
  leaves a stale lock behind. A second writer (another ``sgm-train`` on the same run_dir) fails
  in one line naming the holder's pid. The file holds the holder's pid and is removed when the
  run ends normally.
- **The manifest** (``<run_dir>/.sgm-manifest``, see ``sgm.atomic``): every file the run writes
  is appended to it before it is written (checkpoints, result.json, samples, the csv logger's
  files, the wandb run's folder, Hydra's ``.hydra/`` and ``train.log``, and ``eval/`` written
  later by ``sgm-eval``). A run_dir "holds another run" when its manifest lists a checkpoint or a
  result.json that exists (a folder without a manifest: when it holds result.json or
  ``checkpoints/*.ckpt``, written by an older version or by hand).
- **overwrite=true** (:func:`replace_previous_run`) deletes exactly the files the manifest lists,
  never one that the same command reads (``init_from``, the pretrained weights ...), and names in
  one line what it kept. A folder without a manifest is refused: nothing tells its files apart.
- **A failed start** (:class:`RunSession`): when the run_dir was empty (or missing) before the
  command and the run fails or is interrupted before it saved a checkpoint, everything it wrote
  there (Hydra's files included) is removed again.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Iterable, Iterator

from sgm.atomic import (MANIFEST, TMP_MARK, make_folder, manifest_entries, record_written, remove_stale_temps,
                        start_manifest, write_text)
from sgm.errors import ConfigError

log = logging.getLogger(__name__)

LOCK_NAME = ".sgm.lock"
#: What Hydra writes into a training run_dir (train.yaml's hydra block) before train() starts.
HYDRA_FILES = (".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml", "train.log")
#: The names a training run writes its checkpoints to (relative to run_dir).
RUN_CHECKPOINTS = ("checkpoints/last.ckpt", "checkpoints/final.ckpt", "diverged.ckpt")


def _key(run_dir: str | os.PathLike) -> str:
    return os.path.realpath(run_dir)


def secondary_rank() -> bool:
    """A process of a multi-process run other than its first (Lightning's re-launched DDP ranks,
    torchrun / SLURM tasks): rank 0 holds the run_dir and writes there; the others leave it alone."""
    for k in ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"):
        try:
            if int(os.environ.get(k, "0")) > 0:
                return True
        except ValueError:
            pass
    return False


# ---- the lock --------------------------------------------------------------------------------------------
class _Held:
    def __init__(self, path: Path, fd: int):
        self.path, self.fd, self.count = path, fd, 1


_LOCKS: dict[str, _Held] = {}


def _holder(path: Path) -> str:
    for _ in range(20):  # the holder writes its pid right after it took the lock
        try:
            text = path.read_text().strip()
        except OSError:
            text = ""
        if text:
            return text.split()[0]
        time.sleep(0.01)
    return "unknown"


def acquire(run_dir: str | os.PathLike) -> None:
    """Take ``run_dir``'s lock (re-entrant within a process); ConfigError naming the holder's pid
    when another process holds it."""
    key = _key(run_dir)
    held = _LOCKS.get(key)
    if held is not None:
        held.count += 1
        return
    if secondary_rank():
        return
    folder = make_folder(run_dir)
    path = folder / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ConfigError(f"run_dir={run_dir} is in use by another sgm-train (pid {_holder(path)}, lock "
                              f"{path}): one writer per run_dir; wait for it to end or choose another run_dir") from None
        try:  # the previous holder may have removed the file between our open and our flock
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _LOCKS[key] = _Held(path, fd)


def check_not_busy(run_dir: str | os.PathLike) -> None:
    """ConfigError naming the holder's pid when another process holds ``run_dir``'s lock (a probe:
    nothing is created or kept)."""
    path = Path(run_dir) / LOCK_NAME
    if holds_lock(run_dir) or not path.is_file() or secondary_rank():
        return
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise ConfigError(f"run_dir={run_dir} is in use by another sgm-train (pid {_holder(path)}, lock "
                          f"{path}): one writer per run_dir; wait for it to end or choose another run_dir") from None
    finally:
        os.close(fd)  # closing drops the probe's lock


def release(run_dir: str | os.PathLike) -> None:
    """Give the lock back (the last release of this process removes the lock file)."""
    key = _key(run_dir)
    held = _LOCKS.get(key)
    if held is None:
        return
    held.count -= 1
    if held.count > 0:
        return
    del _LOCKS[key]
    with contextlib.suppress(OSError):
        os.unlink(held.path)  # still holding it: a process that opened it before sees another inode and retries
    os.close(held.fd)


def holds_lock(run_dir: str | os.PathLike) -> bool:
    return _key(run_dir) in _LOCKS


# ---- what a run_dir holds --------------------------------------------------------------------------------
def previous_run(run_dir: str | os.PathLike) -> str | None:
    """The first saved output of an earlier run in ``run_dir`` (a checkpoint or result.json that its
    manifest lists, or, without a manifest, result.json / ``checkpoints/*.ckpt``); None for an
    empty folder, a folder of other files, or a run killed before it saved anything."""
    run_dir = Path(run_dir)
    entries = manifest_entries(run_dir)
    if (run_dir / MANIFEST).is_file():
        for e in sorted(entries):
            if (e.endswith(".ckpt") or e == "result.json") and (run_dir / e).is_file():
                return e
        return None
    if (run_dir / "result.json").is_file():
        return "result.json"
    ck = run_dir / "checkpoints"
    if ck.is_dir() and any(ck.glob("*.ckpt")):
        return "checkpoints/" + sorted(p.name for p in ck.glob("*.ckpt"))[0]
    return None


def resume_hint(run_dir: str | os.PathLike) -> str:
    """How to resume the run in ``run_dir`` (``ckpt_path=last`` only where last.ckpt exists)."""
    run_dir = Path(run_dir)
    if (run_dir / "checkpoints" / "last.ckpt").is_file():
        return "ckpt_path=last"
    ck = sorted((run_dir / "checkpoints").glob("*.ckpt")) if (run_dir / "checkpoints").is_dir() else []
    return f"ckpt_path={ck[-1]}" if ck else "ckpt_path=<one of its checkpoints>"


def _files_under(run_dir: Path) -> list[str]:
    out = []
    for p in sorted(run_dir.rglob("*")):
        if p.is_file() or p.is_symlink():
            rel = p.relative_to(run_dir).as_posix()
            if rel not in (MANIFEST, LOCK_NAME):
                out.append(rel)
    return out


def _shown(paths: list[str], n: int = 6) -> str:
    return ", ".join(paths[:n]) + (f" (+{len(paths) - n} more)" if len(paths) > n else "")


def _inside(p: Path, folder: Path) -> bool:
    return p == folder or folder in p.parents


def check_reads_survive(run_dir: str | os.PathLike, reads: dict[str, str | os.PathLike | None]) -> None:
    """``overwrite=true`` with ``init_from`` (or another file the command reads) naming a checkpoint
    that this run will write again (``checkpoints/final.ckpt`` ...): refused, before anything is
    deleted, since the run would replace the file it started from."""
    run_dir = Path(os.path.realpath(run_dir))
    own = {run_dir / c for c in RUN_CHECKPOINTS}
    for key, value in reads.items():
        if not value:
            continue
        p = Path(os.path.realpath(Path(str(value)).expanduser()))
        if p in own or (p.parent == run_dir / "checkpoints" and p.name.startswith("batch_") and p.suffix == ".ckpt"):
            raise ConfigError(f"{key}={value} is {p.relative_to(run_dir)} of run_dir={run_dir}, which this run "
                              "(overwrite=true) writes again: copy it out of the run_dir first, or choose another "
                              "run_dir")


def check_replaceable_run(run_dir: str | os.PathLike, reads: dict[str, str | os.PathLike | None]) -> None:
    """Before ``overwrite=true`` touches a run_dir holding a run: it must have a manifest (else
    nothing tells the run's files from the user's), and no file the command reads may be one the
    run writes again (:func:`check_reads_survive`). ConfigError in one line otherwise."""
    run_dir = Path(run_dir)
    if not (run_dir / MANIFEST).is_file():
        raise ConfigError(f"run_dir={run_dir} holds {previous_run(run_dir) or 'files'} but no {MANIFEST} (a run of "
                          "an older sgm version, or files not written by sgm-train): overwrite=true deletes only the "
                          "files a run listed there; move them away or choose another run_dir")
    check_reads_survive(run_dir, reads)


def replace_previous_run(run_dir: str | os.PathLike, reads: dict[str, str | os.PathLike | None]) -> str:
    """``overwrite=true``: delete the files ``run_dir``'s manifest lists (except those the command
    reads, ``reads``: key -> path) and return the one line saying what was deleted and kept."""
    run_dir = Path(run_dir)
    check_replaceable_run(run_dir, reads)
    protected = {k: Path(os.path.realpath(Path(str(v)).expanduser())) for k, v in reads.items() if v}
    root = Path(os.path.realpath(run_dir))
    mine_now = set(_hydra_files(run_dir))  # this command's own .hydra/ and train.log: written for the new run
    deleted, kept_read, remaining = [], [], []
    for e in sorted(manifest_entries(run_dir)):
        p = run_dir / e.rstrip("/")
        if not (p.exists() or p.is_symlink()):
            continue
        if e in mine_now:
            remaining.append(e)
            continue
        rp = Path(os.path.realpath(p)) if not p.is_symlink() else root / e.rstrip("/")
        guard = [k for k, q in protected.items() if _inside(q, rp) or _inside(rp, q)]
        if guard:
            kept_read.append(f"{e} ({guard[0]} reads it)")
            remaining.append(e)
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
        deleted.append(e)
    for d in sorted({(run_dir / e).parent for e in deleted}, key=lambda q: len(q.parts), reverse=True):
        while d != run_dir and _inside(d, run_dir):
            try:
                d.rmdir()
            except OSError:
                break
            d = d.parent
    header = (run_dir / MANIFEST).read_text(encoding="utf-8").splitlines()[:1]
    write_text(run_dir / MANIFEST, "\n".join(header + remaining) + "\n", )
    others = [f for f in _files_under(run_dir) if f not in remaining and TMP_MARK not in f]
    parts = [f"overwrite=true: deleted the previous run's {len(deleted)} files and folders in {run_dir}"]
    if kept_read:
        parts.append(f"kept {_shown(kept_read)}")
    if others:
        parts.append(f"kept {len(others)} {'file' if len(others) == 1 else 'files'} it did not write: {_shown(others)}")
    return "; ".join(parts)


# ---- a run's session -------------------------------------------------------------------------------------
#: run_dir -> "missing" | "empty" | "files": what it was before this command wrote there
_BEFORE: dict[str, str] = {}


def _state(p: Path) -> str:
    if not p.exists():
        return "missing"
    return "empty" if p.is_dir() and not any(q for q in p.iterdir() if q.name != LOCK_NAME) else "files"


def state_of(run_dir: str | os.PathLike) -> str:
    """What ``run_dir`` holds now: "missing", "empty" (a lock file at most) or "files"."""
    return _state(Path(run_dir))


def note_before(run_dir: str | os.PathLike, state: str | None = None) -> None:
    """Remember what ``run_dir`` was (``state``, default: what it is now) before this command wrote
    anything there: ``sgm-train`` calls it once it holds the lock, before Hydra creates its files."""
    if secondary_rank():
        return
    _BEFORE.setdefault(_key(run_dir), state or _state(Path(run_dir)))


def _hydra_files(run_dir: Path) -> list[str]:
    """Hydra's files, when this process is a Hydra app whose output folder is ``run_dir``."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized() or _key(HydraConfig.get().runtime.output_dir) != _key(run_dir):
            return []
    except Exception:
        return []
    return [f for f in HYDRA_FILES if (run_dir / f).is_file()]


def remove_failed_start(run_dir: str | os.PathLike, before: str) -> bool:
    """Remove what this command wrote into ``run_dir`` when the folder was empty or missing before
    (``before``) and the run saved nothing (no checkpoint, no result.json); the folder itself too
    when this command created it."""
    run_dir = Path(run_dir)
    if before == "files" or not run_dir.is_dir() or previous_run(run_dir) is not None:
        return False
    for e in sorted(manifest_entries(run_dir) | set(HYDRA_FILES), key=len, reverse=True):
        p = run_dir / e.rstrip("/")
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    remove_stale_temps(run_dir)
    with contextlib.suppress(OSError):
        (run_dir / MANIFEST).unlink()
    for d in sorted((q for q in run_dir.rglob("*") if q.is_dir()), key=lambda q: len(q.parts), reverse=True):
        with contextlib.suppress(OSError):
            d.rmdir()
    if before == "missing" and not holds_lock(run_dir):
        with contextlib.suppress(OSError):
            run_dir.rmdir()
    return True


def finish_command(success: bool) -> None:
    """At the end of ``sgm-train``: after a failure, what a failed start wrote is removed; the
    locks are given back; a run_dir this command created and left empty is removed."""
    states = dict(_BEFORE)
    _BEFORE.clear()
    for key, before in states.items():  # while still holding the lock: nobody else writes there
        if not success and holds_lock(key):
            remove_failed_start(key, before)
    for key in list(_LOCKS):
        while key in _LOCKS:
            release(key)
    for key, before in states.items():
        if before == "missing":
            with contextlib.suppress(OSError):
                Path(key).rmdir()  # only when empty


@contextlib.contextmanager
def session(run_dir: str | os.PathLike) -> Iterator[Path]:
    """The run's hold on ``run_dir`` (what ``train()`` runs inside): the lock, the manifest started
    (Hydra's files listed), temporary files of killed writers removed; on an exception before the
    run saved anything into a folder that was empty before, what it wrote there is removed."""
    run_dir = Path(run_dir)
    if secondary_rank():  # rank 0 holds the folder
        yield run_dir
        return
    before = _BEFORE.get(_key(run_dir)) or _state(run_dir)
    acquire(run_dir)
    try:
        start_manifest(run_dir, "sgm-train")
        for f in _hydra_files(run_dir):
            record_written(run_dir / f)
        stale = remove_stale_temps(run_dir)
        if stale:
            log.info("removed %d temporary files of an interrupted write in %s", len(stale), run_dir)
        yield run_dir
    except BaseException:
        remove_failed_start(run_dir, before)  # before the lock is given back
        release(run_dir)
        if before == "missing" and not holds_lock(run_dir):
            with contextlib.suppress(OSError):
                run_dir.rmdir()  # only when empty
        raise
    else:
        release(run_dir)


def record_new(run_dir: Path, folder: str, before: Iterable[str]) -> None:
    """List the entries of ``run_dir/folder`` that were not in ``before`` (what a logger created
    there) in the manifest, as whole folders or files."""
    base = run_dir / folder
    if not base.is_dir():
        return
    old = set(before)
    for p in sorted(base.iterdir()):
        if p.name not in old:
            record_written(p, folder=p.is_dir() and not p.is_symlink())
