"""Offline wandb runs read back without a server, through wandb's own reader.

To *look* at a run, use wandb's terminal viewer: ``wandb leet <run_dir>/wandb`` (README, "Looking
at a run"). To read one in code (the tests, the results notebook), ``read_run`` runs wandb's
record printer, ``wandb leet inspect --json <file>`` (one JSON object per record of the
``run-<id>.wandb`` log), and gathers the run's config, history rows, summary, artifacts, id,
name, group, job_type and tags from it.

What stays ours, because wandb's reader cannot do it: **refusing a damaged file**. ``wandb leet
inspect`` skips a record whose checksum fails ("skipped corrupt data") and stops at a torn tail
("incomplete .wandb file"), and exits 0 in both cases, so a history read through it alone could
be silently short. ``verify`` walks the log itself and raises naming the file and the byte
offset; ``read_run`` calls it first (and also refuses a file on which wandb's reader reported
skipped data). The log is LevelDB-style: a 7-byte header (``:W&B``, magic 0xBEE1, version 0),
then 32 KiB blocks of records, each with a 7-byte header ``<I H B>`` (checksum, length, type
FULL=1 FIRST=2 MIDDLE=3 LAST=4); a block's tail shorter than a record header is zero padding.
wandb's writer stores the CRC-32 (zlib's, IEEE) of the record's data continued from the CRC-32 of
its one type byte (LevelDB itself uses CRC-32C and masks it; wandb does neither).
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

BLOCK = 32 * 1024
HEADER = 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4
#: CRC-32 of each record type byte: the seed of that record's checksum
_TYPE_CRC = [zlib.crc32(bytes([t])) for t in range(LAST + 1)]


def record_crc(kind: int, chunk: bytes) -> int:
    """The checksum wandb writes for a record of type ``kind`` holding ``chunk``."""
    return zlib.crc32(chunk, _TYPE_CRC[kind]) & 0xFFFFFFFF


def verify(path: str | Path) -> int:
    """Check every record of a ``.wandb`` file: the header, each record's checksum, no truncated
    record, no piece out of order. Returns the number of records; raises ValueError naming the
    byte offset of the first bad one."""
    path = Path(path)
    data = path.read_bytes()
    if len(data) < 7 or data[:4] != b":W&B":
        raise ValueError(f"{path} is not a wandb run file (no ':W&B' header)")
    magic, _version = struct.unpack("<HB", data[4:7])
    if magic != 0xBEE1:
        raise ValueError(f"{path}: unexpected wandb log magic {magic:#x}")
    pos, pending, n = 7, False, 0
    while pos + HEADER <= len(data):
        left = BLOCK - (pos % BLOCK)
        if left < HEADER:  # padding at the end of a block
            pos += left
            continue
        crc, length, kind = struct.unpack("<IHB", data[pos:pos + HEADER])
        if kind == 0 and length == 0:  # zero-filled tail of a block (or of the file)
            pos += left
            continue
        if kind not in (FULL, FIRST, MIDDLE, LAST):
            raise ValueError(f"{path}: unknown record type {kind} at byte {pos}")
        chunk = data[pos + HEADER:pos + HEADER + length]
        if len(chunk) != length:
            raise ValueError(f"{path}: record at byte {pos} is truncated ({len(chunk)} of {length} bytes)")
        if record_crc(kind, chunk) != crc:
            raise ValueError(f"{path}: record at byte {pos} fails its CRC check (corrupted file)")
        if (kind in (MIDDLE, LAST)) != pending:
            raise ValueError(f"{path}: record piece at byte {pos} is out of order (type {kind})")
        pending = kind in (FIRST, MIDDLE)
        n += kind in (FULL, LAST)
        pos += HEADER + length
    if pending:
        raise ValueError(f"{path}: the last record is truncated (its final piece is missing)")
    return n


@dataclass
class OfflineRun:
    path: Path
    config: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    artifacts: list[dict[str, Any]] = field(default_factory=list)
    group: str | None = None
    name: str | None = None
    id: str | None = None
    job_type: str | None = None
    tags: list[str] = field(default_factory=list)
    project: str | None = None

    @property
    def keys(self) -> set[str]:
        """Every key that appears in any history row."""
        return {k for row in self.history for k in row}

    def series(self, key: str) -> list[tuple[Any, Any]]:
        """(trainer/global_step or _step, value) pairs of one history key."""
        return [(row.get("trainer/global_step", row.get("_step")), row[key]) for row in self.history if key in row]

    def media(self) -> dict[str, str]:
        """Media keys (images, videos/GIFs, tables) -> their wandb type. wandb's reader prints a
        media value flattened into ``<key>._type``, ``<key>.path``, ... entries."""
        out = {}
        for row in self.history:
            for k, v in row.items():
                if k.endswith("._type") and isinstance(v, str):
                    out[k[: -len("._type")]] = v
                elif isinstance(v, dict) and "_type" in v:
                    out[k] = v["_type"]
        return out

    def artifact(self, type_: str) -> dict[str, Any] | None:
        """The last artifact of wandb type ``type_`` the run logged (name, aliases, files)."""
        found = [a for a in self.artifacts if a["type"] == type_]
        return found[-1] if found else None


def run_file(path: str | Path) -> Path:
    """The ``run-<id>.wandb`` file of ``path`` (the file itself, or an ``offline-run-*`` folder)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.wandb"))
        if not files:
            raise FileNotFoundError(f"no .wandb file in {path}")
        return files[0]
    return path


def leet_records(path: str | Path) -> list[dict[str, Any]]:
    """``wandb leet inspect --json <file>``: every record of the run file, as wandb prints it
    (offline: wandb's reader sends nothing anywhere). Raises where it reports skipped data."""
    f = run_file(path)
    env = dict(os.environ, WANDB_MODE="offline", WANDB_SILENT="true")
    p = subprocess.run([sys.executable, "-m", "wandb", "leet", "inspect", "--json", str(f)], capture_output=True,
                       text=True, env=env, timeout=300)
    if p.returncode != 0:
        raise ValueError(f"{f}: wandb leet inspect failed: {(p.stderr or p.stdout).strip()[:500]}")
    if "skipped corrupt data" in p.stderr:
        raise ValueError(f"{f}: wandb's reader skipped corrupt data: {p.stderr.strip()[:500]}")
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def read_run(path: str | Path) -> OfflineRun:
    """``run-<id>.wandb`` (or an ``offline-run-*`` folder holding one): checked record by record
    (``verify``), then read through wandb's own reader (``leet_records``)."""
    f = run_file(path)
    verify(f)
    run = OfflineRun(f)
    for rec in leet_records(f):
        kind = rec.get("type")
        body = rec.get(kind) or {}
        if kind == "history":
            run.history.append(dict(body.get("item") or {}))
        elif kind == "config":
            run.config.update(_config(body))
        elif kind == "summary":
            run.summary.update(body.get("update") or {})
        elif kind == "artifact":
            run.artifacts.append({"name": body.get("name"), "type": body.get("type"),
                                  "aliases": list(body.get("aliases") or []),
                                  "files": [c.get("path") for c in (body.get("manifest") or {}).get("contents", [])],
                                  "local_paths": {c.get("path"): c.get("local_path")
                                                  for c in (body.get("manifest") or {}).get("contents", [])},
                                  "metadata": json.loads(body["metadata"]) if body.get("metadata") else {}})
        elif kind == "run":
            run.group = body.get("run_group") or None
            run.name = body.get("display_name") or None
            run.id, run.job_type = body.get("run_id") or None, body.get("job_type") or None
            run.tags, run.project = list(body.get("tags") or []), body.get("project") or None
            run.config.update(_config(body.get("config") or {}))
    run.config.pop("_wandb", None)
    return run


def _config(body: dict[str, Any]) -> dict[str, Any]:
    return dict(body.get("update") or {})


def find_runs(root: str | Path) -> list[Path]:
    """Every offline run file under ``root`` (e.g. a sweep folder), sorted."""
    return sorted(Path(root).rglob("offline-run-*/run-*.wandb"))
