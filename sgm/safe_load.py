"""Loading files a user may have been handed (checkpoints, ERD bundles, cached statistics,
pretrained weights) without running code from them.

Every ``torch.load`` of the package is ``weights_only=True``: torch's restricted unpickler
rebuilds tensors, containers, numbers and strings, and refuses any other global unless it is
allow-listed. :data:`ALLOWED_GLOBALS` is that allow-list for what our files really hold beyond
those: nothing -- the module's hyper-parameters are plain containers (``sgm.training.train.make_module``
resolves the OmegaConf configs to dicts), ERD bundles and cached statistics are tensors and
plain metadata (``sgm.metrics.erd._plain``). A class added to a checkpoint later must be added
here, on purpose, and ``tests/test_safe_load.py`` shows a trained checkpoint loading under it.

Other formats: sequences are ``.npz`` read with ``allow_pickle=False``; GTA-IM's pickles go through
``sgm.data.gta_im.RestrictedUnpickler``; sweep files and configs are YAML read with safe loaders;
Optuna studies and results are JSON.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterator

import torch

#: Globals admitted beyond torch's weights-only defaults (see the module docstring): none.
ALLOWED_GLOBALS: tuple[Any, ...] = ()


@contextlib.contextmanager
def safe_globals() -> Iterator[None]:
    """Weights-only loads inside admit exactly :data:`ALLOWED_GLOBALS` beyond torch's defaults
    (wraps Lightning's loads too, which call ``torch.load(weights_only=True)`` themselves)."""
    with torch.serialization.safe_globals(list(ALLOWED_GLOBALS)):
        yield


def load(path: str | os.PathLike, map_location: Any = "cpu", mmap: bool | None = None) -> Any:
    """``torch.load`` that runs no code from the file (raises on anything not allow-listed);
    ``mmap`` maps the tensors instead of reading them (a quick look into a large checkpoint).
    A file path is verified first (``sgm.atomic.verify_torch_file``: every record's CRC-32), so a
    corrupted file raises ``sgm.atomic.CorruptFileError`` naming it instead of loading."""
    if isinstance(path, (str, os.PathLike)):
        from sgm.atomic import verify_torch_file

        verify_torch_file(path)
    with safe_globals():
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
