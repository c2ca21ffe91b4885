"""An opened processed root: the folder checked once and its ``index.json`` read once, then handed
down to the datasets, the ERD bundle's window motions and the Motion FID reference, instead of
each of them checking the folder and reading the index again. Sequences are loaded on demand by
whoever needs them (they are not kept: a split's sequences can be large)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from sgm.data.io import read_index
from sgm.data.windows import check_root, sequence_path, split_entries


class DataRoot(os.PathLike):
    """A processed root (``sgm-data``'s output). It is a path-like too (``Path(root)``,
    ``str(root)``), so code written for paths takes it unchanged."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = check_root(path)
        self._index: dict[str, Any] | None = None

    @classmethod
    def open(cls, root: "str | os.PathLike | DataRoot") -> "DataRoot":
        """``root`` itself when it is already open, else a new one (the folder checked now)."""
        return root if isinstance(root, DataRoot) else cls(root)

    def __fspath__(self) -> str:
        return str(self.path)

    def __str__(self) -> str:
        return str(self.path)

    def __repr__(self) -> str:
        return f"DataRoot({str(self.path)!r})"

    @property
    def index(self) -> dict[str, Any]:
        """``index.json`` (read at first use, then kept)."""
        if self._index is None:
            self._index = read_index(self.path)
        return self._index

    def entries(self, split: str) -> list[dict[str, Any]]:
        """Index entries of one split, in index order."""
        return split_entries(self.index, split)

    def sequence_path(self, entry: dict[str, Any]) -> Path:
        return sequence_path(self.path, entry)

    @property
    def joint_sets(self) -> set[str]:
        return {e["joint_set"] for e in self.index["sequences"]}

    @property
    def scene_names(self) -> tuple[str, ...]:
        """Every scene id of the index, sorted (their positions are the datasets' scene codes)."""
        return tuple(sorted({e["scene_id"] for e in self.index["sequences"]}))
