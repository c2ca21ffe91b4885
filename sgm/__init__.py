"""sgm: Scene-aware Generative Network for human motion synthesis (Wang et al., CVPR 2021)."""

from pathlib import Path

__version__ = "0.1.0"

#: Repository root for an editable install (the checkout).
PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: The Hydra configs, shipped inside the package (package data): an installed sgm-train works anywhere.
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
