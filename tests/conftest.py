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


@pytest.fixture(scope="session")
def tiny_erd(tiny_synth, tmp_path_factory):
    """Few-second ERD feature extractors for the tiny benchmark (clip lengths 16 and 32)."""
    from sgm.metrics.erd import train_erd_bundle

    bundle = tmp_path_factory.mktemp("erd") / "erd.pt"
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
        tmp = tmp_path_factory.mktemp(f"ckpt_{ablation}")
        res = train(compose_cfg(tiny_synth, tmp, f"ablation={ablation}", "trainer.max_epochs=1",
                                "trainer.limit_train_batches=2", "trainer.limit_val_batches=0", "sample_sheet=false"))
        out[name] = res["checkpoint"]
    return out
