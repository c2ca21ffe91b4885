"""sgm-sweep: sweep files, trials through train(cfg) + evaluate(cfg), failures, resume, two workers,
reports, and the offline wandb runs read back."""

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import torch
import yaml

from sgm.sweep import SweepError, load_sweep
from sgm.sweep.driver import TrialCallback, run_sweep
from sgm.sweep.report import build_report
from sgm.wandb_offline import find_runs, read_run
from helpers import SMALL, _env, _sweep_cmd, states, write_sweep

REPO = Path(__file__).resolve().parents[1]
TS = optuna.trial.TrialState


# ---- sweep files ---------------------------------------------------------------------------------

def test_shipped_sweeps_load():
    t1 = load_sweep(REPO / "sweeps" / "ablation_table1.yaml")
    assert t1.is_grid and t1.trials == 18 and t1.protocol == "cpu"
    assert [p["ablation"] for p in t1.grid_points()[::3]] == ["csgn", "m", "md", "mdp", "mdc", "mdpc"]
    assert "max_batches=250" in t1.train and t1.storage == "sqlite:///runs/sweeps/ablation_table1/study.db"
    assert t1.eval["bootstrap.replicates"] == 200
    et = load_sweep(REPO / "sweeps" / "ablation_table1.yaml", ["protocol=equal_time"])
    assert "max_batches=null" in et.train and any(o.startswith("trainer.max_time=") for o in et.train)
    gpu = load_sweep(REPO / "sweeps" / "ablation_table1.yaml", ["protocol=gpu"])
    assert "trainer.max_epochs=150" in gpu.train and gpu.eval["max_windows"] == 1000
    hp = load_sweep(REPO / "sweeps" / "hparams.yaml", ["trials=3", "space.model.alpha.high=0.2", "data.root=/x"])
    assert hp.trials == 3 and hp.space["model.alpha"]["high"] == 0.2 and hp.train[-1] == "data.root=/x"
    assert hp.constraints and hp.pruner["name"] == "median"
    # tuning reads the validation split only: the objective, its constraint and the pruner
    assert hp.metric.startswith("val/") and all(c["metric"].startswith("val/") for c in hp.constraints)
    assert hp.pruner["monitor"] == "val/fid_ave" and "test" not in hp.eval["splits"]


@pytest.mark.parametrize("edit, needle", [
    ({"grid": None, "space": None}, "exactly one of grid"),
    ({"bogus": 1}, "unknown key 'bogus'"),
    ({"trials": 5}, "trials=5 but the grid has 2 points"),
    ({"objective": {"metric": "fid"}}, "objective.metric"),
    ({"grid": None, "space": {"model.alpha": {"type": "float", "low": 0.1, "high": 0.01}}, "trials": 2},
     "space.model.alpha: low=0.1 must be below high=0.01"),
    ({"grid": None, "space": {"model.alpha": {"type": "gauss"}}, "trials": 2}, "space.model.alpha.type"),
    ({"protocol": "tpu"}, "protocol='tpu' is not one of"),
    ({"pruner": {"name": "hyperband"}}, "pruner.name"),
    ({"pruner": {"name": "median"}}, "pruner.monitor must name a quick-validation metric"),
    ({"pruner": {"name": "median", "monitor": "test/fid_ave"}}, "pruner.monitor"),
    ({"pruner": {"name": "median", "monitor": "val/fid_ave"}, "objective": {"metric": "test/nc_ave",
      "direction": "maximize"}}, "compares val/fid_ave in the objective's direction"),
])
def test_bad_sweep_files_name_the_key(tmp_path, edit, needle):
    spec = {"name": "x", "base": [], "grid": {"seed": [0, 1]}, "objective": {"metric": "test/fid_ave"}}
    spec.update(edit)
    spec = {k: v for k, v in spec.items() if v is not None}
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(spec))
    with pytest.raises(SweepError, match=None) as e:
        load_sweep(p)
    assert needle in str(e.value) and str(p) in str(e.value)


def test_cli_errors_are_one_line(tmp_path, tiny_synth, tiny_erd):
    bad = write_sweep(tmp_path, tiny_synth, tiny_erd, grid={"ablation": ["nope"]})
    p = subprocess.run([sys.executable, "-m", "sgm.cli.sweep", str(bad)], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "do not compose" in p.stderr
    assert not (tmp_path / "sweep" / "study.db").exists()  # nothing created before the check
    p = subprocess.run([sys.executable, "-m", "sgm.cli.sweep", str(bad), "report=true"], capture_output=True,
                       text=True, cwd=tmp_path)
    assert p.returncode == 2 and "no study database" in p.stderr


# ---- trials --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory, tiny_synth, tiny_erd):
    """The tiny grid sweep (m and mdpc, one seed), run once: (sweep, study)."""
    sweep = load_sweep(write_sweep(tmp_path_factory.mktemp("grid"), tiny_synth, tiny_erd))
    return sweep, run_sweep(sweep)


def test_grid_sweep_runs_reports_and_logs_to_wandb(tmp_path, grid_sweep):
    sweep, study = grid_sweep
    assert states(study) == [TS.COMPLETE, TS.COMPLETE]
    trials = study.get_trials()
    assert sorted(t.params["ablation"] for t in trials) == ["m", "mdpc"]
    for t in trials:
        m = t.user_attrs["metrics"]
        assert t.value == m["test/fid_ave"] and 0 <= m["test/nc_ave"] <= 1 and m["test/gt_nc_ave"] == 1.0
        assert t.user_attrs["batches"] == 3 and Path(t.user_attrs["run_dir"], "eval", "results.json").is_file()
    # re-running a finished grid does nothing
    again = run_sweep(sweep)
    assert len(again.get_trials()) == 2

    rep = build_report(sweep, study)
    md = (sweep.dir / "report" / "table.md").read_text()
    assert "| M | x |" in md and "| M+D+P+C (full) | x | x | x | x |" in md and "GT (real test motions)" in md
    assert "| M | 1 | 3 (3..3) | 0 of 1 | - |" in md  # training length: the batch cap ended it
    csv_rows = (sweep.dir / "report" / "table_test.csv").read_text().splitlines()
    assert csv_rows[0].startswith("ablation,fid_short_mean") and len(csv_rows) == 3
    assert any(p.endswith("history.png") for p in rep["plots"])
    rep = build_report(sweep, study, out=tmp_path / "docs" / "table.md")  # a committed copy with its plots
    assert (tmp_path / "docs" / "table" / "history.png").is_file()
    assert "![history](table/history.png)" in (tmp_path / "docs" / "table.md").read_text()
    # its static HTML page: the table, the plots, and one run per row sampled on the same conditions
    from sgm.eval.html import sweep_page
    from sgm.sweep.report import collect, sample_runs

    page = sweep_page(sweep, rep, sample_runs(rep, collect(study), "test"), samples=1)
    h = page.read_text()
    assert "<td>M+D+P+C (full)</td>" in h and 'src="assets/history.png"' in h
    assert re.findall(r"<th>(M|M\+D\+P\+C \(full\)) \(trial \d\)</th>", h) == ["M", "M+D+P+C (full)"]
    assert len(list((page.parent / "assets").glob("sample_0_*.gif"))) == 3  # two rows and GT

    # each trial is one offline wandb run in the sweep's group, with losses, metrics and media
    runs = [read_run(p) for p in find_runs(sweep.dir)]
    assert len(runs) == 2 and {r.group for r in runs} == {"tiny"}
    for r in runs:
        keys = r.keys
        assert {"train/gen/total", "train/critic/traj/gp", "train/critic/pose/wdist", "val/stat_gap",
                "eval/test/fid_ave", "eval/test/nc_ave"} <= keys
        assert r.media() == {"val/samples": "images/separated", "val/samples_gif": "video-file",
                             "eval/results": "table-file", "eval/quality": "table-file", "eval/plots": "image-file"}
        assert r.job_type == "sweep-trial" and {a["type"] for a in r.artifacts} >= {"model", "evaluation"}
        assert r.config["ablation"]["name"] in ("m", "mdpc") and r.config["group"] == "tiny"
        fid = [v for _, v in r.series("eval/test/fid_ave")]
        trial = next(t for t in trials if t.user_attrs["run_dir"] in str(r.path))
        assert fid == [pytest.approx(trial.value)]
    mdpc = next(r for r in runs if r.config["ablation"]["name"] == "mdpc")
    assert "train/critic/context/wdist" in mdpc.keys and "train/gen/berhu" in mdpc.keys


def test_optuna_dashboard_shows_the_sweep_study(grid_sweep, tmp_path):
    """``optuna-dashboard sqlite:///<dir>/study.db`` (the dashboard extra) serves the sweep's study;
    headless Chromium shows its trials, their objective values and the best trial."""
    import os
    import socket
    import urllib.request

    from browser import chrome, console_errors

    if __import__("importlib").util.find_spec("optuna_dashboard") is None:
        msg = "the dashboard test needs optuna-dashboard (pip install -e '.[dashboard]'; the dev extra has it)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    sweep, study = grid_sweep
    trials = sorted(study.get_trials(states=(TS.COMPLETE,)), key=lambda t: t.number)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    exe = Path(sys.executable).parent / "optuna-dashboard"
    log = open(tmp_path / "dashboard.log", "w")
    server = subprocess.Popen([str(exe), sweep.storage, "--host", "127.0.0.1", "--port", str(port)], stdout=log,
                              stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 90  # generous: the machine may be shared
        while True:
            try:
                studies = json.loads(urllib.request.urlopen(f"{base}/api/studies", timeout=5).read())
                break
            except OSError:
                assert server.poll() is None and time.time() < deadline, (tmp_path / "dashboard.log").read_text()
                time.sleep(0.2)
        (summary,) = studies["study_summaries"]
        assert summary["study_name"] == sweep.name and summary["directions"] == ["minimize"]
        sid = summary["study_id"]
        with chrome() as driver:
            def wait_for(needle):
                deadline = time.time() + 90
                while time.time() < deadline:
                    text = driver.find_element("tag name", "body").text
                    if needle in text:
                        return text
                    time.sleep(0.25)
                raise AssertionError(f"{needle!r} not on {driver.current_url}: {text[:2000]}")

            driver.get(f"{base}/dashboard/")  # one page load; then the dashboard's own links
            assert f"1. {sweep.name}" in wait_for(sweep.name)
            driver.find_element("css selector", f'a[href$="/dashboard/studies/{sid}"]').click()
            best = min(trials, key=lambda t: t.value)
            text = wait_for("Best Trial")
            assert f"Best Trial (number={best.number})" in text and f"ablation: {best.params['ablation']}" in text
            driver.find_element("css selector", f'a[href$="/dashboard/studies/{sid}/trials"]').click()
            text = wait_for(f"{len(trials)} Trials")
            for t in trials:  # one row per trial, and the first trial's details: objective, parameter
                assert f"Trial {t.number}" in text
            assert text.count("Complete") >= len(trials) and repr(trials[0].value) in text, text[:2000]
            assert f"ablation {trials[0].params['ablation']}" in text
            assert console_errors(driver) == []
    finally:
        server.terminate()
        server.wait(timeout=30)
        log.close()


def test_failed_trials_are_recorded_and_the_sweep_goes_on(tmp_path, tiny_synth, tiny_erd):
    # the first point composes (checked up front); the second fails in train's validation
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="fails", grid={"model.alpha": [0.06, -1.0]})
    sweep = load_sweep(path)
    study = run_sweep(sweep)
    got = {t.params["model.alpha"]: t for t in study.get_trials()}
    assert got[0.06].state == TS.COMPLETE and got[-1.0].state == TS.FAIL
    assert "model.alpha must be > 0" in got[-1.0].user_attrs["fail_reason"]
    # retry queues the failed point again (and it fails again, with its reason)
    from sgm.sweep.driver import open_study, requeue_failed

    assert requeue_failed(open_study(sweep), sweep) == 1
    study = run_sweep(sweep)
    assert [t.state for t in study.get_trials()].count(TS.FAIL) == 2

    # a trial over its time budget fails with that reason
    slow = load_sweep(write_sweep(tmp_path, tiny_synth, tiny_erd, name="slow", grid={"seed": [0]},
                                  trial_budget_s=0.01, dir=str(tmp_path / "slow")))
    t = run_sweep(slow).get_trials()[0]
    assert t.state == TS.FAIL and "trial budget" in t.user_attrs["fail_reason"]


@pytest.mark.parametrize("sampler_cls", [optuna.samplers.RandomSampler, optuna.samplers.TPESampler])
def test_seeded_workers_do_not_repeat_each_others_draws(sampler_cls):
    from sgm.sweep.driver import seed_for_trial

    def draw(number):
        sampler = sampler_cls(seed=0)  # a fresh worker, same seed
        study = optuna.create_study(sampler=sampler)
        trial = study.ask()
        seed_for_trial(sampler, 0, number)
        return trial.suggest_float("x", 0.0, 1.0)

    assert draw(0) == draw(0)  # reproducible per trial number
    assert len({draw(n) for n in range(5)}) == 5  # two workers' trials 0 and 1 differ


class _FakeTrial:
    def __init__(self, prune):
        self.prune, self.reports = prune, []

    def report(self, value, step):
        self.reports.append((step, value))

    def should_prune(self):
        return self.prune


class _FakeTrainer:
    def __init__(self, metrics):
        import torch

        self.callback_metrics = {k: torch.tensor(v) for k, v in metrics.items()}
        self.sanity_checking, self.should_stop = False, False


class _FakeModule:
    batches_seen = 40


@pytest.mark.parametrize("prune", [False, True])
def test_pruning_callback_reports_and_stops(prune):
    trial = _FakeTrial(prune)
    cb = TrialCallback(trial, None, time.time(), "val/fid_ave")
    trainer = _FakeTrainer({"val/stat_gap": 9.0, "val/fid_ave": 3.5})
    cb.on_validation_end(trainer, _FakeModule())
    assert trial.reports == [(40, 3.5)], "the monitor's value, not another metric's"
    assert trainer.should_stop is prune and cb.pruned_at == (40 if prune else None)
    budget = TrialCallback(trial, 0.0, time.time() - 1)
    trainer = _FakeTrainer({})
    budget.on_train_batch_end(trainer, _FakeModule(), None, None, 0)
    assert trainer.should_stop and budget.over_budget


def test_search_space_sweep_samples_within_bounds(tmp_path, tiny_synth, tiny_erd):
    space = {"model.alpha": {"type": "float", "low": 0.03, "high": 0.09, "log": True},
             "model.context.crop_size": {"type": "categorical", "choices": [4, 8]}}
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="space", base_extra=["ablation=mdpc"], grid=None,
                       space=space, trials=2,
                       sampler={"name": "random", "seed": 3},
                       # as sweeps/hparams.yaml: chosen, constrained and pruned on the validation split only
                       objective={"metric": "val/fid_ave", "direction": "minimize",
                                  "constraints": [{"metric": "val/nc_ave", "min": 0.5}]},
                       pruner={"name": "median", "n_startup_trials": 5, "monitor": "val/fid_ave"},
                       eval={"splits": ["val"], "max_windows": 6, "num_samples": 2, "reference_windows": 48,
                             "controls.rows": [], "erd.path": str(tiny_erd), "erd.lengths": [16, 32]})
    study = run_sweep(load_sweep(path))
    done = study.get_trials(states=(TS.COMPLETE,))
    assert len(done) == 2
    for t in done:
        assert 0.03 <= t.params["model.alpha"] <= 0.09 and t.params["model.context.crop_size"] in (4, 8)
        assert len(t.user_attrs["constraint"]) == 1
        assert t.constraints == {"0": t.user_attrs["constraint"][0]}, "what TPE and best_trial read"
        assert t.value == t.user_attrs["metrics"]["val/fid_ave"] and not any(k.startswith("test/")
                                                                            for k in t.user_attrs["metrics"])
    md = build_report(load_sweep(path), study)["markdown"]
    assert "## Trials" in md and "model.alpha" in md


# ---- several workers, Ctrl-C ---------------------------------------------------------------------


@pytest.mark.slow
def test_two_workers_share_one_sqlite_study(tmp_path, tiny_synth, tiny_erd):
    # four points for two workers: each must take some, and none may run twice
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="shared", grid={"ablation": ["csgn", "md"], "seed": [0, 1]})
    procs = [subprocess.Popen(_sweep_cmd(path), cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    study = optuna.load_study(study_name="shared", storage=f"sqlite:///{tmp_path / 'sweep' / 'study.db'}")
    done = study.get_trials(states=(TS.COMPLETE,))
    points = sorted((t.params["ablation"], t.params["seed"]) for t in done)
    assert points == sorted((a, s) for a in ("csgn", "md") for s in (0, 1))  # each point exactly once
    assert len({t.user_attrs["worker"] for t in done}) == 2  # both workers took trials
    assert all(t.user_attrs.get("fail_reason", "").startswith("grid exhausted")
               for t in study.get_trials(states=(TS.FAIL,)))


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_leaves_the_study_consistent_and_rerun_resumes(tmp_path, tiny_synth, tiny_erd, sig):
    import signal

    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="interrupt",
                       base=[f"data.root={tiny_synth}", *[s for s in SMALL if not s.startswith("logger=")],
                             "logger=none", "max_batches=2000", "trainer.max_epochs=100",
                             "trainer.limit_val_batches=0", "sample_sheet=false", "checkpoint_every=2"],
                       grid={"seed": [0]})
    p = subprocess.Popen(_sweep_cmd(path), cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    db = tmp_path / "sweep" / "study.db"
    deadline = time.time() + 300
    while time.time() < deadline:  # wait until the trial has trained 4 batches (not a fixed sleep:
        # on a loaded machine 8 s held a single batch)
        if list((tmp_path / "sweep" / "trials").glob("t000*/checkpoints/batch_000004.ckpt")):
            break
        time.sleep(0.5)
    p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    study = optuna.load_study(study_name="interrupt", storage=f"sqlite:///{db}")
    assert states(study) == [TS.FAIL, TS.WAITING]
    stopped, queued = study.get_trials()
    assert stopped.user_attrs["fail_reason"] == "interrupted (SIGINT/SIGTERM)"
    last = Path(stopped.user_attrs["run_dir"]) / "checkpoints" / "last.ckpt"
    saved = torch.load(last, map_location="cpu", weights_only=True)["sgm_state"]["batches_seen"]
    assert saved > 2 and queued.user_attrs["resume_from"] == stopped.user_attrs["run_dir"]
    if sig == "SIGTERM":  # the re-run below does not depend on which signal stopped the worker
        return
    # the re-run picks the queued point up and goes on from the stopped trial's last.ckpt (its
    # max_batches shortened below the batches already trained, so nothing more is trained)
    p = subprocess.run(_sweep_cmd(path, "base=[data.root=" + str(tiny_synth) + "," + ",".join(
        s for s in SMALL if not s.startswith("logger=")) + ",logger=none,max_batches=2,trainer.limit_val_batches=0"
        + ",sample_sheet=false]"), cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    study = optuna.load_study(study_name="interrupt", storage=f"sqlite:///{db}")
    assert states(study) == [TS.FAIL, TS.COMPLETE]
    done = study.get_trials()[1]
    assert done.user_attrs["run_dir"] == stopped.user_attrs["run_dir"] and done.user_attrs["retry_of"] == 0
    assert done.user_attrs["batches"] >= saved, "a fresh start would have trained 2 batches"


def test_a_flag_toggled_by_a_base_override_names_the_trial_and_the_report_row():
    """A grid over ``ablation: [md]`` with ``ablation.context=true`` in the base trains M+D+C: the
    trial is labelled by the row it trained (its ``ablation.name``) and reported as M+D+C."""
    from optuna.distributions import CategoricalDistribution

    from sgm.sweep.driver import trial_label
    from sgm.sweep.report import collect, group_rows, markdown

    assert trial_label(3, {"ablation": "md", "seed": 1}, row="mdc") == "t003-mdc-seed1"
    assert trial_label(3, {"seed": 1}, row="mdc") == "t003-seed1"  # no ablation swept: nothing to rename
    study = optuna.create_study()
    for seed in (0, 1):
        study.add_trial(optuna.trial.create_trial(
            params={"ablation": "md", "seed": seed}, value=1.0 + seed,
            distributions={"ablation": CategoricalDistribution(["md"]), "seed": CategoricalDistribution([0, 1])},
            user_attrs={"ablation": "mdc", "metrics": {"test/fid_ave": 1.0 + seed, "test/nc_ave": 0.9}}))
    records = collect(study)
    assert {r["params"]["ablation"] for r in records} == {"mdc"}
    md = markdown(group_rows(records, ["ablation"], "test"))
    assert "| M+D+C | x | x |  | x |" in md and "| M+D |" not in md


def test_a_finished_grid_grows_by_new_seeds_only(tmp_path, tiny_synth, tiny_erd):
    """Adding a seed to a finished grid queues only the new points; the finished trials stay;
    dropping a point, or changing a list-of-choices key, is refused in one line."""
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="grow", grid={"ablation": ["m"], "seed": [0]},
                       eval={"splits": ["test"], "max_windows": 4, "num_samples": 2, "reference_windows": 48,
                             "erd.path": str(tiny_erd), "erd.lengths": [16, 32], "controls.rows": []})
    study = run_sweep(load_sweep(path))
    assert states(study) == [TS.COMPLETE]
    first = study.get_trials()[0]
    # the sweep file is edited, as a user would
    spec = yaml.safe_load(path.read_text())
    spec["grid"]["seed"] = [0, 1]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    study = run_sweep(load_sweep(path))
    done = study.get_trials()
    assert [t.state for t in done] == [TS.COMPLETE, TS.COMPLETE]
    assert done[0].number == first.number and done[0].datetime_complete == first.datetime_complete
    assert sorted(t.params["seed"] for t in done) == [0, 1]
    spec["grid"]["seed"] = [1]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(SweepError, match=r"grid.seed dropped \['0'\]"):
        run_sweep(load_sweep(path))
    spec["grid"] = {"ablation": ["m", "mdpc"], "seed": [0, 1]}
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(SweepError, match="grid.ablation changed.*only integer keys"):
        run_sweep(load_sweep(path))


def _search_study(n: int = 24) -> optuna.Study:
    """A finished search over alpha (which decides the objective) and a crop size (which does not):
    val metrics only, as sweeps/hparams.yaml records them."""
    import numpy as np
    from optuna.distributions import CategoricalDistribution, FloatDistribution

    rng = np.random.default_rng(0)
    study = optuna.create_study(direction="minimize")
    dists = {"model.alpha": FloatDistribution(0.02, 0.12, log=True),
             "model.context.crop_size": CategoricalDistribution([8, 16, 32])}
    for _ in range(n):
        alpha, crop = float(rng.uniform(0.02, 0.12)), int(rng.choice([8, 16, 32]))
        fid = 5.0 + 400.0 * (alpha - 0.05) ** 2 + float(rng.normal(0, 0.01))
        study.add_trial(optuna.trial.create_trial(
            params={"model.alpha": alpha, "model.context.crop_size": crop}, distributions=dists, value=fid,
            user_attrs={"metrics": {"val/fid_ave": fid, "val/nc_ave": 0.9, "val/exact_collision": 0.4},
                        "constraint": [-0.1]}))
    return study


@pytest.mark.parametrize("sklearn", [True, False])
def test_search_report_ranks_importances_and_shows_the_objectives_split(tmp_path, monkeypatch, sklearn):
    """The trials table of a val-tuned search shows val columns (not test ones it never measured)
    and the importances name the parameter that decides the objective first: fANOVA when
    scikit-learn is installed, PED-ANOVA (named as such) when it is not."""
    if not sklearn:
        monkeypatch.setitem(sys.modules, "sklearn", None)  # import sklearn -> ImportError
    space = {"model.alpha": {"type": "float", "low": 0.02, "high": 0.12, "log": True},
             "model.context.crop_size": {"type": "categorical", "choices": [8, 16, 32]}}
    path = write_sweep(tmp_path, tmp_path / "data", tmp_path / "erd.pt", name="space", grid=None, space=space,
                       trials=24, objective={"metric": "val/fid_ave", "direction": "minimize",
                                             "constraints": [{"metric": "val/nc_ave", "min": 0.8}]},
                       eval={"splits": ["val"], "max_windows": 6, "num_samples": 2})
    md = build_report(load_sweep(path), _search_study())["markdown"]
    header = next(line for line in md.splitlines() if line.startswith("| trial |"))
    assert "val/nc_ave" in header and "val/exact_collision" in header and "test/" not in header
    section = md.split("## Parameter importances", 1)[1]
    assert section.startswith(" (fANOVA" if sklearn else " (PED-ANOVA")
    rows = [line for line in section.splitlines() if line.startswith("| model.")]
    assert rows[0].startswith("| model.alpha |") and len(rows) == 2
    assert float(rows[0].split("|")[2]) > 2 * float(rows[1].split("|")[2])
    plots = build_report(load_sweep(path), _search_study())["plots"]
    assert any(p.endswith("importances.png") for p in plots)


def test_a_protocol_other_than_the_files_runs_as_its_own_study_and_may_replace_grid_rows(tmp_path, tiny_synth, tiny_erd):
    from sgm.sweep.driver import open_study, train_config

    own = load_sweep(REPO / "sweeps" / "ablation_table1.yaml")
    long = load_sweep(REPO / "sweeps" / "ablation_table1.yaml", ["protocol=cpu_long"])
    assert (own.name, own.report["out"]) == ("ablation_table1", "docs/results/synth_table1.md")
    assert long.name == "ablation_table1-cpu_long" and long.dir == Path("runs/sweeps/ablation_table1-cpu_long")
    assert long.report["out"] == "docs/results/synth_table1_cpu_long.md" and long.report["claims"] == own.report["claims"]
    assert long.grid == {"ablation": ["csgn", "m", "md", "mdpc"], "seed": [0, 1, 2]} and long.trials == 12
    cfg = train_config(long, {"ablation": "md", "seed": 1}, tmp_path / "r", "r")
    assert cfg.max_batches == 1500 and cfg.trainer.val_check_interval == 100
    es = cfg.callbacks.early_stopping
    assert (es.monitor, es.patience, es.min_delta) == ("val/fid_ave", 3, 0.5)
    assert load_sweep(REPO / "sweeps" / "ablation_table1.yaml", ["protocol=cpu"]).name == "ablation_table1"
    assert load_sweep(REPO / "sweeps" / "ablation_table1.yaml",
                      ["protocol=cpu_long", "report.out=x.md"]).report["out"] == "x.md"
    # a study forced onto another protocol's name is refused, in one line, before any trial
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, protocol="a",
                       protocols={"a": {"train": ["max_batches=2"]}, "b": {"train": ["max_batches=3"]},
                                  "c": {"grid": {"ablation": ["m"]}}})
    open_study(load_sweep(path))
    c = load_sweep(path, ["protocol=c"])
    assert c.name == "tiny-c" and c.grid["ablation"] == ["m"] and c.trials == 1
    with pytest.raises(SweepError, match="was run with protocol=a, this command asks for protocol=b"):
        open_study(load_sweep(path, ["protocol=b", "name=tiny"]))
    bad = write_sweep(tmp_path, tiny_synth, tiny_erd, name="bad", protocol="a",
                      protocols={"a": {"grid": {"crop": [1]}}})
    with pytest.raises(SweepError, match="protocols.a.grid.crop is not a key of grid"):
        load_sweep(bad)


def test_the_constrained_tpe_sampler_uses_no_deprecated_argument():
    import warnings

    from sgm.sweep.driver import make_sampler

    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)  # Optuna 5 deprecates TPESampler(constraints_func=...)
        make_sampler(load_sweep(REPO / "sweeps" / "hparams.yaml"))
