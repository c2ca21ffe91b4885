"""wandb: a resumed run continues the same wandb run, runs carry job_type, group and tags; the
final checkpoint and the evaluation reach wandb as artifacts, sgm-eval logs its own run in the
training run's group; ``wandb leet`` shows a run in a real terminal (tmux); runs are read back
through wandb's own reader, and our checker refuses the damaged files that reader skips over."""

import json
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sgm.training.train import train
from sgm.wandb_offline import BLOCK, HEADER, find_runs, read_run
from helpers import compose_cfg

WANDB = Path(sys.executable).parent / "wandb"  # the venv's wandb command


def test_resumed_training_continues_the_same_wandb_run(tiny_synth, tmp_path):
    common = ["ablation=m", "logger=wandb", "trainer.limit_train_batches=1", "trainer.limit_val_batches=0",
              "sample_sheet=false", "quick_eval.windows=0", "checkpoint_every=null", "logger.tags=[probe]"]
    first = train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=1"))
    assert first["batches_seen"] == 1
    again = train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=2", "ckpt_path=last"))
    assert again["batches_seen"] == 2
    runs = [read_run(p) for p in find_runs(tmp_path / "run")]
    assert len(runs) == 2  # one offline file per process, both of the one run
    assert runs[0].id and runs[0].id == runs[1].id
    for r in runs:
        assert r.job_type == "train" and r.group == f"m-{runs[0].id}"  # the run's own group, kept on resume
        assert set(r.tags) == {"m", tiny_synth.name, "probe"}
    # a fresh run (no checkpoint to resume) is a new wandb run
    fresh = train(compose_cfg(tiny_synth, tmp_path / "other", *common, "trainer.max_epochs=1"))
    assert fresh["batches_seen"] == 1
    (other,) = [read_run(p) for p in find_runs(tmp_path / "other" / "run")]
    assert other.id != runs[0].id


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """An offline run with one record longer than a block (FIRST / MIDDLE / LAST pieces)."""
    import wandb

    tmp = tmp_path_factory.mktemp("wb")
    run = wandb.init(project="sgm-test", dir=str(tmp), mode="offline", job_type="probe", tags=["a", "b"])
    run.log({"long": "x" * (3 * BLOCK)})
    for i in range(50):
        run.log({"loss": float(i)})
    run.finish()
    # on a loaded machine wandb's service process was seen (once, in CI beside a training) to
    # write the run's last piece after finish() returned: wait for a whole file, at most a minute
    deadline = time.monotonic() + 60
    while True:
        try:
            (path,) = find_runs(tmp)
            read_run(path)
            return path
        except ValueError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def _records(data: bytes):
    """(offset, type, length) of every record after the file header."""
    pos, out = 7, []
    while pos + HEADER <= len(data):
        left = BLOCK - pos % BLOCK
        if left < HEADER:
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + HEADER])
        if kind == 0 and length == 0:
            pos += left
            continue
        out.append((pos, kind, length))
        pos += HEADER + length
    return out


def test_reader_reassembles_records_split_over_blocks(run_file):
    r = read_run(run_file)
    assert [row["long"] for row in r.history if "long" in row] == ["x" * (3 * BLOCK)]
    assert r.series("loss")[-1][1] == 49.0 and r.job_type == "probe" and r.tags == ["a", "b"]
    kinds = {k for _, k, _ in _records(run_file.read_bytes())}
    assert {1, 2, 3, 4} <= kinds


@pytest.mark.parametrize("which", ["full", "middle"])
def test_reader_rejects_a_record_with_a_flipped_byte(run_file, tmp_path, which):
    data = bytearray(run_file.read_bytes())
    pos, _, length = next(r for r in _records(bytes(data)) if r[1] == (1 if which == "full" else 3) and r[2] > 8)
    data[pos + HEADER + length // 2] ^= 0x01
    bad = tmp_path / "run-bad.wandb"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=f"record at byte {pos} fails its CRC check"):
        read_run(bad)
    # why our checker stays: wandb's own reader skips the record and exits 0 (a silently short history)
    p = subprocess.run([sys.executable, "-m", "wandb", "leet", "inspect", "--json", str(bad)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and "skipped corrupt data" in p.stderr


def test_reader_rejects_a_truncated_file(run_file, tmp_path):
    data = run_file.read_bytes()
    pos, _, length = _records(data)[-1]
    cut = tmp_path / "run-cut.wandb"
    cut.write_bytes(data[:pos + HEADER + length - 3])
    with pytest.raises(ValueError, match="truncated|CRC"):
        read_run(cut)


# ---- one training run and its evaluation, as a user gets them ------------------------------------

@pytest.fixture(scope="module")
def evaluated_run(tiny_synth, tiny_erd, tmp_path_factory):
    """``ablation=md ablation.context=true`` trained for 2 batches with a validation (quick
    evaluation with Motion FID), the final sample sheet, Lightning's LearningRateMonitor from the
    callbacks group; then ``sgm-eval`` (in this process) on its final checkpoint."""
    from hydra.core.global_hydra import GlobalHydra

    from sgm.cli.eval import main

    tmp = tmp_path_factory.mktemp("wandb_run")
    res = train(compose_cfg(tiny_synth, tmp, "ablation=md", "ablation.context=true", "logger=wandb", "max_batches=2",
                            "trainer.val_check_interval=2", "trainer.limit_val_batches=1", "checkpoint_every=null",
                            f"quick_eval.bundle_path={tiny_erd}", "quick_eval.windows=8",
                            "quick_eval.reference_windows=48", "callbacks=lr_monitor", "trainer.log_every_n_steps=1"))
    run_dir = Path(res["run_dir"])
    mp = pytest.MonkeyPatch()
    mp.setattr(sys, "argv", ["sgm-eval", f"ckpt={res['checkpoint']}", f"data.root={tiny_synth}", f"erd.path={tiny_erd}",
                             "erd.lengths=[16,32]", "splits=[test]", "num_samples=2", "max_windows=6",
                             "reference_windows=48", "progress=false", "collision.stride=4"])
    GlobalHydra.instance().clear()
    try:
        main()
    finally:
        mp.undo()
        GlobalHydra.instance().clear()
    (train_file,) = find_runs(run_dir / "wandb")
    (eval_file,) = find_runs(run_dir / "eval" / "wandb")
    return {"run_dir": run_dir, "result": res, "train": read_run(train_file), "eval": read_run(eval_file)}


def test_a_flag_toggled_by_hand_names_the_run(evaluated_run):
    """``ablation=md ablation.context=true`` is M+D+C: named mdc in wandb, its tag and the checkpoint."""
    from sgm.safe_load import load

    tr = evaluated_run["train"]
    assert tr.name == "mdc" and "mdc" in tr.tags and "md" not in tr.tags
    assert tr.config["ablation"] == {"name": "mdc", "separate": True, "depth": True, "projection": False,
                                     "context": True, "motion_critic": False}
    assert evaluated_run["result"]["ablation"] == "mdc"
    assert load(evaluated_run["result"]["checkpoint"], mmap=True)["hyper_parameters"]["ablation"]["name"] == "mdc"


def test_training_run_logs_the_final_checkpoint_and_samples(evaluated_run):
    tr, run_dir = evaluated_run["train"], evaluated_run["run_dir"]
    model = tr.artifact("model")
    assert model is not None and sorted(model["files"]) == ["final.ckpt", "result.json"]
    assert set(model["aliases"]) >= {"latest", "final"} and model["metadata"]["batches_seen"] == 2
    # the checkpoint is referenced in place (wandb sync uploads it from there), not copied
    assert model["local_paths"]["final.ckpt"] == str(run_dir / "checkpoints" / "final.ckpt")
    assert tr.media()["samples/final"] == "image-file"
    # the callbacks group's LearningRateMonitor logged the optimisers' learning rates
    assert {k for k in tr.keys if k.startswith("lr-Adam")}, sorted(tr.keys)
    assert "val/fid_ave" in tr.keys and tr.job_type == "train"


def test_sgm_eval_logs_its_run_in_the_training_run_group(evaluated_run):
    tr, ev, run_dir = evaluated_run["train"], evaluated_run["eval"], evaluated_run["run_dir"]
    assert ev.job_type == "eval" and ev.group == tr.group == f"mdc-{tr.id}" and ev.project == tr.project == "sgm"
    assert ev.config["train_run_id"] == tr.id and "eval" in ev.tags and "mdc" in ev.tags
    assert ev.media() == {"eval/results": "table-file", "eval/quality": "table-file", "eval/plots": "image-file"}
    results = json.loads((run_dir / "eval" / "results.json").read_text())
    assert ev.summary["eval/test/fid_ave"] == pytest.approx(results["splits"]["test"]["generated"]["motion_fid"]["ave"])
    art = ev.artifact("evaluation")
    assert sorted(art["files"]) == ["results.json", "results.md"]
    # the tables as wandb wrote them: the paper's columns, and every row of what users see
    (table,) = (run_dir / "eval" / "wandb").glob("offline-run-*/files/media/table/eval/results_*.table.json")
    t = json.loads(table.read_text())
    assert t["columns"][:3] == ["split", "row", "fid_short"] and [r[1] for r in t["data"]] == ["mdc", "GT"]
    (quality,) = (run_dir / "eval" / "wandb").glob("offline-run-*/files/media/table/eval/quality_*.table.json")
    q = json.loads(quality.read_text())
    split = results["splits"]["test"]
    names = [split["generated"]["name"], *(c["name"] for c in split.get("controls", {}).values()), "GT",
             *(x["name"] for x in split["references"].values())]
    assert [r[1] for r in q["data"]] == names and len(names) >= 5  # model, controls, GT, scene-agnostic rows


def test_sgm_eval_wandb_can_be_turned_off(tmp_path):
    from sgm.eval.wandb_log import log_eval_run
    from helpers import eval_cfg

    assert log_eval_run(eval_cfg("wandb.enabled=false"), {"out": str(tmp_path)}) is None
    assert not list(tmp_path.iterdir())


def test_wandb_leet_shows_the_run_in_a_terminal(evaluated_run, tmp_path):
    """What a user does: ``wandb leet <run_dir>/wandb`` in a terminal (tmux), then ``/`` to filter
    the metrics; the screen shows the run and its metric charts by name."""
    tmux = shutil.which("tmux")
    if tmux is None:
        msg = "the wandb leet test needs tmux (apt-get install tmux; .ci/run does)"
        if __import__("os").environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    tr, run_dir = evaluated_run["train"], evaluated_run["run_dir"]
    sock, session = str(tmp_path / "tmux.sock"), "leet"
    t = [tmux, "-S", sock]

    def screen() -> str:
        return subprocess.run([*t, "capture-pane", "-p", "-t", session], capture_output=True, text=True).stdout

    def wait_for(*needles, timeout=30.0) -> str:
        end = time.time() + timeout
        while True:
            text = screen()
            if all(n in text for n in needles) or time.time() > end:
                return text
            time.sleep(0.5)

    # leet keeps its pane layout in $WANDB_CONFIG_DIR/wandb-leet.json: a fresh one, not the user's
    env = (f"WANDB_MODE=offline WANDB_CONFIG_DIR={tmp_path / 'leet-config'} TERM=xterm-256color "
           f"{WANDB} leet {run_dir / 'wandb'}")
    subprocess.run([*t, "new-session", "-d", "-s", session, "-x", "200", "-y", "50", env], check=True)
    try:
        numeric = sorted(k for k in tr.keys if not k.startswith("_") and "." not in k
                         and isinstance(next(v for v in (row.get(k) for row in tr.history) if v is not None),
                                        (int, float)))
        text = wait_for("Metrics [", f"ID: {tr.id}")
        assert "Run Overview" in text and f"ID: {tr.id}" in text and "Name: mdc" in text, text
        assert f"Metrics [1-9 of {len(numeric)}]" in text, text
        # the first page: the run's first metric names in order, each a chart title
        assert all(k in text for k in numeric[:3]), (numeric[:3], text)
        subprocess.run([*t, "send-keys", "-t", session, "/"], check=True)
        subprocess.run([*t, "send-keys", "-t", session, "-l", "fid_ave"], check=True)
        subprocess.run([*t, "send-keys", "-t", session, "Enter"], check=True)
        text = wait_for("val/gt_fid_ave")
        assert "val/fid_ave" in text and "val/gt_fid_ave" in text and "train/gen/total" not in text, text
    finally:
        subprocess.run([*t, "kill-server"], capture_output=True)
