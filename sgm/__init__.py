"""sgm: Scene-aware Generative Network for human motion synthesis (Wang et al., CVPR 2021)."""

from pathlib import Path

__version__ = "0.1.0"

#: Repository root (the folder holding ``configs/``) for an editable install.
PROJECT_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = PROJECT_ROOT / "configs"
