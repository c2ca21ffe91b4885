"""Nothing accepted silently, nothing lost: run_dir reuse, batches larger than the split,
``sgm-data overwrite=true`` on folders that are not datasets, SIGTERM during a build.
(Unknown keys and the sweep's objective checked before any trial are cases of
tests/test_bad_inputs.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sgm.errors import ConfigError
from sgm.training.train import train
from helpers import compose_cfg

REPO = Path(__file__).resolve().parents[1]
QUICK = ("max_batches=1", "trainer.limit_val_batches=0", "sample_sheet=false", "quick_eval.windows=0",
         "checkpoint_every=null")


def _files(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def test_run_dir_of_another_run_is_refused_and_overwrite_replaces_it_whole(tiny_synth, tmp_path):
    from sgm.safe_load import load

    first = train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK))
    run = Path(first["run_dir"])
    before = _files(run)
    assert {"checkpoints/last.ckpt", "checkpoints/final.ckpt", "result.json"} <= set(before)
    with pytest.raises(ConfigError, match="holds another run"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=md", *QUICK))
    assert _files(run) == before, "a refused run changes nothing"
    train(compose_cfg(tiny_synth, tmp_path, "ablation=md", *QUICK, "overwrite=true"))
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["final.ckpt", "last.ckpt"], \
        "no last-v1.ckpt beside the old run's last.ckpt"
    for name in ("last.ckpt", "final.ckpt"):
        assert load(run / "checkpoints" / name)["hyper_parameters"]["ablation"]["name"] == "md"
    assert json.loads((run / "result.json").read_text())["ablation"] == "md"


def test_resuming_into_the_own_run_dir_is_allowed(tiny_synth, tmp_path):
    train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK))
    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK[1:], "max_batches=2", "ckpt_path=last"))
    assert res["batches_seen"] == 2


def test_resume_with_weights_of_another_shape_is_one_line(tiny_synth, tmp_path):
    """Same ablation, other network width: the state_dict check in train() names the checkpoint."""
    train(compose_cfg(tiny_synth, tmp_path / "a", "ablation=m", *QUICK))
    ckpt = tmp_path / "a" / "run" / "checkpoints" / "last.ckpt"
    with pytest.raises(ConfigError, match=r"ckpt_path=.*does not fit this configuration.*of another shape"):
        train(compose_cfg(tiny_synth, tmp_path / "b", "ablation=m", *QUICK, "model.hidden=48", f"ckpt_path={ckpt}"))
    assert not (tmp_path / "b" / "run" / "checkpoints").exists()


def test_a_batch_larger_than_the_valid_windows_trains_nothing_and_fails(tiny_synth, tmp_path, monkeypatch):
    """The exact check in train() (after the window validity filter), past the index-based
    upper bound of validate_config (switched off here)."""
    import sgm.training.train as t

    monkeypatch.setattr(t, "max_train_windows", lambda cfg: 10**9)
    with pytest.raises(ConfigError, match=r"data.batch_size=5000 is larger than the \d+ windows"):
        t.train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK, "data.batch_size=5000"))
    assert not (tmp_path / "run" / "checkpoints").exists() and not (tmp_path / "run" / "result.json").exists()


def test_overwrite_replaces_a_processed_root_only(tmp_path):
    from sgm.data.io import atomic_output_dir, write_index

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(FileExistsError, match="not a processed dataset"):
        with atomic_output_dir(mine, overwrite=True):
            pass
    assert (mine / "notes.txt").read_text() == "keep" and [p.name for p in tmp_path.iterdir()] == ["mine"]
    data = tmp_path / "data"
    data.mkdir()
    write_index(data, "synth", [], {})
    (data / "old.txt").write_text("old")
    with atomic_output_dir(data, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in data.iterdir()) == ["new.txt"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_output_dir(empty, overwrite=True) as tmp:
        (tmp / "x").write_text("x")
    assert (empty / "x").is_file()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_build_leaves_no_temporary_folder(tmp_path, sig):
    out = tmp_path / "built"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "sgm.cli.data", "preset=tiny", f"out={out}", "workers=2",
                          "progress=false", "summary=false"], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         # a shell's background job ignores SIGINT, and Python keeps an inherited SIG_IGN
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 300
        while not list(tmp_path.glob(".built.tmp-*")):
            assert p.poll() is None and time.time() < deadline, "the build ended before it could be stopped"
            time.sleep(0.05)
        p.send_signal(sig)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == [], "neither the dataset nor its temporary folder remains"
