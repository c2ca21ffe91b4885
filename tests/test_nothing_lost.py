"""Nothing accepted silently, nothing lost (issue 21): kills that leave a resumable run, corrupted
files refused or rebuilt, ``overwrite`` that deletes only what the project wrote, one writer per
run_dir, write failures that keep the previous files, read-only data roots, the user's permissions.

``SAFETY`` is the catalogue of docs/bad_inputs.md's sections on these families (written by
``docs/bad_inputs_table.py``): every row names the test here that runs it. Bad *values* (NaN,
corrupted files given on the command line ...) are rows of ``CASES`` in tests/test_bad_inputs.py.
Kills are bounded (deadlines, timeouts) and signal only the process the test started, by its PID.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import random
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from sgm.atomic import MANIFEST, TMP_MARK, save_torch, share_if_identical, verify_torch_file
from sgm.errors import ConfigError
from sgm.metrics.erd import torch_threads
from sgm.safe_load import load as safe_load
from sgm.training.interrupt import TrainingInterrupted
from sgm.training.train import train
from helpers import SMALL, compose_cfg

REPO = Path(__file__).resolve().parents[1]
QUICK = ("max_batches=1", "trainer.limit_val_batches=0", "sample_sheet=false", "quick_eval.windows=0",
         "checkpoint_every=null")
#: The kill / resume runs: an epoch of the tiny benchmark (~115 batches of 4) is longer than MAX
#: batches, so every stop is mid-epoch.
RESUME = ("ablation=m", "trainer.limit_val_batches=0", "sample_sheet=false", "quick_eval.windows=0",
          "checkpoint_every=null", "model.optim.n_critic=1")
MAX = 8


@dataclass
class Row:
    family: str   # kills | corruption | overwrite | concurrency | resource limits
    case: str     # what happens to the run, in words
    outcome: str  # what the user gets
    test: str     # the test here (or in test_bad_inputs.py) that runs it


SAFETY = [
    Row("kills", "SIGTERM during training (a scheduler's stop)",
        "`last.ckpt` saved at the end of the batch; exit status 143 and one line `sgm-train: interrupted by SIGTERM "
        "at batch N: saved <run_dir>/checkpoints/last.ckpt; resume with: sgm-train ... run_dir=<run_dir> "
        "ckpt_path=last`; that command resumes it", "test_kill_loop_ends_resumable_with_the_uninterrupted_weights"),
    Row("kills", "SIGINT (Ctrl-C) during training",
        "as SIGTERM, exit status 130; a second Ctrl-C stops at once (the previous last.ckpt stays whole)",
        "test_a_stop_signal_waits_for_the_end_of_the_batch_and_exits_128_plus_it"),
    Row("kills", "a stop mid-epoch, then resume",
        "the checkpoint holds the training sampler's position; the resumed run trains the batches an "
        "uninterrupted one would: identical final weights", "test_kill_loop_ends_resumable_with_the_uninterrupted_weights"),
    Row("kills", "SIGKILL at random points (during a batch or a checkpoint write), resumed, three times",
        "every time a complete, verified `last.ckpt` (written every `last_checkpoint_minutes`, atomically); the "
        "killed write's temporary file, beside its target, is removed by the resume; nothing in the system temp "
        "folder; final weights identical to an uninterrupted run's",
        "test_kill_loop_ends_resumable_with_the_uninterrupted_weights"),
    Row("kills", "SIGTERM / SIGINT during `sgm-data`", "the temporary folder removed, `out` as it was, exit 130",
        "test_a_stopped_build_leaves_no_temporary_folder"),
    Row("kills", "an error after start-up (a resume checkpoint of another shape) into an empty or missing run_dir",
        "one line; no `.hydra/`, `train.log`, manifest or lock left: the folder as it was",
        "test_an_error_after_start_up_leaves_the_run_dir_as_it_was, test_resume_with_weights_of_another_shape_is_one_line"),
    Row("kills", "a SIGKILL with the default settings", "at most `last_checkpoint_minutes` (5, train.yaml) of training "
        "lost: last.ckpt is written on that clock; a run_dir without last.ckpt is told to resume from a checkpoint "
        "that exists", "test_last_ckpt_follows_the_clock_and_the_hint_names_a_checkpoint_that_exists"),
    Row("kills", "a `logger=csv` run resumed (`ckpt_path=last`) into its own run_dir",
        "`csv/metrics.csv` keeps every row logged before the checkpoint's batch (Lightning's CSVLogger deleted the "
        "file); rows logged after it, which the resumed run logs again, are dropped",
        "test_a_resumed_csv_run_keeps_the_rows_logged_before_its_checkpoint"),
    Row("corruption", "64 KB of `last.ckpt` overwritten, then `ckpt_path=` / `init_from=` / `sgm-eval ckpt=`",
        "one line naming the file: `corrupted (its record ... fails its CRC-32 check ...)`",
        "test_bad_input: the cases of kind corrupted file"),
    Row("corruption", "a truncated checkpoint", "one line naming the file: `truncated or corrupted`",
        "test_bad_input: the cases of kind corrupted file"),
    Row("corruption", "a corrupted ERD bundle", "one line naming the file and how to rebuild it",
        "test_bad_input: the cases of kind corrupted file"),
    Row("corruption", "a corrupted cache (`stats.json` edited, a Motion FID reference cache overwritten)",
        "a warning naming the file, and the cache rebuilt", "test_corrupted_caches_are_rebuilt"),
    Row("overwrite", "`overwrite=true` on a run_dir holding the user's own files beside a run (samples/, eval/, csv/, "
        "checkpoints/, a note)", "only the files the run's manifest lists are deleted; one line names what was kept",
        "test_run_dir_of_another_run_is_refused_and_overwrite_replaces_only_its_files"),
    Row("overwrite", "`overwrite=true init_from=<run_dir>/checkpoints/final.ckpt`",
        "refused in one line before anything is deleted (the run would write that file again)",
        "test_run_dir_of_another_run_is_refused_and_overwrite_replaces_only_its_files"),
    Row("overwrite", "`overwrite=true` on a folder with a lone `result.json` and the user's files, no manifest",
        "refused in one line, nothing deleted", "test_a_folder_without_a_manifest_is_never_overwritten"),
    Row("overwrite", "`sgm-data overwrite=true` on a root holding `erd/` and the user's folders",
        "the dataset replaced; `erd/` and the user's folders kept and named in one line (`keep_erd=false` replaces "
        "`erd/` too)", "test_sgm_data_overwrite_keeps_the_erd_bundle_and_what_it_did_not_write"),
    Row("overwrite", "`sgm-data overwrite=true` on a folder that is not a processed root", "refused, nothing touched",
        "test_overwrite_replaces_a_processed_root_only"),
    Row("concurrency", "a second `sgm-train` on a run_dir that one is training in",
        "refused in one line naming the holder's pid, before Hydra writes into the folder; the first run goes on",
        "test_kill_loop_ends_resumable_with_the_uninterrupted_weights"),
    Row("concurrency", "the lock holder killed with SIGKILL", "the lock is free at once (released by the OS)",
        "test_the_lock_names_its_holder_and_dies_with_it"),
    Row("resource limits", "a file-size limit (or a full disk) while `sgm-eval` writes its results",
        "an error naming the file (sgm-eval's line `<file>: File too large (nothing replaced)`); the previous "
        "results.json, results.md and plots.png unchanged (none replaced), no temporary file left", "test_a_write_failure_during_eval_keeps_the_previous_results"),
    Row("resource limits", "a file-size limit while a checkpoint is saved",
        "the previous `last.ckpt` unchanged and verified; no temporary file left, none in the system temp folder",
        "test_a_write_failure_during_a_checkpoint_save_keeps_the_previous_one"),
    Row("resource limits", "a read-only data root (a shared dataset)",
        "training and its quick evaluation work; `stats.json` and the Motion FID reference cache go to the cache "
        "folder (`$SGM_CACHE_DIR`, said in the log); the root unchanged",
        "test_a_read_only_data_root_trains_with_its_caches_elsewhere"),
    Row("resource limits", "outputs under umask 022", "files 0644, folders 0755 (not mkstemp's 0600 / 0700)",
        "test_outputs_have_the_users_permissions, test_sgm_data_overwrite_keeps_the_erd_bundle_and_what_it_did_not_write"),
]


def _files(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


def _env(systmp: Path | None = None) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1",
               WANDB_MODE="offline", WANDB_SILENT="true")
    if systmp is not None:
        env.update(TMPDIR=str(systmp), TMP=str(systmp), TEMP=str(systmp))
    return env


def _cli_in_process(main, argv: list[str], cwd: Path) -> tuple[int, str]:
    """A console script's ``main(argv)`` in this process: (exit status, stderr)."""
    err = io.StringIO()
    old = Path.cwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                main(argv)
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
    finally:
        os.chdir(old)
    return code, err.getvalue()


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip() and "Warning" not in ln and not ln.startswith(" ")]
    assert "Traceback" not in stderr, stderr
    assert lines, stderr
    return lines[-1]


def _weights_equal(a: dict, b: dict) -> list[str]:
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


def _flip(path: Path, at: float = 0.5, n: int = 65536) -> None:
    data = bytearray(path.read_bytes())
    i = int(len(data) * at)
    data[i:i + n] = bytes(255 - b for b in data[i:i + n])
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def uninterrupted(tiny_synth, tmp_path_factory):
    """MAX batches in one go: the weights every interrupted run must end with."""
    tmp = tmp_path_factory.mktemp("uninterrupted")
    with torch_threads(1):  # the killed runs are children with OMP_NUM_THREADS=1 (_env): same arithmetic
        res = train(compose_cfg(tiny_synth, tmp, *RESUME, f"max_batches={MAX}"))
    assert res["batches_seen"] == MAX
    return {"run": Path(res["run_dir"]), "ckpt": Path(res["checkpoint"]),
            "weights": safe_load(res["checkpoint"])["state_dict"], "write_seconds": res["checkpoint_write_seconds"]}


# ---- kills ------------------------------------------------------------------------------------------------
def test_a_stop_signal_waits_for_the_end_of_the_batch_and_exits_128_plus_it():
    """SIGINT / SIGTERM (sent to this process by its own PID): inside the training loop they only set
    the flag (the loop saves last.ckpt at the end of the batch and stops, see the kill loop); outside
    it they stop at once. The exit status is 128 + the signal: 130, 143."""
    from sgm.training.interrupt import StopSignals

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        with StopSignals() as s:
            s.in_loop = True
            os.kill(os.getpid(), sig)
            time.sleep(0.01)  # the handler runs between bytecodes
            assert s.signum == sig
            with pytest.raises(TrainingInterrupted) as info:  # a second signal: at once
                os.kill(os.getpid(), sig)
                time.sleep(1)
        assert info.value.exit_code == code and signal.getsignal(sig) == before[sig], "handlers restored"
        with StopSignals() as s, pytest.raises(TrainingInterrupted):  # outside the loop: at once
            os.kill(os.getpid(), sig)
            time.sleep(1)
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_kill_loop_ends_resumable_with_the_uninterrupted_weights(tiny_synth, tmp_path, uninterrupted, monkeypatch):
    """``sgm-train`` in a child process, ``last.ckpt`` after every batch (``last_checkpoint_minutes=0``),
    stopped three times: SIGTERM at a random point (exit 143 and the resume command it prints; a
    second sgm-train on the run_dir meanwhile is refused naming the child's pid), SIGKILL while a
    checkpoint is being written, SIGKILL at a random point. After each stop the run resumes from a
    complete, verified last.ckpt; the last resume ends with the weights of an uninterrupted run. The
    child's system temp folder stays empty."""
    from sgm.cli.train import main as train_main

    run, systmp = tmp_path / "run", tmp_path / "systmp"
    systmp.mkdir()
    env = _env(systmp)
    args = [f"data.root={tiny_synth}", f"run_dir={run}", *SMALL, *RESUME, f"max_batches={MAX}",
            "last_checkpoint_minutes=0"]
    last = run / "checkpoints" / "last.ckpt"
    rng = random.Random(21)
    deadline = time.monotonic() + 400
    report, seen = [], 0
    for sig, when in ((signal.SIGTERM, "random"), (signal.SIGKILL, "writing"), (signal.SIGKILL, "random")):
        before = last.stat().st_mtime_ns if last.exists() else None
        err_path = tmp_path / f"stderr_{len(report)}.txt"
        with open(err_path, "w") as err_file:
            p = subprocess.Popen([sys.executable, "-m", "sgm.cli.train", *args], cwd=tmp_path, env=env,
                                 stdout=subprocess.DEVNULL, stderr=err_file)
            try:
                def wait_for(ready):
                    while not ready():
                        assert p.poll() is None, err_path.read_text()[-3000:]
                        assert time.monotonic() < deadline, "the kill loop ran out of time"
                        time.sleep(0.005)

                wait_for(lambda: last.exists() and last.stat().st_mtime_ns != before)  # a save by this process
                if sig == signal.SIGTERM:
                    import sgm.training.train as t

                    hydra_cfg = (run / ".hydra" / "config.yaml").stat().st_mtime_ns
                    files = _files(run)
                    for probe in (True, False):  # refused by the busy probe, and (a race past it) by the lock
                        with monkeypatch.context() as m:
                            if not probe:  # a resume of the running run: past every other check, to the lock
                                m.setattr(t, "check_not_busy", lambda run_dir: None)
                            code, err = _cli_in_process(train_main, args + ([] if probe else ["ckpt_path=last"]),
                                                        tmp_path)
                        assert code == 2 and f"is in use by another sgm-train (pid {p.pid}" in _one_line(err), err
                        assert (run / ".hydra" / "config.yaml").stat().st_mtime_ns == hydra_cfg, "the refused run wrote"
                        assert set(files) <= set(_files(run)), "the refused run removed the running one's files"
                t0 = time.monotonic()
                if when == "writing":
                    wait_for(lambda: any(last.parent.glob(f".last.ckpt{TMP_MARK}*")))
                else:
                    time.sleep(rng.uniform(0.0, 1.2))
                p.send_signal(sig)
                delay = time.monotonic() - t0
                p.wait(timeout=120)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        err = err_path.read_text()
        temps = [q.name for q in run.rglob(f"*{TMP_MARK}*")]
        verify_torch_file(last)  # complete: every record's CRC-32 holds
        n = safe_load(last)["sgm_state"]["batches_seen"]
        assert seen < n < MAX, "each stop kept a later last.ckpt, before the run's end"
        seen = n
        report.append({"signal": signal.Signals(sig).name, "when": when, "after_s": round(delay, 2),
                       "last_ckpt_batch": n, "temp_left_beside": temps, "exit": p.returncode})
        if sig == signal.SIGTERM:
            assert p.returncode == 143, err[-3000:]
            position = safe_load(last)["loops"]["fit_loop"]["state_dict"]["combined_loader"][0]
            assert position["epoch"] == 0 and position["batches"] == n, position  # mid-epoch: the sampler's place
            line = _one_line(err)
            assert line.startswith("sgm-train: interrupted by SIGTERM at batch ") and f"saved {last}" in line, line
            resume = shlex.split(line.split("resume with: ", 1)[1])
            assert resume[0] == "sgm-train" and resume[-1] == "ckpt_path=last", line
            args = resume[1:]
        else:
            assert p.returncode == -signal.SIGKILL
            assert temps or when == "random", "killed while writing: its temporary file is left beside last.ckpt"
    with torch_threads(1):  # as the children and the uninterrupted run: two threads sum in another order
        code, err = _cli_in_process(train_main, args, tmp_path)  # the last resume, to the end
    assert code == 0, err[-3000:]
    assert json.loads((run / "result.json").read_text())["batches_seen"] == MAX
    assert _weights_equal(uninterrupted["weights"], safe_load(run / "checkpoints" / "final.ckpt")["state_dict"]) == []
    assert not list(run.rglob(f"*{TMP_MARK}*")), "the resume removed the killed write's temporary file"
    assert not (run / ".sgm.lock").exists()
    assert list(systmp.iterdir()) == [], "nothing in the system temp folder"
    print("kill loop:", json.dumps(report), "uninterrupted checkpoint writes (s):", uninterrupted["write_seconds"])


def test_last_ckpt_follows_the_clock_and_the_hint_names_a_checkpoint_that_exists(tmp_path, monkeypatch):
    import sgm.training.interrupt as it
    from sgm.training.run_dir import resume_hint

    class Trainer:  # what LastCheckpoint uses of Lightning's
        world_size, saves = 1, []

        def save_checkpoint(self, path):
            self.saves.append(now[0])

    now = [1000.0]
    monkeypatch.setattr(it.time, "monotonic", lambda: now[0])
    signals = it.StopSignals()
    cb = it.LastCheckpoint(tmp_path / "last.ckpt", 5, signals)
    with signals:
        cb.on_train_start(Trainer(), None)
        for t in range(0, 1260, 30):  # a batch every 30 s for 21 minutes
            now[0] = 1000.0 + t
            cb.on_train_batch_end(Trainer(), None, None, None, 0)
        cb.on_train_end(Trainer(), None)
    assert [s - 1000 for s in Trainer.saves] == [300, 600, 900, 1200], "every 5 minutes of training"
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "batch_000200.ckpt").write_bytes(b"x")
    assert resume_hint(tmp_path / "run") == f"ckpt_path={tmp_path}/run/checkpoints/batch_000200.ckpt", \
        "not ckpt_path=last, which does not exist"
    (tmp_path / "run" / "checkpoints" / "last.ckpt").write_bytes(b"x")
    assert resume_hint(tmp_path / "run") == "ckpt_path=last"


def test_an_error_after_start_up_leaves_the_run_dir_as_it_was(tiny_synth, tmp_path, uninterrupted):
    """A failure inside train(), after Hydra wrote .hydra/ and train.log into an empty run_dir: the
    folder is left empty."""
    from sgm.cli.train import main as train_main

    run = tmp_path / "run"
    run.mkdir()
    code, err = _cli_in_process(train_main, [f"data.root={tiny_synth}", f"run_dir={run}", *SMALL, *RESUME,
                                             "model.hidden=48", f"ckpt_path={uninterrupted['ckpt']}"], tmp_path)
    assert code == 2 and "does not fit this configuration" in _one_line(err), err
    assert list(run.iterdir()) == [], "an empty run_dir stays empty (a missing one: test_resume_with_weights_...)"


def test_a_stopped_build_leaves_no_temporary_folder(tmp_path):
    out = tmp_path / "built"
    for sig in (signal.SIGTERM, signal.SIGINT):
        p = subprocess.Popen([sys.executable, "-m", "sgm.cli.data", "preset=tiny", f"out={out}", "workers=2",
                              "progress=false", "summary=false"], cwd=tmp_path, env=_env(),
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


# ---- corruption ---------------------------------------------------------------------------------------------
def test_corrupted_caches_are_rebuilt(tiny_synth, tiny_erd, tmp_path, caplog):
    from sgm.data.datamodule import SceneMotionDataModule
    from sgm.data.stats import load_stats
    from sgm.data.windows import WindowSpec
    from sgm.metrics.erd import load_erd_bundle
    from sgm.metrics.motion_fid import reference_fid

    root = tmp_path / "tiny"
    # without the ERD bundle another test file may have trained into the session's tiny benchmark
    shutil.copytree(tiny_synth, root, ignore=shutil.ignore_patterns("erd"))
    text = (root / "stats.json").read_text()
    edited = json.loads(text)
    edited["num_windows"] += 1  # an edit that leaves valid JSON: only the SHA-256 inside tells
    (root / "stats.json").write_text(json.dumps(edited, indent=1, sort_keys=True))
    with caplog.at_level(logging.WARNING):
        SceneMotionDataModule(root, batch_size=4, seed=0).setup("fit")
    assert "stats.json: field 'sha256': the content does not match its SHA-256" in caplog.text
    assert load_stats(root)["num_windows"] == json.loads(text)["num_windows"], "rebuilt and saved"

    bundle = load_erd_bundle(tiny_erd)
    shutil.copy(tiny_erd, root / "erd.pt")
    _, first = reference_fid(bundle, root / "erd.pt", root, WindowSpec(), 48)
    assert not first["cached"]
    _flip(Path(first["path"]), n=4096)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        _, again = reference_fid(bundle, root / "erd.pt", root, WindowSpec(), 48)
    assert not again["cached"] and "fails its CRC-32 check" in caplog.text and "rebuilding it" in caplog.text
    assert reference_fid(bundle, root / "erd.pt", root, WindowSpec(), 48)[1]["cached"]


# ---- overwrite ----------------------------------------------------------------------------------------------
def test_run_dir_of_another_run_is_refused_and_overwrite_replaces_only_its_files(tiny_synth, tmp_path):
    """Both runs through sgm-train (Hydra's .hydra/ and train.log are the runs' files too)."""
    from sgm.cli.train import main as train_main

    run = tmp_path / "run"
    argv = [f"data.root={tiny_synth}", f"run_dir={run}", *SMALL, *QUICK]
    code, err = _cli_in_process(train_main, [*argv, "ablation=m"], tmp_path)
    assert code == 0, err[-3000:]
    before = _files(run)
    assert {"checkpoints/last.ckpt", "checkpoints/final.ckpt", "result.json", MANIFEST, ".hydra/config.yaml",
            "train.log"} <= set(before)
    with pytest.raises(ConfigError, match="holds another run .*resume it with ckpt_path=last"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=md", *QUICK))
    assert _files(run) == before, "a refused run changes nothing"
    mine = {"samples/mine.png": b"png", "eval/notes.md": b"notes", "csv/other.csv": b"a,b", "notes.txt": b"keep",
            "checkpoints/my.ckpt": b"mine"}
    for rel, data in mine.items():
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_bytes(data)
    snap = _snapshot(run)
    with pytest.raises(ConfigError, match=r"init_from=.*final.ckpt is checkpoints/final.ckpt of run_dir=.*writes again"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK, "overwrite=true",
                          f"init_from={run}/checkpoints/final.ckpt"))
    assert _snapshot(run) == snap, "refused before anything was deleted"
    code, err = _cli_in_process(train_main, [*argv, "ablation=md", "overwrite=true"], tmp_path)
    assert code == 0, err[-3000:]
    assert {rel: (run / rel).read_bytes() for rel in mine} == mine, "the user's files are all kept"
    line = next(ln for ln in (run / "train.log").read_text().splitlines() if "overwrite=true: deleted" in ln)
    assert "kept 5 files it did not write" in line and all(rel in line for rel in mine), line
    assert "overwrite=true" in (run / ".hydra" / "overrides.yaml").read_text(), "the new run's Hydra files stay"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["final.ckpt", "last.ckpt", "my.ckpt"], \
        "no last-v1.ckpt beside the old run's last.ckpt"
    for name in ("last.ckpt", "final.ckpt"):
        assert safe_load(run / "checkpoints" / name)["hyper_parameters"]["ablation"]["name"] == "md"
    assert os.path.samefile(run / "checkpoints" / "last.ckpt", run / "checkpoints" / "final.ckpt"), \
        "the last batch's last.ckpt and final.ckpt: one file on disk"
    assert json.loads((run / "result.json").read_text())["ablation"] == "md"


def test_a_folder_without_a_manifest_is_never_overwritten(tiny_synth, tmp_path):
    """A lone result.json and the user's own files (no .sgm-manifest: not written by this version's
    sgm-train): refused with and without overwrite, nothing deleted."""
    run = tmp_path / "run"
    for rel in ("result.json", "samples/figure.png", "eval/results.md", "csv/metrics.csv", "checkpoints/mine.ckpt"):
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(rel)
    snap = _snapshot(run)
    with pytest.raises(ConfigError, match="holds another run"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK))
    with pytest.raises(ConfigError, match=r"holds result.json but no \.sgm-manifest.*deletes only the files a run"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK, "overwrite=true"))
    assert _snapshot(run) == snap


def test_resume_with_weights_of_another_shape_is_one_line(tiny_synth, tmp_path, uninterrupted):
    """Same ablation, other network width: the state_dict check in train() names the checkpoint."""
    with pytest.raises(ConfigError, match=r"ckpt_path=.*does not fit this configuration.*of another shape"):
        train(compose_cfg(tiny_synth, tmp_path / "b", *RESUME, "model.hidden=48", f"ckpt_path={uninterrupted['ckpt']}"))
    assert not (tmp_path / "b" / "run").exists(), "the failed start left nothing"


def test_a_batch_larger_than_the_valid_windows_trains_nothing_and_fails(tiny_synth, tmp_path, monkeypatch):
    """The exact check in train() (after the window validity filter), past the index-based
    upper bound of validate_config (switched off here)."""
    import sgm.training.train as t

    monkeypatch.setattr(t, "max_train_windows", lambda cfg: 10**9)
    with pytest.raises(ConfigError, match=r"data.batch_size=5000 is larger than the \d+ windows"):
        t.train(compose_cfg(tiny_synth, tmp_path, "ablation=m", *QUICK, "data.batch_size=5000"))
    assert not (tmp_path / "run").exists()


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
    assert sorted(p.name for p in data.iterdir()) == [MANIFEST, "new.txt", "old.txt"], "old.txt is not sgm-data's"
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_output_dir(empty, overwrite=True) as tmp:
        (tmp / "x").write_text("x")
    assert (empty / "x").is_file()


def test_sgm_data_overwrite_keeps_the_erd_bundle_and_what_it_did_not_write(tmp_path, tiny_erd, caplog):
    from sgm.cli.data import run_data
    from sgm.config import compose

    out = tmp_path / "data"

    def build(*extra):
        return run_data(compose("data", ["source=synth", "preset=tiny", f"out={out}", "workers=1", "progress=false",
                                         "summary=false", *extra]))

    old = os.umask(0o022)
    try:
        build()
    finally:
        os.umask(old)
    _assert_modes([out / "index.json", out / "stats.json", *sorted((out / "sequences").iterdir())[:2]],
                  [out, out / "sequences"])  # not mkdtemp's 0700 / mkstemp's 0600
    (out / "erd").mkdir()
    shutil.copy(tiny_erd, out / "erd" / "erd_bundle.pt")
    (out / "mine").mkdir()
    (out / "mine" / "notes.txt").write_text("keep")
    index = (out / "index.json").read_text()
    with caplog.at_level(logging.WARNING):
        build("overwrite=true", "seed=1")
    assert (out / "index.json").read_text() != index, "replaced by the new build"
    assert (out / "erd" / "erd_bundle.pt").read_bytes() == Path(tiny_erd).read_bytes()
    assert (out / "mine" / "notes.txt").read_text() == "keep"
    line = next(r.getMessage() for r in caplog.records if "overwrite=true: replaced" in r.getMessage())
    assert "kept erd/ (the ERD bundle" in line and "1 entry sgm-data did not write: mine/" in line, line
    from sgm.cli.data import _overwrite
    from sgm.data.io import atomic_output_dir, write_index

    replace_all = _overwrite(compose("data", ["overwrite=true", "keep_erd=false"]))  # what build() would pass
    with atomic_output_dir(out, replace_all) as tmp:  # (a third build costs seconds: the writer it would call)
        write_index(tmp, "synth", [], {})
    assert not (out / "erd").exists() and (out / "mine" / "notes.txt").read_text() == "keep"


# ---- concurrency --------------------------------------------------------------------------------------------
def test_the_lock_names_its_holder_and_dies_with_it(tmp_path):
    from sgm.training.run_dir import acquire, release

    run = tmp_path / "run"
    code = ("import sys, time; from sgm.training.run_dir import acquire; acquire(sys.argv[1]); print('held', flush=True);"
            " time.sleep(120)")
    p = subprocess.Popen([sys.executable, "-c", code, str(run)], env=_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"run_dir={run} is in use by another sgm-train \(pid {p.pid},"):
            acquire(run)
        p.send_signal(signal.SIGKILL)  # no cleanup runs in the holder: the OS releases the flock
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    acquire(run)
    assert (run / ".sgm.lock").read_text().strip() == str(os.getpid())
    release(run)
    assert list(run.iterdir()) == []


# ---- resource limits ----------------------------------------------------------------------------------------
_LIMITED = """
import json, resource, sys
from pathlib import Path
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
"""


def test_a_write_failure_during_eval_keeps_the_previous_results(tiny_synth, tiny_erd, tmp_path, uninterrupted):
    from sgm.eval.evaluate import evaluate
    from sgm.eval.report import write_results
    from helpers import eval_cfg

    out = tmp_path / "eval"
    res = evaluate(eval_cfg(f"ckpt={uninterrupted['ckpt']}", f"data.root={tiny_synth}", f"erd.path={tiny_erd}",
                            f"out={out}", "splits=[test]", "max_windows=4", "num_samples=2", "reference_windows=48",
                            "erd.lengths=[16,32]", "progress=false", "cache_reference=false", "multimodal.enabled=false"))
    previous = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(previous) == {"results.json", "results.md", "plots.png"}
    new = json.loads(json.dumps({k: v for k, v in res.items() if k != "out"}))
    new["warnings"].append("a newer evaluation")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    write_results(new, scratch)
    sizes = {p.name: p.stat().st_size for p in scratch.iterdir()}
    # the limit lets results.json and results.md be written whole and stops plots.png (or, if the
    # plot is the smaller file, results.json): either way no file may be replaced
    limit = max(sizes["results.json"], sizes["results.md"]) + 1
    if sizes["plots.png"] <= limit:
        limit = sizes["results.json"] // 2
    (tmp_path / "new.json").write_text(json.dumps(new))
    code = _LIMITED + "from sgm.eval.report import write_results\nwrite_results(json.load(open(sys.argv[2])), Path(sys.argv[3]))"
    p = subprocess.run([sys.executable, "-c", code, str(limit), str(tmp_path / "new.json"), str(out)], env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode != 0 and "File too large (nothing replaced)" in p.stderr, p.stderr[-2000:]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == previous, "every previous file unchanged, no temp"


def test_a_write_failure_during_a_checkpoint_save_keeps_the_previous_one(tmp_path):
    last = tmp_path / "checkpoints" / "last.ckpt"
    save_torch({"state_dict": {"w": torch.arange(1000.0)}}, last)
    good = last.read_bytes()
    systmp = tmp_path / "systmp"
    systmp.mkdir()
    code = _LIMITED + ("import torch\nfrom sgm.atomic import save_torch\n"  # what AtomicCheckpointIO.save_checkpoint calls
                       "save_torch({'state_dict': {'w': torch.zeros(1_000_000)}}, sys.argv[2])")
    p = subprocess.run([sys.executable, "-c", code, "200000", str(last)], env=_env(systmp), capture_output=True,
                       text=True, timeout=300)
    assert p.returncode != 0 and f"File too large (nothing replaced): '{last}'" in p.stderr, p.stderr[-2000:]
    assert last.read_bytes() == good and sorted(q.name for q in last.parent.iterdir()) == ["last.ckpt"]
    verify_torch_file(last)
    assert list(systmp.iterdir()) == []


def test_identical_checkpoints_share_one_file_and_a_later_save_parts_them(tmp_path):
    """final.ckpt and last.ckpt of a finished run take the space of one; saving either name
    again (always by a rename) leaves the other's bytes as they were."""
    final, last, other = (tmp_path / n for n in ("final.ckpt", "last.ckpt", "other.ckpt"))
    for p in (final, last):
        save_torch({"state_dict": {"w": torch.arange(1000.0)}}, p)
    save_torch({"state_dict": {"w": torch.arange(1000.0) + 1}}, other)
    assert not share_if_identical(final, other) and not os.path.samefile(final, other), "other bytes: kept apart"
    assert share_if_identical(final, last) and os.path.samefile(final, last) and final.stat().st_nlink == 2
    before = final.read_bytes()
    save_torch({"state_dict": {"w": torch.zeros(3)}}, last)
    assert final.read_bytes() == before and not os.path.samefile(final, last)
    assert safe_load(last)["state_dict"]["w"].shape == (3,) and sorted(q.name for q in tmp_path.iterdir()) == \
        ["final.ckpt", "last.ckpt", "other.ckpt"], "no temporary file left"
    assert not share_if_identical(final, tmp_path / "missing.ckpt")


def test_a_read_only_data_root_trains_with_its_caches_elsewhere(tiny_synth, tiny_erd, tmp_path, monkeypatch, caplog):
    import logging

    # a Hydra app run in-process by an earlier test may have disabled the existing loggers
    for name, lg in logging.root.manager.loggerDict.items():
        if name.startswith("sgm") and isinstance(lg, logging.Logger):
            lg.disabled = False
    caplog.set_level(logging.INFO)
    import sgm.atomic

    root = tmp_path / "shared" / "tiny"
    # without the ERD bundle another test file may have trained into the session's tiny benchmark
    shutil.copytree(tiny_synth, root, ignore=shutil.ignore_patterns("erd"))
    (root / "stats.json").unlink()  # computed at the first run: it must go to the cache folder
    (root / "erd").mkdir()
    shutil.copy(tiny_erd, root / "erd" / "erd_bundle.pt")
    cache = tmp_path / "cache"
    monkeypatch.setenv("SGM_CACHE_DIR", str(cache))
    if os.geteuid() == 0:  # root writes through permission bits: the check itself is what is tested then
        real = sgm.atomic.folder_writable
        monkeypatch.setattr(sgm.atomic, "folder_writable",
                            lambda f: not (Path(f).resolve() == root.resolve() or root.resolve() in Path(f).resolve().parents)
                            and real(f))
    modes = {p: p.stat().st_mode for p in [root, *root.rglob("*")]}
    before = _snapshot(root)
    try:
        for p in modes:
            p.chmod(stat.S_IMODE(modes[p]) & ~0o222)
        with caplog.at_level(logging.WARNING):
            res = train(compose_cfg(root, tmp_path, "ablation=m", "max_batches=2", "trainer.val_check_interval=2",
                                    "trainer.limit_val_batches=1", "quick_eval.windows=4", "quick_eval.num_samples=1",
                                    "quick_eval.reference_windows=48", "sample_sheet=false", "checkpoint_every=null"))
    finally:
        for p, m in modes.items():
            p.chmod(stat.S_IMODE(m))
    assert _snapshot(root) == before, "nothing written into the data root"
    assert len(list(cache.rglob("stats.json"))) == 1 and len(list(cache.rglob("fid_ref_*.pt"))) == 1
    assert "is not writable" in caplog.text and str(cache) in caplog.text
    assert res["val_history"] and "fid_ave" in res["val_history"][0]


def test_outputs_have_the_users_permissions(tmp_path, uninterrupted):
    """Under umask 022: files 0644 and folders 0755 (an ERD bundle, a run's checkpoints and
    result.json; a processed root: test_sgm_data_overwrite_keeps_...)."""
    from sgm.metrics.erd import save_erd_bundle

    old = os.umask(0o022)
    try:
        bundle = save_erd_bundle(_tiny_bundle(), tmp_path / "erd" / "erd_bundle.pt")
    finally:
        os.umask(old)
    run = uninterrupted["run"]
    _assert_modes([bundle, run / "checkpoints" / "final.ckpt", run / "checkpoints" / "last.ckpt", run / "result.json"],
                  [bundle.parent, run / "checkpoints"])


def _assert_modes(files: list[Path], folders: list[Path]) -> None:
    assert {str(f): oct(stat.S_IMODE(f.stat().st_mode)) for f in files} == {str(f): "0o644" for f in files}
    assert {str(f): oct(stat.S_IMODE(f.stat().st_mode)) for f in folders} == {str(f): "0o755" for f in folders}


def _tiny_bundle():
    from sgm.metrics.erd import ERD, ERDBundle, MotionNorm

    norm = MotionNorm.fit(torch.randn(10, 60))
    return ERDBundle({16: ERD(60, enc=4, lstm=4, layers=1, dec=(4, 4))}, {16: norm}, {"joint_set": "GTA19"})


def test_the_catalogue_names_tests_that_exist():
    import re

    here = set(globals())
    for row in SAFETY:
        names = re.findall(r"test_\w+", row.test)
        assert names and all(n in here or n == "test_bad_input" for n in names), row
    assert {r.family for r in SAFETY} == {"kills", "corruption", "overwrite", "concurrency", "resource limits"}


def test_a_resumed_csv_run_keeps_the_rows_logged_before_its_checkpoint(tiny_synth, tmp_path):
    """logger=csv: resuming keeps the first process's rows of csv/metrics.csv (Lightning's
    CSVLogger deleted them) and drops a row logged after the checkpoint's batch (it is logged
    again): one row per batch, 1..4, in the file after 2 + 2 batches."""
    import csv

    common = ["ablation=m", "logger=csv", "trainer.limit_train_batches=2", "trainer.limit_val_batches=0",
              "trainer.log_every_n_steps=1", "sample_sheet=false", "quick_eval.windows=0", "checkpoint_every=null"]
    assert train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=1"))["batches_seen"] == 2
    path = tmp_path / "run" / "csv" / "metrics.csv"
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(float(r["train/batches_seen"]) for r in rows if r["train/batches_seen"]) == [1.0, 2.0]
    with path.open("a", newline="") as f:  # as if logged by a process killed after its checkpoint
        csv.DictWriter(f, fieldnames=list(rows[0])).writerow({**rows[-1], "step": "2", "train/batches_seen": "99"})
    assert train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=2", "ckpt_path=last"))["batches_seen"] == 4
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(float(r["train/batches_seen"]) for r in rows if r["train/batches_seen"]) == [1.0, 2.0, 3.0, 4.0]
