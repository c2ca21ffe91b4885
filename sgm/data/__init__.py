"""Data layer: the canonical sequence format, sources (synthetic, GTA-IM), windows, DataModule."""

from sgm.data.format import (
    ACTIONS,
    BOX_CLASSES,
    FORMAT_VERSION,
    SPLITS,
    Camera,
    DataFormatError,
    SceneGeometry,
    Sequence,
    load_sequence,
    save_sequence,
    validate_sequence,
)

__all__ = [
    "ACTIONS", "BOX_CLASSES", "FORMAT_VERSION", "SPLITS", "Camera", "DataFormatError", "SceneGeometry",
    "Sequence", "load_sequence", "save_sequence", "validate_sequence",
]
