"""Every load of a file a user may have been handed runs no code from it.

Each malicious file, when unpickled by a plain ``pickle.load`` / ``torch.load(weights_only=False)``,
would create a marker file; each test loads it through the project's path for that kind of file
and asserts that the load is refused and the marker does not exist. The first test shows that
the payload really works, so that an absent marker means something.
"""

import pickle
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import compose_cfg

REPO = Path(__file__).resolve().parents[1]


class Payload:
    """Unpickling this calls ``open(marker, "w")``: the file appears iff code from the file ran."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def evil_torch(path: Path, marker: Path, payload_in: str = "state_dict") -> Path:
    """A torch.save file whose entry ``payload_in`` holds the payload beside real tensors."""
    obj = {"state_dict": {"w": torch.zeros(2)}, "format": "sgm-erd-bundle", "version": 1}
    obj[payload_in] = Payload(marker)
    torch.save(obj, path)
    return path


def evil_pickle(path: Path, marker: Path) -> Path:
    path.write_bytes(pickle.dumps({"state_dict": Payload(marker)}))
    return path


def test_the_payload_runs_when_loaded_unsafely(tmp_path):
    marker = tmp_path / "ran"
    torch.load(evil_torch(tmp_path / "x.pt", marker), weights_only=False)
    assert marker.exists(), "the payload must work, or the tests below prove nothing"


def test_every_torch_load_in_the_package_is_weights_only():
    """Static check: ``torch.load`` only in sgm/safe_load.py; Lightning loads say weights_only=True."""
    offenders = []
    for p in sorted((REPO / "sgm").rglob("*.py")):
        text = p.read_text()
        if p.name != "safe_load.py" and re.search(r"torch\.load\(", text):
            offenders.append(f"{p.relative_to(REPO)}: torch.load")
        for m in re.finditer(r"(load_from_checkpoint|\.fit)\((.*)", text):
            if "ckpt" in m.group(2) and "weights_only=True" not in m.group(2):
                offenders.append(f"{p.relative_to(REPO)}: {m.group(0)[:60]}")
        if re.search(r"pickle\.loads?\(|allow_pickle=True|yaml\.load\(|yaml\.unsafe_load", text):
            offenders.append(f"{p.relative_to(REPO)}: unsafe pickle/yaml load")
    assert not offenders, offenders
    from sgm.safe_load import ALLOWED_GLOBALS

    assert ALLOWED_GLOBALS == (), "a class added to the allow-list must come with a reason in safe_load.py"


@pytest.mark.parametrize("maker", [evil_torch, evil_pickle])
def test_safe_load_refuses_code(tmp_path, maker):
    from sgm.safe_load import load

    marker = tmp_path / "ran"
    with pytest.raises(pickle.UnpicklingError):
        load(maker(tmp_path / "x.pt", marker))
    assert not marker.exists()


@pytest.mark.parametrize("maker", [evil_torch, evil_pickle])
def test_erd_bundle(tmp_path, maker):
    from sgm.metrics.erd import load_erd_bundle

    marker = tmp_path / "ran"
    with pytest.raises(ValueError, match="not a readable ERD bundle"):
        load_erd_bundle(maker(tmp_path / "erd_bundle.pt", marker))
    assert not marker.exists()


def test_pretrained_resnet_weights(tmp_path):
    from sgm.models.resnet import ResNet18, load_pretrained

    marker = tmp_path / "ran"
    with pytest.raises(pickle.UnpicklingError):
        load_pretrained(ResNet18(), evil_torch(tmp_path / "resnet18.pth", marker))
    assert not marker.exists()


@pytest.mark.parametrize("maker", [evil_torch, evil_pickle])
def test_resume_checkpoint(tiny_synth, tmp_path, maker):
    """``ckpt_path=`` (resume): refused in one line before Lightning is given the file."""
    from sgm.errors import ConfigError
    from sgm.training.train import train

    marker = tmp_path / "ran"
    bad = maker(tmp_path / "last.ckpt", marker)
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "trainer.limit_train_batches=1",
                      "trainer.limit_val_batches=0", "sample_sheet=false", f"ckpt_path={bad}")
    with pytest.raises(ConfigError, match="is not a loadable checkpoint"):
        train(cfg)
    assert not marker.exists()
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_lightning_resume_path_is_weights_only(tiny_synth, tmp_path, monkeypatch):
    """Past our own check (switched off here), Lightning's load of the resume file refuses it too."""
    import sgm.training.train as train_mod

    monkeypatch.setattr(train_mod, "check_resume", lambda *a, **k: None)
    marker = tmp_path / "ran"
    bad = evil_torch(tmp_path / "last.ckpt", marker)
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "trainer.limit_train_batches=1",
                      "trainer.limit_val_batches=0", "sample_sheet=false", "quick_eval.windows=0", f"ckpt_path={bad}")
    with pytest.raises(pickle.UnpicklingError):
        train_mod.train(cfg)
    assert not marker.exists()


def test_reference_statistics_cache_beside_the_bundle(tiny_synth, tiny_erd, tmp_path):
    """A malicious Motion FID reference cache beside the ERD bundle (read by sgm-eval and the
    quick validation) runs nothing: it is not trusted, and rebuilt with real statistics."""
    from sgm.data.windows import WindowSpec
    from sgm.metrics.erd import load_erd_bundle
    from sgm.metrics.motion_fid import reference_cache_path, reference_fid
    from sgm.safe_load import load

    bundle_path = tmp_path / "erd" / "erd_bundle.pt"
    bundle_path.parent.mkdir()
    shutil.copy2(tiny_erd, bundle_path)
    spec = WindowSpec()
    cache = reference_cache_path(bundle_path, tiny_synth, spec, 48, 0, None)
    marker = tmp_path / "ran"
    evil_torch(cache, marker)
    fid, info = reference_fid(load_erd_bundle(bundle_path), bundle_path, tiny_synth, spec, 48, 0)
    assert not marker.exists() and not info["cached"]
    assert set(load(cache)) == set(fid._defaults), "the cache is rewritten with real statistics"


def test_sequence_npz_with_an_object_array(tmp_path):
    """A sequence file whose array is a pickled object: read with allow_pickle=False, refused."""
    from sgm.data.format import DataFormatError, load_sequence

    marker = tmp_path / "ran"
    arr = np.empty(1, dtype=object)
    arr[0] = Payload(marker)
    path = tmp_path / "seq.npz"
    np.savez(path, joints_world=arr, format_version=np.array(1))
    with pytest.raises(DataFormatError):
        load_sequence(path)
    assert not marker.exists()


def test_gta_im_pickle(tmp_path):
    """GTA-IM's info_frames.pickle with a payload: the sequence is skipped, nothing ran."""
    from gta_fixture import make_gta_im_sequence

    from sgm.data.gta_im import convert_gta_im

    raw = tmp_path / "raw"
    make_gta_im_sequence(raw, num_frames=70)
    marker = tmp_path / "ran"
    (next(raw.iterdir()) / "info_frames.pickle").write_bytes(pickle.dumps([Payload(marker)]))
    with pytest.raises(ValueError, match="refused to unpickle"):
        convert_gta_im(raw, tmp_path / "out", progress=False)
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_a_trained_checkpoint_loads_under_the_allow_list(tiny_synth, tmp_path):
    """What our checkpoints really hold loads weights-only with ALLOWED_GLOBALS (no class missing)."""
    from sgm.eval import load_model
    from sgm.safe_load import load
    from sgm.training.train import train

    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", "max_batches=1", "trainer.limit_val_batches=0",
                            "sample_sheet=false", "quick_eval.windows=0", "checkpoint_every=null"))
    state = load(res["checkpoint"])
    assert isinstance(state["hyper_parameters"]["ablation"], dict) and state["state_dict"]
    assert load_model(res["checkpoint"]).hparams.ablation["name"] == "mdpc"
