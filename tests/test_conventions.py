"""Conventions of the command line: ``python -m sgm <command>`` dispatches to the five console scripts."""

import subprocess
import sys

import pytest


def run_sgm(*args, cwd):
    return subprocess.run([sys.executable, "-m", "sgm", *args], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args, rc, needle", [
    ([], 2, "usage: python -m sgm {data,train,eval,sweep,report}"),
    (["nope"], 2, "sgm: error: unknown command 'nope'; choose one of data, train, eval, sweep, report"),
    (["eval", "task=nope"], 2, "sgm-eval: error: task='nope' is not one of eval, train_erd"),
    (["data", "source=nope"], 2, "sgm-data: error: source='nope'"),
    (["train", "ablation=nope"], 2, "sgm-train: error: ablation='nope' is not a known ablation option"),
    (["sweep"], 2, "sgm-sweep sweeps/<name>.yaml"),
    (["report", "/no/such.yaml"], 2, "sgm-report: error: sweep file /no/such.yaml does not exist"),
])
def test_python_m_sgm_dispatches_to_each_command(tmp_path, args, rc, needle):
    p = run_sgm(*args, cwd=tmp_path)
    assert p.returncode == rc, p.stderr
    assert needle in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_python_m_sgm_help(tmp_path):
    p = run_sgm("--help", cwd=tmp_path)
    assert p.returncode == 0 and "python -m sgm {data,train,eval,sweep,report}" in p.stdout
