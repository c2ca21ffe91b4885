"""The ratings database: one row per (rater, clip), written and committed at once.

WAL journal and a busy timeout let two raters (two server threads, or two servers on one
folder) write at the same time; ``UNIQUE (rater, clip)`` with an upsert makes a changed score
replace the old one instead of adding a row. A rating is acknowledged to the page only after
its statement returned, i.e. after it was committed to the WAL: a server killed at any moment
loses no rating the page was told is saved.

``raters`` holds one row per (normalised) rater name with the SHA-256 of its token: the token
is the rater's only credential (``sgm.study.server``), and a copy of the database does not
give it away.
"""

from __future__ import annotations

import datetime as dt
import hashlib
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
RATERS = """
CREATE TABLE IF NOT EXISTS raters (
    name         TEXT PRIMARY KEY,
    token_sha256 TEXT NOT NULL UNIQUE,
    origin       TEXT NOT NULL CHECK (origin IN ('visit', 'invite')),
    created      TEXT NOT NULL
)
"""
BUSY_TIMEOUT_MS = 10_000


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def connect(path: str | Path, create: bool = True) -> sqlite3.Connection:
    """A connection in autocommit mode (every statement is its own committed transaction).

    ``create=False`` skips the schema statements (the server creates the tables once at start;
    a request then takes no schema lock)."""
    conn = sqlite3.connect(str(path), timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None)
    conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
    if create:
        conn.execute("PRAGMA journal_mode = WAL")  # persistent: set once, kept in the file
    conn.execute("PRAGMA synchronous = FULL")  # a rating the page was told is saved survives a power cut
    if create:
        conn.execute(SCHEMA)
        conn.execute(RATERS)
    return conn


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def add_rater(conn: sqlite3.Connection, name: str, token: str, origin: str) -> bool:
    """Register ``name`` with ``token``; False when the name is taken (also by a concurrent visit)."""
    cur = conn.execute("INSERT OR IGNORE INTO raters (name, token_sha256, origin, created) VALUES (?, ?, ?, ?)",
                       (name, token_hash(token), origin, _now()))
    return cur.rowcount == 1


def renew_token(conn: sqlite3.Connection, name: str, token: str) -> None:
    """Give ``name`` a new token (its old link stops working)."""
    conn.execute("UPDATE raters SET token_sha256 = ?, origin = 'invite' WHERE name = ?", (token_hash(token), name))


def rater_of(conn: sqlite3.Connection, token: str) -> str | None:
    """The rater whose token this is, or None."""
    row = conn.execute("SELECT name FROM raters WHERE token_sha256 = ?", (token_hash(token),)).fetchone()
    return row[0] if row else None


def has_rater(conn: sqlite3.Connection, name: str) -> bool:
    return conn.execute("SELECT 1 FROM raters WHERE name = ?", (name,)).fetchone() is not None


def upsert(conn: sqlite3.Connection, rater: str, clip: str, scene: int, motion: int) -> None:
    now = _now()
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
