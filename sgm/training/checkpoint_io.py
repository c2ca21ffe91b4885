"""Lightning's checkpoint saves and loads, made safe: every save (``last.ckpt`` of
``ModelCheckpoint``, the numbered ``batch_*.ckpt``, ``final.ckpt``, ``diverged.ckpt``) is written
to a temporary file in the checkpoint's own folder, fsync'd and renamed over the target
(``sgm.atomic``), never through the system temp folder and a cross-file-system move; every load
checks the file's CRC-32 records first (``sgm.atomic.verify_torch_file``), so a corrupted
checkpoint is refused in one line instead of being resumed from."""

from __future__ import annotations

import time
from typing import Any, Optional

from lightning.pytorch.plugins.io import TorchCheckpointIO

from sgm.atomic import save_torch, verify_torch_file


class AtomicCheckpointIO(TorchCheckpointIO):
    """``Trainer(plugins=[AtomicCheckpointIO()])``; ``seconds``: the duration of each save."""

    def __init__(self) -> None:
        super().__init__()
        self.seconds: list[float] = []

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Optional[Any] = None) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO.save_checkpoint takes no storage_options")
        t0 = time.perf_counter()
        save_torch(checkpoint, path)
        self.seconds.append(time.perf_counter() - t0)

    def load_checkpoint(self, path, map_location: Any = lambda storage, loc: storage,
                        weights_only: Optional[bool] = None) -> dict[str, Any]:
        verify_torch_file(path)
        return super().load_checkpoint(path, map_location=map_location, weights_only=weights_only)
