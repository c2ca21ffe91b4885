"""Evaluation: the paper's metrics of a trained checkpoint (``evaluate``), the quick look at
Fig. 7 (``fig7``), rendered clips (``clips``), the static HTML pages (``html``), the tables'
columns (``columns``) and the results files (``report``). The one place a checkpoint is loaded
for evaluation is :func:`load_model`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sgm.data.windows import WindowSpec
    from sgm.training.module import SGMModule


def load_model(ckpt: str | Path, map_location: str = "cpu") -> SGMModule:
    """The model of a checkpoint file, weights only, in eval mode (one line naming the file when it
    is missing or not an SGM checkpoint)."""
    from sgm.safe_load import safe_globals
    from sgm.training.module import SGMModule

    from sgm.atomic import CorruptFileError, verify_torch_file

    p = Path(str(ckpt))
    if not p.is_file():
        raise FileNotFoundError(f"ckpt={p} does not exist")
    try:
        verify_torch_file(p)  # every record's CRC-32: a corrupted file is refused, not evaluated
    except CorruptFileError as e:
        raise ValueError(f"ckpt={e}") from None
    try:
        # weights only: a checkpoint a user was handed must not run code when it is read
        with safe_globals():
            model = SGMModule.load_from_checkpoint(str(p), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - random bytes fail anywhere in the unpickler (IndexError ...)
        raise ValueError(f"ckpt={p} is not a loadable SGM checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    return model.eval()


def trained_window_spec(model: SGMModule) -> WindowSpec:
    """The windows ``model`` was trained on (length, step and crop from its checkpoint's
    ``data``; step 5 and no pixel crop for checkpoints from before that was kept), as the
    benchmarks cut a split to sample it."""
    from sgm.data.windows import WindowSpec

    hp = model.hparams
    trained = hp.get("data") or {}
    return WindowSpec(int(hp.window_length), int(trained.get("window_step", 5)), trained.get("crop_px"),
                      int(hp.crop_size))
