import os

import pytest

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("WANDB_DISABLE_GIT", "true")


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """The tiny synthetic benchmark, built once per test session (with stats and summary)."""
    from sgm.data.synth.build import build_synth

    root = tmp_path_factory.mktemp("synth") / "tiny"
    build_synth(root, preset="tiny", seed=0, workers=2, progress=False, summary=True)
    return root
