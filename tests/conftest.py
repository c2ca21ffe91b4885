import os
from pathlib import Path

import pytest

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("WANDB_DISABLE_GIT", "true")

#: The name prefix of the temporary folders of session fixtures, which live until the session ends.
SESSION = "session-"


@pytest.fixture(scope="module", autouse=True)
def _module_checkpoints_removed(tmp_path_factory):
    """At the end of each test module, delete the checkpoints (``*.ckpt``, ~180 MB each) in the
    temporary folders made during it, except those of session fixtures: module fixtures' folders
    live to the end of the session and would otherwise fill a small disk (17 GB in one run).
    Everything else of a failed test's folder stays for reading."""
    base = tmp_path_factory.getbasetemp()
    before = set(base.iterdir())
    yield
    for folder in set(base.iterdir()) - before:
        if not folder.name.startswith(SESSION):
            for ckpt in Path(folder).rglob("*.ckpt"):
                ckpt.unlink(missing_ok=True)


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """The tiny synthetic benchmark, built once per test session (with stats and summary)."""
    from sgm.data.synth.build import build_synth

    root = tmp_path_factory.mktemp(SESSION + "synth") / "tiny"
    build_synth(root, preset="tiny", seed=0, workers=2, progress=False, summary=True)
    return root


@pytest.fixture(scope="session")
def tiny_erd(tiny_synth, tmp_path_factory):
    """Few-second ERD feature extractors for the tiny benchmark (clip lengths 16 and 32)."""
    from sgm.metrics.erd import train_erd_bundle

    bundle = tmp_path_factory.mktemp(SESSION + "erd") / "erd.pt"
    train_erd_bundle(tiny_synth, (16, 32), epochs=1, enc=16, lstm=32, dec=(16, 8), path=bundle,
                     progress=False, max_clips=200)
    return bundle


@pytest.fixture(scope="session")
def tiny_ckpts(tiny_synth, tmp_path_factory):
    """Two checkpoints of the tiny benchmark (csgn and mdpc, two training batches each) with
    the names the study and HTML-report tests give them."""
    from helpers import compose_cfg

    from sgm.training.train import train

    out = {}
    for name, ablation in (("CSGNbaseline", "csgn"), ("FullModelMG", "mdpc")):
        tmp = tmp_path_factory.mktemp(f"{SESSION}ckpt_{ablation}")
        res = train(compose_cfg(tiny_synth, tmp, f"ablation={ablation}", "trainer.max_epochs=1",
                                "trainer.limit_train_batches=2", "trainer.limit_val_batches=0", "sample_sheet=false"))
        out[name] = res["checkpoint"]
    return out
