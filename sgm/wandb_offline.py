"""Read an offline wandb run (``run-<id>.wandb``) back without a server: history, config, summary.

The file is a LevelDB-style log: a 7-byte header (``:W&B``, magic 0xBEE1, version 0), then 32 KiB
blocks of records, each with a 7-byte header ``<I H B>`` (checksum, length, type FULL=1 FIRST=2
MIDDLE=3 LAST=4); a block's tail shorter than a record header is zero padding. Each reassembled
payload is a ``wandb.proto.wandb_internal_pb2.Record``. Used by the tests and the results notebook.

The checksum is checked for every record: wandb's writer stores the CRC-32 (zlib's, IEEE) of the
record's data continued from the CRC-32 of its one type byte (LevelDB itself uses CRC-32C and masks
it; wandb does neither). A record that fails it (a torn or corrupted file) is an error naming the
file and the byte offset, never a silently wrong history.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

BLOCK = 32 * 1024
HEADER = 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4
#: CRC-32 of each record type byte: the seed of that record's checksum
_TYPE_CRC = [zlib.crc32(bytes([t])) for t in range(LAST + 1)]


def record_crc(kind: int, chunk: bytes) -> int:
    """The checksum wandb writes for a record of type ``kind`` holding ``chunk``."""
    return zlib.crc32(chunk, _TYPE_CRC[kind]) & 0xFFFFFFFF


def _payloads(path: Path) -> Iterator[bytes]:
    data = path.read_bytes()
    if len(data) < 7 or data[:4] != b":W&B":
        raise ValueError(f"{path} is not a wandb run file (no ':W&B' header)")
    magic, version = struct.unpack("<HB", data[4:7])
    if magic != 0xBEE1:
        raise ValueError(f"{path}: unexpected wandb log magic {magic:#x}")
    pos, pending = 7, b""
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
        pos += HEADER + length
        if kind == FULL:
            yield chunk
        elif kind == FIRST:
            pending = chunk
        elif kind == MIDDLE:
            pending += chunk
        else:
            yield pending + chunk
            pending = b""


def _item_value(item) -> Any:
    if item.value_json:
        try:
            return json.loads(item.value_json)
        except json.JSONDecodeError:
            return item.value_json
    return None


def _key(item) -> str:
    return "/".join(item.nested_key) if item.nested_key else item.key


@dataclass
class OfflineRun:
    path: Path
    config: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    group: str | None = None
    name: str | None = None
    id: str | None = None
    job_type: str | None = None
    tags: list[str] = field(default_factory=list)

    @property
    def keys(self) -> set[str]:
        """Every key that appears in any history row."""
        return {k for row in self.history for k in row}

    def series(self, key: str) -> list[tuple[Any, Any]]:
        """(trainer/global_step or _step, value) pairs of one history key."""
        return [(row.get("trainer/global_step", row.get("_step")), row[key]) for row in self.history if key in row]

    def media(self) -> dict[str, str]:
        """Media keys (images, videos/GIFs, tables) -> their wandb type. History rows store a media
        value flattened into ``<key>/_type``, ``<key>/path``, ... entries."""
        out = {}
        for row in self.history:
            for k, v in row.items():
                if k.endswith("/_type") and isinstance(v, str):
                    out[k[: -len("/_type")]] = v
                elif isinstance(v, dict) and "_type" in v:
                    out[k] = v["_type"]
        return out


def read_run(path: str | Path) -> OfflineRun:
    """Parse ``run-<id>.wandb`` (or an ``offline-run-*`` folder holding one)."""
    from wandb.proto import wandb_internal_pb2 as pb

    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.wandb"))
        if not files:
            raise FileNotFoundError(f"no .wandb file in {path}")
        path = files[0]
    run = OfflineRun(path)
    for payload in _payloads(path):
        rec = pb.Record()
        rec.ParseFromString(payload)
        kind = rec.WhichOneof("record_type")
        if kind == "history":
            run.history.append({_key(it): _item_value(it) for it in rec.history.item})
        elif kind == "config":
            for it in rec.config.update:
                run.config[_key(it)] = _item_value(it)
        elif kind == "summary":
            for it in rec.summary.update:
                run.summary[_key(it)] = _item_value(it)
        elif kind == "run":
            run.group = rec.run.run_group or None
            run.name = rec.run.display_name or None
            run.id, run.job_type, run.tags = rec.run.run_id or None, rec.run.job_type or None, list(rec.run.tags)
            for it in rec.run.config.update:
                run.config[_key(it)] = _item_value(it)
    return run


def find_runs(root: str | Path) -> list[Path]:
    """Every offline run file under ``root`` (e.g. a sweep folder), sorted."""
    return sorted(Path(root).rglob("offline-run-*/run-*.wandb"))
