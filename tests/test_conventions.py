"""Conventions of the command line: ``python -m sgm <command>`` dispatches to the five console scripts."""

import subprocess
import sys

import pytest


def run_sgm(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "sgm", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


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


def test_multirun_over_a_config_group_gives_each_job_its_own_run_dir(tiny_synth, tmp_path):
    import json

    from helpers import SMALL

    sweep = tmp_path / "multi"
    p = run_sgm("train", "-m", "ablation=m,md", f"data.root={tiny_synth}", f"hydra.sweep.dir={sweep}",
                "max_batches=1", "trainer.limit_val_batches=0", "sample_sheet=false", "quick_eval.windows=0",
                "checkpoint_every=null", *SMALL, cwd=tmp_path, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    for job, ablation in ((0, "m"), (1, "md")):
        run = sweep / f"{job}_{ablation}"
        result = json.loads((run / "result.json").read_text())
        assert result["ablation"] == ablation and result["run_dir"] == str(run)
        assert (run / "checkpoints" / "final.ckpt").is_file()
    assert sorted(q.name for q in sweep.iterdir() if q.is_dir()) == ["0_m", "1_md"]
    # an unknown option inside the list is still one line
    bad = run_sgm("train", "-m", "ablation=md,nope", f"data.root={tiny_synth}", cwd=tmp_path)
    assert bad.returncode == 2 and "ablation='nope' is not a known ablation option" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
