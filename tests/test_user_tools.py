"""What a user of Lightning + Hydra + Optuna + wandb expects to find: configs at the top level
(and in the wheel), row names that follow the flags, Lightning callbacks from config with one-line
errors, the extras for Optuna's dashboard and JupyterLab, and Krippendorff's alpha against the
``krippendorff`` package. (The wandb and dashboard checks that need a run or a sweep are in
test_wandb.py and test_sweep.py.)"""

import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

from sgm.config import compose
from sgm.errors import ConfigError
from helpers import compose_cfg

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


# ---- configs at the top level, shipped in the wheel ----------------------------------------------

def test_configs_live_at_the_top_and_the_wheel_maps_them_into_the_package():
    import sgm
    from setuptools import find_packages

    assert sgm.CONFIG_DIR == REPO / "configs" and (REPO / "configs" / "train.yaml").is_file()
    assert not (REPO / "sgm" / "configs").exists()  # one place, no copy that can drift
    st = PYPROJECT["tool"]["setuptools"]
    assert st["package-dir"] == {"sgm.configs": "configs"}
    assert sorted(st["packages"]) == sorted(find_packages(str(REPO), include=["sgm*"]) + ["sgm.configs"])
    assert st["package-data"]["sgm.configs"] == ["*.yaml", "**/*.yaml"]


# ---- the row name follows the flags ----------------------------------------------------------------

@pytest.mark.parametrize("path", sorted((REPO / "configs" / "ablation").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_row_is_named_by_its_flags(path):
    cfg = compose("train", [f"ablation={path.stem}"])
    assert cfg.ablation.name == path.stem and cfg.name == path.stem and str(cfg.run_dir).startswith(f"runs/{path.stem}/")
    assert yaml.safe_load(path.read_text())["name"] == "${ablation_name:}"


@pytest.mark.parametrize("overrides, row", [
    (["ablation=md", "ablation.context=true"], "mdc"),
    (["ablation=mdpc", "ablation.projection=false"], "mdc"),
    (["ablation=m", "ablation.separate=false"], "csgn_split"),
    (["ablation=csgn_split", "ablation.depth=true"], "csgn_split+d"),
    (["ablation=m", "ablation.motion_critic=true"], "m+seq"),
    (["ablation=hp_gan", "ablation.motion_critic=false"], "hp_gan-seq"),
])
def test_a_flag_toggled_by_hand_renames_the_row(overrides, row):
    cfg = compose("train", overrides)
    assert cfg.ablation.name == row and cfg.name == row and str(cfg.run_dir).startswith(f"runs/{row}/")
    assert OmegaConf.to_container(cfg.ablation, resolve=True)["name"] == row  # what the checkpoint stores


def test_a_name_that_contradicts_the_flags_is_refused(tiny_synth, tmp_path):
    from sgm.training.train import validate_config

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=md", "ablation.context=true", "ablation.name=md")
    with pytest.raises(ConfigError, match=r"ablation.name=md contradicts the row's flags .*that row is mdc"):
        validate_config(cfg)
    validate_config(compose_cfg(tiny_synth, tmp_path, "ablation=md", "ablation.context=true", "name=my_label"))


# ---- Lightning callbacks from config -------------------------------------------------------------

def test_shipped_callbacks_build_as_lightning_callbacks():
    from lightning.pytorch.callbacks import EarlyStopping, LearningRateMonitor, ModelCheckpoint, RichProgressBar

    from sgm.training.callbacks import make_callbacks

    shipped = sorted(p.stem for p in (REPO / "configs" / "callbacks").glob("*.yaml"))
    assert shipped == ["best_checkpoint", "early_stopping", "lr_monitor", "none", "rich_progress_bar"]
    assert make_callbacks(compose("train")) == []  # the default adds nothing to the built-in ones
    cfg = compose("train", ["callbacks=[lr_monitor,early_stopping,best_checkpoint,rich_progress_bar]",
                            "run_dir=/tmp/x", "callbacks.early_stopping.patience=5"])
    cbs = make_callbacks(cfg)
    assert [type(c) for c in cbs] == [LearningRateMonitor, EarlyStopping, ModelCheckpoint, RichProgressBar]
    assert cbs[1].monitor == "val/fid_ave" and cbs[1].patience == 5
    assert cbs[2].monitor == "val/fid_ave" and cbs[2].dirpath == "/tmp/x/checkpoints/best"
    off = compose("train", ["callbacks=lr_monitor", "callbacks.lr_monitor=null"])
    assert make_callbacks(off) == []


def test_a_callback_of_ones_own_trains_with_its_arguments(tiny_synth, tmp_path):
    from sgm.training.train import train

    out = tmp_path / "count.txt"
    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=m", "max_batches=2", "trainer.limit_val_batches=0",
                            "sample_sheet=false", "quick_eval.windows=0", "checkpoint_every=null",
                            "+callbacks.count._target_=helpers.CountBatches", f"+callbacks.count.path={out}",
                            "+callbacks.count.tag=mine"))
    assert res["batches_seen"] == 2 and out.read_text() == "2 mine"


def test_early_stopping_ends_a_flat_run_and_result_json_says_so(tiny_synth, tiny_erd, tmp_path):
    import json

    from sgm.training.train import train

    quick = ("trainer.val_check_interval=2", "trainer.limit_val_batches=1", "quick_eval.windows=4",
             "quick_eval.num_samples=1", "quick_eval.reference_windows=48", f"quick_eval.bundle_path={tiny_erd}",
             "sample_sheet=false", "checkpoint_every=null", "ablation=m", "max_batches=8")
    # nothing lowers the best by 1e6: the second validation (batch 4) exhausts a patience of 1
    res = train(compose_cfg(tiny_synth, tmp_path, *quick, "callbacks=early_stopping",
                            "callbacks.early_stopping.patience=1", "callbacks.early_stopping.min_delta=1e6"))
    rec = json.loads((tmp_path / "run" / "result.json").read_text())["stopped_early"]
    assert res["batches_seen"] == 4 and rec["at_batch"] == 4 and rec["reason"] == "patience_exhausted"
    assert rec["monitor"] == "val/fid_ave" and rec["patience"] == 1 and rec["min_delta"] == 1e6
    assert rec["best"] == pytest.approx(res["val_history"][0]["fid_ave"], abs=1e-5)  # the history keeps 5 digits
    res = train(compose_cfg(tiny_synth, tmp_path / "cap", *quick))  # no rule: the batch cap ends it
    assert res["batches_seen"] == 8 and "stopped_early" not in res


@pytest.mark.parametrize("args, needle", [
    (["+callbacks.x._target_=nope.Nope"], "callbacks.x: cannot import _target_=nope.Nope (ModuleNotFoundError: "
                                          "No module named 'nope')"),
    (["+callbacks.x._target_=collections.OrderedDict"], "is a OrderedDict, not a Lightning callback"),
    (["callbacks=lr_monitor", "+callbacks.lr_monitor.bogus=1"], "unexpected keyword argument 'bogus'"),
    (["callbacks=lr_monitor", "logger=none"], "LearningRateMonitor logs to a logger, and logger=none has none"),
    (["callbacks=nope"], "callbacks='nope' is not a known callbacks option"),
    (["callbacks=[lr_monitor,nope]"], "callbacks='nope' is not a known callbacks option"),
    (["+trainer.callbacks=[]"], "trainer.callbacks is set by sgm-train itself: Lightning callbacks come from the "
                                "callbacks group"),
    (["+trainer.gradient_clip_val=1"], "trainer.gradient_clip_val=1: Lightning supports it only under automatic "
                                       "optimisation"),
    (["+trainer.accumulate_grad_batches=2"], "trainer.accumulate_grad_batches=2: Lightning supports it only"),
])
def test_bad_callbacks_and_trainer_keys_fail_in_one_line(tiny_synth, tmp_path, capsys, args, needle):
    from sgm.cli.train import main

    with pytest.raises(SystemExit) as e:
        main([f"data.root={tiny_synth}", f"run_dir={tmp_path}/run", *args])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and err.startswith("sgm-train: error: "), err
    assert needle in err, err
    assert not (tmp_path / "run").exists()  # nothing written


def test_the_docs_no_longer_call_gradient_clipping_a_valid_addition():
    from sgm.training import train as mod

    doc = " ".join(mod.check_trainer_keys.__doc__.split())
    assert "gradient_clip_val=1`` is a legitimate" not in doc and "refuses under manual optimisation" in doc
    assert "`+trainer.gradient_clip_val=1` is refused too" in (REPO / "README.md").read_text()


# ---- extras and where the README points -------------------------------------------------------------

def test_extras_for_the_dashboard_and_the_notebooks_and_the_readme_says_how():
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert any(d.startswith("optuna-dashboard") for d in extras["dashboard"])
    assert any(d.startswith("jupyterlab") for d in extras["notebooks"])
    assert any(d.startswith("optuna-dashboard") for d in extras["dev"])  # so CI runs the dashboard's page test
    readme = (REPO / "README.md").read_text()
    for needle in ("pip install -e '.[dashboard]'", "optuna-dashboard sqlite:///runs/sweeps/ablation_table1/study.db",
                   "pip install -e '.[notebooks]'", "jupyter lab notebooks/", "wandb leet runs/main_job/wandb",
                   "wandb leet inspect --summary", "callbacks=lr_monitor", "\nconfigs/ "):
        assert needle in readme, needle
    ci = (REPO / ".ci" / "run").read_text()
    assert "tmux" in ci and "chromium" in ci


# ---- Krippendorff's alpha against the package ------------------------------------------------------

def test_alpha_matches_the_krippendorff_package():
    """Ours (sgm/study/alpha.py) is kept: the study report needs no extra dependency and says None
    where alpha is undefined; this checks it against the ``krippendorff`` package (dev extra)."""
    import importlib.util
    import os

    if importlib.util.find_spec("krippendorff") is None:
        msg = "the alpha cross-check needs the krippendorff package (pip install -e '.[dev]')"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    import krippendorff as kd

    from sgm.study.alpha import krippendorff_alpha

    rng = np.random.default_rng(0)
    checked = 0
    for trial in range(40):
        units, coders = int(rng.integers(3, 25)), int(rng.integers(2, 6))
        data = rng.integers(1, 6, size=(units, coders)).astype(float)
        data[rng.random(data.shape) < rng.uniform(0, 0.5)] = np.nan
        if trial % 3 == 0:  # agreement, not noise: each unit's ratings near its own value
            data = np.where(np.isnan(data), np.nan, np.clip(np.round(rng.integers(1, 6, size=(units, 1))
                                                                      + rng.normal(0, 0.6, data.shape)), 1, 5))
        for level in ("nominal", "ordinal", "interval"):
            ours = krippendorff_alpha(data, level)
            try:
                theirs = kd.alpha(reliability_data=data.T, level_of_measurement=level)  # theirs: coders x units
            except (ValueError, ZeroDivisionError):
                theirs = float("nan")
            if ours is None:
                assert theirs is None or not np.isfinite(theirs), (trial, level, theirs)
            else:
                assert ours == pytest.approx(theirs, abs=1e-9), (trial, level)
                checked += 1
    assert checked > 90
    # Krippendorff's published example (2011, 4 coders x 12 units, missing values), as in test_study
    rel = np.array([[1, 2, 3, 3, 2, 1, 4, 1, 2, np.nan, np.nan, np.nan],
                    [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, np.nan, 3],
                    [np.nan, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, np.nan],
                    [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, np.nan]])
    for level in ("nominal", "ordinal", "interval"):
        assert krippendorff_alpha(rel.T, level) == pytest.approx(kd.alpha(reliability_data=rel,
                                                                          level_of_measurement=level))
    assert "against\n  the `krippendorff` package" in (REPO / "README.md").read_text()
