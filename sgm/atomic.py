"""Artifacts that are never half-written, verified when read back, and recorded as the project's own.

Writing (:func:`atomic_file` and the helpers built on it): the bytes go to a temporary file
*beside the target, in the same folder* (``.<name>.sgm-tmp-<pid>-<random>``, never the system
temp folder), are flushed and fsync'd, and the temporary file is renamed over the target
(``os.replace``, atomic within one file system), then the folder is fsync'd. A reader sees the old
file or the new one, never a mix; a failed write (disk full, a file-size limit, an exception)
removes its temporary file and leaves the old target as it was. A killed process can leave only a
temporary file beside its target, which the next run in that folder removes
(:func:`remove_stale_temps`). Files and folders are created with the user's permissions
(``0o666`` / ``0o777`` minus the umask, not ``mkstemp``'s ``0o600``).

:func:`atomic_group` writes several files (``results.json``, ``results.md``, ``plots.png``) so
that none is replaced unless all were written.

Shared copies (:func:`share_if_identical`): two artifacts with the same bytes (a run's
``final.ckpt`` and ``last.ckpt``) become one file on disk with two names (a hard link). This is
safe only because every write above replaces its target by a rename: a later save of either name
gives that name a new file and leaves the other untouched.

Verified reads (:func:`verify_torch_file`): every ``torch.save`` file (checkpoints, ERD bundles,
cached statistics) is a zip archive that keeps a CRC-32 of each of its records; they are all
checked before the file is trusted, and a mismatch is a :class:`CorruptFileError` naming the file.

The manifest (:func:`record_written`): a run folder or a processed dataset root holds a
``.sgm-manifest``, one relative path per line, appended (write-ahead) before each project file is
written below it; ``overwrite=true`` deletes only what it lists (``sgm.training.run_dir``).

Caches (:func:`writable_folder`): a cache that belongs beside a read-only dataset goes to
``$SGM_CACHE_DIR`` (default ``$XDG_CACHE_HOME/sgm`` or ``~/.cache/sgm``), one folder per source.
"""

from __future__ import annotations

import contextlib
import filecmp
import hashlib
import io
import json
import logging
import os
import secrets
import zipfile
from pathlib import Path
from typing import IO, Any, Iterator

log = logging.getLogger(__name__)

#: The marker in every temporary file name (``.<target name>.sgm-tmp-<pid>-<random>``).
TMP_MARK = ".sgm-tmp-"
#: The manifest of a run folder or a processed root: the relative paths the project wrote there.
MANIFEST = ".sgm-manifest"
#: How many folders up :func:`record_written` looks for a manifest (``<run>/eval/html/x.png``).
MANIFEST_DEPTH = 4


class CorruptFileError(ValueError):
    """A file's content does not match the checksums written with it: ``<path>: <detail>``."""

    def __init__(self, path: str | os.PathLike, detail: str):
        self.path, self.detail = str(path), detail
        super().__init__(f"{path}: {detail}")


# ---- permissions -------------------------------------------------------------------------------------
def umask() -> int:
    """The process's umask (read without changing it where /proc allows)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def normal_mode(folder: bool = False) -> int:
    """The permissions a plain ``open`` / ``mkdir`` gives: 0o666 / 0o777 minus the umask."""
    return (0o777 if folder else 0o666) & ~umask()


# ---- writing -------------------------------------------------------------------------------------------
def temp_path(target: str | os.PathLike) -> Path:
    """A fresh temporary name beside ``target`` (same folder, so the rename is atomic)."""
    t = Path(target)
    return t.with_name(f".{t.name}{TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on folders
        pass
    finally:
        os.close(fd)


class AtomicGroup:
    """Files written to their temporary names now and renamed into place together by
    :meth:`commit` (see :func:`atomic_group`)."""

    def __init__(self) -> None:
        self.pending: list[tuple[Path, Path]] = []

    def commit(self) -> None:
        folders = []
        for tmp, target in self.pending:
            os.replace(tmp, target)
            folders.append(target.parent)
        self.pending = []
        for f in dict.fromkeys(folders):
            _fsync_dir(f)

    def abort(self) -> None:
        for tmp, _ in self.pending:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        self.pending = []


@contextlib.contextmanager
def atomic_group() -> Iterator[AtomicGroup]:
    """``with atomic_group() as g: write_text(a, ..., group=g); save_figure(fig, b, group=g)``:
    no target is replaced unless every file of the group was written."""
    g = AtomicGroup()
    try:
        yield g
        g.commit()
    except BaseException:
        g.abort()
        raise


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "wb", *, group: AtomicGroup | None = None,
                record: bool = True) -> Iterator[IO[Any]]:
    """An open file whose content replaces ``path`` atomically when the block ends without an
    exception (see the module docstring). ``mode`` is ``"wb"`` or ``"w"`` (UTF-8 text)."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_file: mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    make_folder(path.parent)
    if record:
        record_written(path)
    tmp = temp_path(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        if group is not None:
            group.pending.append((tmp, path))
            return
        os.replace(tmp, path)
    except OSError as e:  # disk full, a file-size limit ...: named by the target, which is left as it was
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if e.filename in (None, str(tmp)) and e.errno is not None:
            raise type(e)(e.errno, f"{e.strerror or e} (nothing replaced)", str(path)) from None
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def share_if_identical(keep: str | os.PathLike, other: str | os.PathLike) -> bool:
    """Replace ``other`` by a hard link to ``keep`` when both hold the same bytes, so that the
    pair takes the disk space of one (see the module docstring). Returns whether it did; a file
    system without hard links, a missing file or different bytes leave both as they were."""
    keep, other = Path(keep), Path(other)
    tmp = temp_path(other)
    try:
        if os.path.samefile(keep, other):
            return True
        if keep.stat().st_size != other.stat().st_size or not filecmp.cmp(keep, other, shallow=False):
            return False
        os.link(keep, tmp)
        os.replace(tmp, other)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        return False
    _fsync_dir(other.parent)
    return True


def make_folder(path: str | os.PathLike) -> Path:
    """``mkdir -p`` with the normal permissions (the umask applies)."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_bytes(path: str | os.PathLike, data: bytes, *, group: AtomicGroup | None = None) -> Path:
    with atomic_file(path, "wb", group=group) as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, *, group: AtomicGroup | None = None) -> Path:
    with atomic_file(path, "w", group=group) as f:
        f.write(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, *, group: AtomicGroup | None = None, **dump_kw: Any) -> Path:
    """``json.dumps(obj, **dump_kw)`` written atomically (serialised first: a value that is not
    JSON fails before anything is written)."""
    return write_text(path, json.dumps(obj, **dump_kw), group=group)


def save_torch(obj: Any, path: str | os.PathLike, *, group: AtomicGroup | None = None) -> Path:
    """``torch.save`` written atomically; the zip records carry their CRC-32 (see
    :func:`verify_torch_file`)."""
    import torch

    with atomic_file(path, "wb", group=group) as f:
        w = _KeepWriteError(f)
        try:
            torch.save(obj, w)
        except RuntimeError:  # torch's zip writer hides the OSError of a failed write (disk full ...)
            if w.error is not None:
                raise w.error from None
            raise
    return Path(path)


class _KeepWriteError:
    """A file object that remembers the OSError of a failed ``write`` (see :func:`save_torch`)."""

    def __init__(self, f):
        self._f, self.error = f, None

    def write(self, b):
        try:
            return self._f.write(b)
        except OSError as e:
            self.error = e
            raise

    def __getattr__(self, name):
        return getattr(self._f, name)


def save_figure(fig, path: str | os.PathLike, *, group: AtomicGroup | None = None, **savefig_kw: Any) -> Path:
    """``fig.savefig(path, ...)`` written atomically (the format from the file's suffix)."""
    path = Path(path)
    fmt = savefig_kw.pop("format", None) or path.suffix.lstrip(".") or "png"
    with atomic_file(path, "wb", group=group) as f:
        fig.savefig(f, format=fmt, **savefig_kw)
    return path


def save_image(image, path: str | os.PathLike, *, group: AtomicGroup | None = None, **save_kw: Any) -> Path:
    """A PIL image's ``save`` written atomically (the format from the file's suffix)."""
    path = Path(path)
    fmt = save_kw.pop("format", None) or {"jpg": "JPEG", "jpeg": "JPEG"}.get(path.suffix.lstrip(".").lower(),
                                                                             path.suffix.lstrip(".").upper() or "PNG")
    buf = io.BytesIO()
    image.save(buf, format=fmt, **save_kw)
    return write_bytes(path, buf.getvalue(), group=group)


def _writer_alive(tmp: Path) -> bool:
    """Whether the process named in a temporary file's name (``...sgm-tmp-<pid>-...``) still runs."""
    try:
        pid = int(tmp.name.split(TMP_MARK, 1)[1].split("-", 1)[0])
    except (IndexError, ValueError):
        return True
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def remove_stale_temps(folder: str | os.PathLike, recursive: bool = True, dead_only: bool = False) -> list[Path]:
    """Remove the temporary files of writes that a killed process left in ``folder``: all of them
    while holding the folder's lock (no live writer can own one), else (``dead_only``) those whose
    writer's pid no longer runs. Returns them."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = folder.rglob(f".*{TMP_MARK}*") if recursive else folder.glob(f".*{TMP_MARK}*")
    removed = []
    for p in found:
        with contextlib.suppress(OSError):
            if p.is_file() and not p.is_symlink() and not (dead_only and _writer_alive(p)):
                p.unlink()
                removed.append(p)
    return removed


# ---- the manifest ----------------------------------------------------------------------------------------
def manifest_of(path: str | os.PathLike) -> Path | None:
    """The nearest ``.sgm-manifest`` in the folders above ``path`` (at most MANIFEST_DEPTH up)."""
    p = Path(os.path.abspath(path)).parent
    for _ in range(MANIFEST_DEPTH):
        m = p / MANIFEST
        if m.is_file():
            return m
        if p.parent == p:
            break
        p = p.parent
    return None


def record_written(path: str | os.PathLike, *, folder: bool = False) -> None:
    """Append ``path`` (relative to the nearest manifest's folder) to that manifest, before the
    file is written (a kill between the two leaves a listed path that does not exist: harmless).
    ``folder=True`` records a whole folder as the project's (``wandb/offline-run-...``)."""
    m = manifest_of(Path(path) / "x") if folder else manifest_of(path)
    if m is None:
        return
    rel = Path(os.path.abspath(path)).relative_to(m.parent.absolute()).as_posix() + ("/" if folder else "")
    if rel in manifest_entries(m.parent):
        return
    with open(m, "a", encoding="utf-8") as f:
        f.write(rel + "\n")
        f.flush()
        os.fsync(f.fileno())


_ENTRIES: dict[str, tuple[tuple[int, int], set[str]]] = {}


def manifest_entries(folder: str | os.PathLike) -> set[str]:
    """The relative paths ``<folder>/.sgm-manifest`` lists (empty when there is none)."""
    m = Path(folder) / MANIFEST
    try:
        st = m.stat()
    except OSError:
        return set()
    size = (st.st_size, st.st_mtime_ns)
    key = str(m.absolute())
    cached = _ENTRIES.get(key)
    if cached is not None and cached[0] == size:
        return cached[1]
    entries = {ln.strip() for ln in m.read_text(encoding="utf-8", errors="replace").splitlines()
               if ln.strip() and not ln.startswith("#") and ".." not in Path(ln.strip()).parts
               and not os.path.isabs(ln.strip())}
    _ENTRIES[key] = (size, entries)
    return entries


def start_manifest(folder: str | os.PathLike, what: str) -> Path:
    """Create ``<folder>/.sgm-manifest`` when missing (``what``: a comment line saying whose)."""
    m = Path(folder) / MANIFEST
    if not m.is_file():
        make_folder(folder)
        with open(m, "a", encoding="utf-8") as f:
            f.write(f"# files that {what} wrote here (overwrite=true deletes only these)\n")
    return m


# ---- verified reads ---------------------------------------------------------------------------------------
_VERIFIED: dict[tuple, bool] = {}
_ZIP_HEAD = b"PK\x03\x04"


def verify_torch_file(path: str | os.PathLike) -> None:
    """Check every record of a ``torch.save`` zip archive against its CRC-32 (about 0.3 s per
    180 MB). Raises :class:`CorruptFileError` naming the file when one differs or the archive is cut
    short. A file that is not a zip archive (random bytes, an old pickle file) is left to the
    loader, which refuses it with its own message."""
    p = Path(path)
    st = p.stat()
    key = (str(p.absolute()), st.st_size, st.st_mtime_ns, st.st_ino)
    if _VERIFIED.get(key):
        return
    with open(p, "rb") as f:
        head = f.read(4)
    if head != _ZIP_HEAD:
        return
    try:
        with zipfile.ZipFile(p) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as e:
        raise CorruptFileError(p, f"truncated or corrupted ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}; "
                                  "it cannot be trusted)") from None
    if bad is not None:
        raise CorruptFileError(p, f"corrupted (its record {bad} fails its CRC-32 check: the file changed after it "
                                  "was written; it cannot be trusted)")
    _VERIFIED[key] = True


# ---- caches ------------------------------------------------------------------------------------------------
def folder_writable(folder: str | os.PathLike) -> bool:
    """Whether files can be created in ``folder`` (or in its nearest existing ancestor)."""
    p = Path(folder)
    while not p.exists() and p.parent != p:
        p = p.parent
    return os.access(p, os.W_OK | os.X_OK)


def cache_home() -> Path:
    env = os.environ.get("SGM_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache").expanduser() / "sgm"


_SAID: set[str] = set()


def writable_folder(preferred: str | os.PathLike, what: str = "caches") -> Path:
    """``preferred`` when files can be written there, else this source's folder in the cache home
    (said once per process in the log: where ``what`` goes instead)."""
    preferred = Path(preferred)
    if folder_writable(preferred):
        return preferred
    alt = cache_home() / hashlib.sha1(str(preferred.absolute()).encode()).hexdigest()[:16]
    make_folder(alt)
    if str(preferred) not in _SAID:
        _SAID.add(str(preferred))
        log.warning("%s is not writable: %s go to %s instead (set SGM_CACHE_DIR to choose)", preferred, what, alt)
    return alt


def cache_candidates(preferred: str | os.PathLike) -> list[Path]:
    """Where a cache file named for ``preferred``'s folder may be read from: the folder itself,
    then its place in the cache home (see :func:`writable_folder`)."""
    preferred = Path(preferred)
    return [preferred, cache_home() / hashlib.sha1(str(preferred.absolute()).encode()).hexdigest()[:16]]
