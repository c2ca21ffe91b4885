"""The Makefile's jobs (`make run`, `make scene`) as make expands them: every sgm-* command line
composes and passes its CLI's config checks, so a typo in an override fails here, not an hour
into a user's run."""

import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from sgm.training.checks import compose_checked
from sgm.training.train import validate_config

REPO = Path(__file__).resolve().parents[1]
CONFIG_OF = {"sgm-data": "data", "sgm-train": "train", "sgm-eval": "eval"}


def sgm_commands(target: str, *variables: str) -> list[tuple[str, list[str]]]:
    """(command, overrides) of each sgm-* call of ``make -n <target> [VAR=value ...]``, in order."""
    out = subprocess.run(["make", "-n", "-C", str(REPO), target, *variables], capture_output=True, text=True,
                         check=True).stdout
    calls = []
    for line in out.splitlines():
        words = shlex.split(line.split("||")[-1])  # `test -f X || cmd ...`: the command
        if words and Path(words[0]).name in CONFIG_OF:
            calls.append((Path(words[0]).name, words[1:]))
    return calls


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
@pytest.mark.parametrize("target, data_variable", [("run", "DATA"), ("scene", "SCENE_DATA")])
def test_each_job_command_composes_and_passes_its_checks(target, data_variable, tiny_synth, tmp_path):
    """On the tiny benchmark in place of the job's (sgm-train checks that its data root exists)."""
    calls = sgm_commands(target, f"{data_variable}={tiny_synth}", f"RUN={tmp_path}/main", f"SCENE_RUN={tmp_path}/scene")
    assert [c for c, _ in calls] == ["sgm-data", "sgm-eval", "sgm-train", "sgm-eval"]
    for command, overrides in calls:
        cfg = compose_checked(CONFIG_OF[command], overrides)
        if command == "sgm-train":
            validate_config(cfg)
    train = compose_checked("train", calls[2][1])
    data_root = dict(o.split("=", 1) for o in calls[0][1])["out"]
    assert train.data.root == data_root == str(tiny_synth)  # it trains on the data the job builds
    ckpt = dict(o.split("=", 1) for o in calls[3][1])["ckpt"]
    assert ckpt == f"{train.run_dir}/checkpoints/final.ckpt"  # and evaluates what it trained


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_the_scene_job_trains_the_scene_recipe_to_its_schedule():
    """`make scene` trains experiment=cpu_budget_scene on `views` for as many batches as the
    recipe's clearance schedule needs (a time-bounded 15-minute run would stop before it starts),
    and evaluates with the sequence-level intervals that issue 20's targets are read with."""
    (_, data), _, (_, train_args), (_, eval_args) = sgm_commands("scene")
    assert compose_checked("eval", eval_args).bootstrap.replicates > 0
    assert "preset=views" in data
    cfg = compose_checked("train", train_args)
    points = cfg.model.weight_schedules.clearance
    assert cfg.max_batches is not None and cfg.max_batches > points[-1][0]
    assert cfg.model.scene_terms.clearance_weight > 0
