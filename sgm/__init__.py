"""sgm: Scene-aware Generative Network for human motion synthesis (Wang et al., CVPR 2021)."""

from pathlib import Path

__version__ = "0.1.0"

_PACKAGE = Path(__file__).resolve().parent
#: Repository root for an editable install (the checkout).
PROJECT_ROOT = _PACKAGE.parent
#: The Hydra configs: ``configs/`` at the top of the checkout (a checkout, an editable install),
#: or the same files inside an installed wheel (``sgm/configs/``, mapped there from ``configs/``
#: by pyproject.toml's package-dir), so an installed ``sgm-train`` works from any folder.
CONFIG_DIR = _PACKAGE / "configs" if (_PACKAGE / "configs" / "train.yaml").is_file() else PROJECT_ROOT / "configs"


def _register_resolvers() -> None:
    from sgm.ablation import register_resolver

    register_resolver()


_register_resolvers()  # ``${ablation_name:}`` in configs/ablation/*.yaml: the row name follows the flags
