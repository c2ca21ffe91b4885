"""sgm-data: config composition, one-line errors, nothing half-written."""

import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from sgm import CONFIG_DIR
from sgm.cli.data import run_data

SGM_DATA = [sys.executable, "-m", "sgm.cli.data"]


@pytest.fixture
def cfg_factory():
    def make(*overrides):
        GlobalHydra.instance().clear()
        with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
            return compose("data", overrides=list(overrides))

    yield make
    GlobalHydra.instance().clear()


def test_run_data_builds_the_tiny_preset(tmp_path, cfg_factory):
    out = tmp_path / "tiny"
    cfg = cfg_factory("preset=tiny", f"out={out}", "progress=false", "summary=false")
    result = run_data(cfg)
    assert result["sequences"] == 10
    assert (out / "index.json").is_file() and (out / "stats.json").is_file()
    assert len(list((out / "sequences").glob("*.npz"))) == 10


def _run(*args, cwd):
    return subprocess.run([*SGM_DATA, *args], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, needle", [
    (["source=nope"], "source='nope' is not a known data source"),
    (["preset=huge", "out=x"], "preset='huge' is not a synthetic preset"),
    (["source=gta_im", "out=y"], "raw is required"),
    (["source=gta_im", "raw=/does/not/exist", "out=z"], "/does/not/exist"),
])
def test_bad_input_is_one_line(tmp_path, args, needle):
    p = _run(*args, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr
    assert not list(Path(tmp_path).iterdir()), "nothing is written on bad input"


def test_existing_out_is_not_touched(tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    p = _run(f"out={out}", "preset=tiny", cwd=tmp_path)
    assert p.returncode == 2 and "already exists" in p.stderr
    assert (out / "keep.txt").read_text() == "mine"


def test_failed_build_leaves_nothing(tmp_path, monkeypatch):
    import sgm.data.synth.build as build

    def boom(*a, **k):
        raise RuntimeError("motion planner exploded")

    monkeypatch.setattr(build, "generate_motion", boom)
    with pytest.raises(RuntimeError, match="exploded"):
        build.build_synth(tmp_path / "out", preset="tiny", workers=1, progress=False)
    assert list(tmp_path.iterdir()) == [], "no output folder and no temporary folder remain"
