"""Sweeps beyond one process: a killed worker's trial is failed by its missing heartbeat and its
grid point runs again; two workers share one study in a real PostgreSQL server."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest

from helpers import SMALL, _env, _sweep_cmd, states, write_sweep

TS = optuna.trial.TrialState


def _base(tiny_synth, *extra):
    return [f"data.root={tiny_synth}", *[s for s in SMALL if not s.startswith("logger=")], "logger=none",
            "trainer.limit_val_batches=0", "sample_sheet=false", *extra]


def _wait_for(pred, timeout, what):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def _running(storage, name):
    if storage.startswith("sqlite:///") and not Path(storage[len("sqlite:///"):]).is_file():
        return False
    from sqlalchemy.exc import SQLAlchemyError

    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except (KeyError, SQLAlchemyError):  # no study yet, or the worker is still creating the tables
        return False
    return TS.RUNNING in states(study)


@pytest.mark.slow
def test_a_killed_workers_trial_fails_and_its_grid_point_runs_again(tmp_path, tiny_synth, tiny_erd):
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="killed", grid={"seed": [0]},
                       base=_base(tiny_synth, "max_batches=5000", "trainer.max_epochs=100"),
                       heartbeat={"interval": 1, "grace_period": 4})
    storage = f"sqlite:///{tmp_path / 'sweep' / 'study.db'}"
    worker = subprocess.Popen(_sweep_cmd(path), cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: _running(storage, "killed"), 120, "the trial to start")
        time.sleep(5)  # longer than the grace period: a live worker's heartbeat keeps its trial alive
        other = subprocess.run(_sweep_cmd(path), cwd=tmp_path, env=_env(), capture_output=True, text=True,
                               timeout=120)
        assert other.returncode == 0, other.stderr[-2000:]
        assert states(optuna.load_study(study_name="killed", storage=storage)) == [TS.RUNNING]
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.communicate(timeout=60)
    assert worker.returncode == -signal.SIGKILL
    assert states(optuna.load_study(study_name="killed", storage=storage)) == [TS.RUNNING]  # nobody failed it
    time.sleep(5)  # past the grace period without a heartbeat
    short = "base=[" + ",".join(_base(tiny_synth, "max_batches=2")) + "]"
    p = subprocess.run(_sweep_cmd(path, short), cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    study = optuna.load_study(study_name="killed", storage=storage)
    assert states(study) == [TS.FAIL, TS.COMPLETE]
    old, new = study.get_trials()
    assert new.user_attrs["retry_of"] == old.number and new.params == {"seed": 0} == old.params
    assert "no heartbeat" in p.stderr


# ---- PostgreSQL --------------------------------------------------------------------------------

def _pg_bin(name):
    found = shutil.which(name) or next(iter(sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{name}"))), None)
    if found is None:
        pytest.fail(f"PostgreSQL's {name} is missing: install Debian's postgresql package (.ci/run does)")
    return str(found)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url():
    """A throwaway PostgreSQL cluster (initdb in a temporary folder, trust auth on 127.0.0.1),
    stopped and deleted afterwards. The server refuses to run as root: then it runs as the
    ``postgres`` system user that Debian's package creates."""
    import psycopg  # noqa: F401  (the dev extra's driver; the workers need it too)

    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    tmp = Path(tempfile.mkdtemp(prefix="sgm-pg-"))
    os.chmod(tmp, 0o755)
    if as_user:
        shutil.chown(tmp, "postgres", "postgres")
    data, port = tmp / "data", _free_port()
    run = dict(check=True, capture_output=True, text=True, timeout=120)
    subprocess.run([*as_user, _pg_bin("initdb"), "-D", str(data), "-U", "sgm", "--auth=trust", "-E", "UTF8"], **run)
    subprocess.run([*as_user, _pg_bin("pg_ctl"), "-D", str(data), "-l", str(tmp / "server.log"), "-w", "-o",
                    f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1", "start"], **run)
    try:
        subprocess.run([_pg_bin("createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "sgm", "sweeps"], **run)
        yield f"postgresql://sgm@127.0.0.1:{port}/sweeps"
    finally:
        subprocess.run([*as_user, _pg_bin("pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
                       capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow
def test_two_workers_share_one_postgresql_study(tmp_path, tiny_synth, tiny_erd, postgres_url):
    path = write_sweep(tmp_path, tiny_synth, tiny_erd, name="pg", grid={"ablation": ["m"], "seed": [0, 1]},
                       base=_base(tiny_synth, "max_batches=2"), storage=postgres_url)
    procs = [subprocess.Popen(_sweep_cmd(path), cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    study = optuna.load_study(study_name="pg", storage=postgres_url)
    import psycopg

    with psycopg.connect(postgres_url) as db:  # the trials live in the server's tables
        assert db.execute("SELECT count(*) FROM trials WHERE state = 'COMPLETE'").fetchone()[0] == 2
    done = study.get_trials(states=(TS.COMPLETE,))
    points = sorted((t.params["ablation"], t.params["seed"]) for t in done)
    assert points == [("m", 0), ("m", 1)]  # each point exactly once
    assert len({t.user_attrs["worker"] for t in done}) == 2  # both workers took trials
    assert not (tmp_path / "sweep" / "study.db").exists()  # nothing went to a local SQLite file
    report = subprocess.run([sys.executable, "-m", "sgm.cli.sweep", str(path), "report=true"], cwd=tmp_path,
                            env=_env(), capture_output=True, text=True, timeout=120)
    assert report.returncode == 0 and "2 completed trials" in report.stderr, report.stderr[-2000:]
