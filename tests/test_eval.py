"""sgm-eval: the paper's table from a checkpoint, the GT row, and one-line errors."""

import json
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from sgm import CONFIG_DIR
from sgm.evaluate import evaluate, markdown_table
from sgm.train import train
from test_module import compose_cfg


@pytest.fixture(scope="module")
def trained(tiny_synth, tiny_erd, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalrun")
    res = train(compose_cfg(tiny_synth, tmp, "ablation=mdpc", "debug=limit", "trainer.limit_val_batches=0",
                            "sample_sheet=false"))
    return res["checkpoint"], tiny_erd, tmp


def eval_cfg(*overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        cfg = compose("eval", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return cfg


def test_evaluate_writes_the_table(trained, tiny_synth, tmp_path):
    ckpt, bundle, _ = trained
    out = tmp_path / "eval"
    res = evaluate(eval_cfg(f"ckpt={ckpt}", f"data.root={tiny_synth}", f"erd.path={bundle}", f"out={out}",
                            "splits=[test]", "num_samples=3", "max_windows=12", "reference_windows=60",
                            "progress=false", "collision.stride=2"))
    r = res["splits"]["test"]
    assert r["windows"] == 12
    gen, gt = r["generated"], r["gt"]
    for row in (gen, gt):
        assert set(row["motion_fid"]) >= {"short", "mid", "long", "ave", "per_pair", "n_real", "n_fake"}
        assert row["non_collision"]["num_motions"] in (12, 36)
    assert gen["non_collision"]["num_motions"] == 36 and gt["non_collision"]["num_motions"] == 12
    # ground truth of the synthetic benchmark never penetrates furniture: about 1 at the small radius
    assert gt["non_collision"]["per_radius"]["30"] >= 0.9
    # an almost untrained generator is far from the real motions
    assert gen["motion_fid"]["ave"] > gt["motion_fid"]["ave"]
    d = gen["diversity"]
    assert len(d["traj_std_curve_m"]) == 64 and d["apd"] > 0 and d["ade"] > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["splits"]["test"]["generated"]["motion_fid"]["ave"] == pytest.approx(gen["motion_fid"]["ave"])
    md = (out / "results.md").read_text()
    assert "| mdpc |" in md and "| GT |" in md and "FID short" in md
    assert (out / "plots.png").read_bytes()[:4] == b"\x89PNG"


def test_markdown_table_layout():
    row = {"name": "x", "motion_fid": {"short": 1.0, "mid": 2.0, "long": 3.0, "ave": 2.0},
           "non_collision": {"per_radius": {"30": 0.9, "45": 0.8, "60": 0.7}, "mean": 0.8}}
    md = markdown_table([row]).splitlines()
    assert md[2] == "| x | 1.0 | 2.0 | 3.0 | 2.0 | 0.900 | 0.800 | 0.700 | 0.800 |"


@pytest.mark.parametrize("args, needle", [
    (["ckpt=/no/such.ckpt"], "ckpt=/no/such.ckpt does not exist"),
    (["task=nope"], "task='nope' is not one of eval, train_erd"),
    ([], "ckpt is required"),
])
def test_cli_errors(tmp_path, args, needle):
    p = subprocess.run([sys.executable, "-m", "sgm.cli.eval", *args], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr


def test_missing_erd_bundle_is_one_line(trained, tiny_synth, tmp_path):
    ckpt, _, _ = trained
    p = subprocess.run([sys.executable, "-m", "sgm.cli.eval", f"ckpt={ckpt}", f"data.root={tiny_synth}",
                        f"erd.path={tmp_path}/none.pt"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "task=train_erd" in p.stderr and len(p.stderr.strip().splitlines()) == 1
