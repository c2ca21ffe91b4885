"""The ratings database: one row per (rater, clip), written and committed at once.

WAL journal and a busy timeout let two raters (two server threads, or two servers on one
folder) write at the same time; ``UNIQUE (rater, clip)`` with an upsert makes a changed score
replace the old one instead of adding a row.
"""

from __future__ import annotations

import datetime as dt
import sqlite3
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS ratings (
    rater   TEXT NOT NULL,
    clip    TEXT NOT NULL,
    scene   INTEGER NOT NULL CHECK (scene BETWEEN 1 AND 5),
    motion  INTEGER NOT NULL CHECK (motion BETWEEN 1 AND 5),
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    UNIQUE (rater, clip)
)
"""
BUSY_TIMEOUT_MS = 10_000


def connect(path: str | Path) -> sqlite3.Connection:
    """A connection in autocommit mode (every statement is its own committed transaction)."""
    conn = sqlite3.connect(str(path), timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None)
    conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = FULL")  # a rating the page was told is saved survives a power cut
    conn.execute(SCHEMA)
    return conn


def upsert(conn: sqlite3.Connection, rater: str, clip: str, scene: int, motion: int) -> None:
    now = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    conn.execute("INSERT INTO ratings (rater, clip, scene, motion, created, updated) VALUES (?, ?, ?, ?, ?, ?) "
                 "ON CONFLICT (rater, clip) DO UPDATE SET scene = excluded.scene, motion = excluded.motion, "
                 "updated = excluded.updated", (rater, clip, int(scene), int(motion), now, now))


def ratings_of(conn: sqlite3.Connection, rater: str) -> dict[str, dict[str, int]]:
    rows = conn.execute("SELECT clip, scene, motion FROM ratings WHERE rater = ?", (rater,)).fetchall()
    return {c: {"scene": s, "motion": m} for c, s, m in rows}


def all_ratings(path: str | Path) -> list[tuple[str, str, int, int]]:
    """Every (rater, clip, scene, motion); empty when no rating was given yet."""
    if not Path(path).is_file():
        return []
    conn = connect(path)
    try:
        return conn.execute("SELECT rater, clip, scene, motion FROM ratings ORDER BY rater, clip").fetchall()
    finally:
        conn.close()
