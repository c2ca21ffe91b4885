"""The catalogue of bad inputs (docs/bad_inputs.md is the same table, written by
``docs/bad_inputs_table.py`` from ``CASES``): each case runs one of the five commands and must end
with exit status 2 and exactly one line ``<prog>: error: ...`` naming the culprit, no traceback,
nothing written or changed on disk, and -- for the malicious files -- no code run.

The commands run in-process (``main(argv)``, catching SystemExit) so that torch is imported once;
``test_console_path`` runs a few of them as real subprocesses.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import yaml

from helpers import SMALL

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Case:
    prog: str          # sgm-data | sgm-train | sgm-eval | sgm-sweep | sgm-report
    kind: str          # config | data file | raw dataset | checkpoint | sweep file | storage | disk
    args: str          # the arguments; {name} are files made by the ``env`` fixture, {cwd} the run's folder
    names: str         # what the one line must contain (the culprit)
    what: str          # the case, in words (docs/bad_inputs.md)
    base: bool = True  # prepend the command's valid base arguments


TRAIN_BASE = "data.root={data} run_dir={cwd}/run quick_eval.windows=0 " + " ".join(SMALL)
EVAL_BASE = "ckpt={ckpt} data.root={data} erd.path={erd} out={cwd}/eval progress=false"
BASES = {"sgm-train": TRAIN_BASE, "sgm-eval": EVAL_BASE, "sgm-data": "out={cwd}/out progress=false",
         "sgm-sweep": "", "sgm-report": ""}

CASES = [
    # ---- sgm-train: configs ---------------------------------------------------------------------
    Case("sgm-train", "config", "model.alpha=abc", "model.alpha: expected a float, got 'abc'", "a float key given a word"),
    Case("sgm-train", "config", "data.batch_size=abc", "data.batch_size: expected an integer, got 'abc'", "an integer key given a word"),
    Case("sgm-train", "config", "seed=abc", "seed: expected an integer", "seed given a word"),
    Case("sgm-train", "config", "data.crop_size=1.5", "data.crop_size: expected an integer, got 1.5", "an integer key given a fraction"),
    Case("sgm-train", "config", "model.zero_out=maybe", "model.zero_out: expected a boolean", "a boolean key given a word"),
    Case("sgm-train", "config", "model.optim.betas=[0.5,abc]", "model.optim.betas[1]: expected a float", "a list element of the wrong type"),
    Case("sgm-train", "config", "model.optim.betas=0.5", "model.optim.betas: expected a list", "a list key given a number"),
    Case("sgm-train", "config", "model.loss=3", "model.loss: expected a mapping", "a mapping given a number"),
    Case("sgm-train", "config", "model.optim.lr=-1e-4", "model.optim.lr must be > 0", "a negative learning rate"),
    Case("sgm-train", "config", "model.optim.lr_critic=0", "model.optim.lr_critic must be > 0", "a zero critic learning rate"),
    Case("sgm-train", "config", "model.optim.critic_warmup=-1", "model.optim.critic_warmup must be >= 0",
         "a negative critic warm-up"),
    Case("sgm-train", "config", "model.weight_schedules.diversity=[[800,1.0],[400,0.3]]",
         "model.weight_schedules.diversity[1]: the batches must rise strictly from >= 0, got 400 after 800",
         "a weight schedule whose batches go back"),
    Case("sgm-train", "config", "model.optim.betas=[0.5,1.5]", "model.optim.betas must be two numbers in [0, 1)", "Adam betas out of range"),
    Case("sgm-train", "config", "data.window_step=0", "data.window_step must be >= 1", "a window step of 0 (was WindowSpec.step)"),
    Case("sgm-train", "config", "data.window_length=1", "data.window_length must be >= 2", "a window of one frame (was WindowSpec.length)"),
    Case("sgm-train", "config", "data.window_length=60", "data.window_length - 1 = 59", "a window length the generator cannot produce"),
    Case("sgm-train", "config", "+model.alpah=0.1", "model.alpah is not a config key (did you mean model.alpha?)", "an unknown key added with + (Hydra's hint for a typo)"),
    Case("sgm-train", "config", "model.alpah=0.1", "model.alpah is not a config key (did you mean model.alpha?)", "a typo in a key"),
    Case("sgm-train", "config", "+data.windw_step=3", "data.windw_step is not a config key", "an unknown key in the data group"),
    Case("sgm-train", "config", "+foo=1", "foo is not a config key", "an unknown top-level key"),
    Case("sgm-train", "config", "+trainer.max_epoch=3", "trainer.max_epoch is not a Lightning Trainer argument (did you mean trainer.max_epochs?)", "an unknown Trainer argument"),
    Case("sgm-train", "config", "model.alpha=[1,", "cannot parse the override 'model.alpha=[1,'", "an override Hydra cannot parse"),
    Case("sgm-train", "config", "ablation=mdx", "ablation='mdx' is not a known ablation option", "an unknown ablation"),
    Case("sgm-train", "config", "experiment=fast", "experiment='fast' is not a known experiment option", "an unknown experiment"),
    Case("sgm-train", "config", "model.alpha=0", "model.alpha must be > 0", "alpha of 0"),
    Case("sgm-train", "config", "model.sigma_min=5 model.sigma_max=1", "model.sigma_min=5 is larger than model.sigma_max=1", "GP sigmas swapped"),
    Case("sgm-train", "config", "ablation.depth=false", "ablation.context=true needs ablation.depth=true", "the context critic without depth"),
    Case("sgm-train", "config", "data.crop_size=8", "data.crop_size must be >= 16", "a crop too small for the encoder"),
    Case("sgm-train", "config", "data.crop_px=500", "data.crop_px=500 is larger than the images", "a source crop larger than the images"),
    Case("sgm-train", "config", "model.context.crop_size=64", "model.context.crop_size=64 must lie in", "a context crop larger than the crop"),
    Case("sgm-train", "config", "model.optim.n_critic=0", "model.optim.n_critic must be >= 1", "no critic step"),
    Case("sgm-train", "config", "val_samples=0", "val_samples must be >= 1", "no validation sample"),
    Case("sgm-train", "config", "max_batches=0", "max_batches must be >= 1", "zero batches"),
    Case("sgm-train", "config", "data.num_workers=-1", "data.num_workers must be >= 0", "negative loader workers"),
    Case("sgm-train", "config", "logger.kind=tensorboard", "logger.kind='tensorboard' is not one of", "an unknown logger"),
    Case("sgm-train", "config", "data.batch_size=100000", "data.batch_size=100000 is larger than the", "a batch larger than the training split"),
    Case("sgm-train", "config", "data.train_split=training", "data.train_split='training' has no sequences", "a training split the data does not have"),
    Case("sgm-train", "config", "trainer=gpu", "trainer.accelerator=gpu but this machine has no CUDA GPU", "trainer=gpu without a GPU"),
    Case("sgm-train", "config", "model.alpha=nan", "model.alpha: expected a finite number, got nan", "NaN for a float key (was: accepted, every comparison false)"),
    Case("sgm-train", "config", "model.loss.weights.traj=inf", "model.loss.weights.traj: expected a finite number, got inf", "an infinite loss weight"),
    Case("sgm-train", "config", "model.ema.decay=nan", "model.ema.decay: expected a finite number, got nan", "NaN EMA decay (was: the EMA silently off)"),
    Case("sgm-train", "config", "model.ema.decay=1", "model.ema.decay must lie in [0, 1), got 1", "an EMA decay of 1 (a copy that never moves)"),
    Case("sgm-train", "config", "model.ema.warmup=0", "model.ema.warmup must be >= 1", "an EMA warm-up of 0 (a first step past the live weights)"),
    Case("sgm-train", "config", "model.ema.start=-1", "model.ema.start must be >= 0", "a negative EMA restart batch"),
    Case("sgm-train", "config", "+trainer.gradient_clip_val=nan", "trainer.gradient_clip_val: expected a finite number, got nan", "NaN for a Trainer argument"),
    Case("sgm-train", "config", "last_checkpoint_minutes=-1", "last_checkpoint_minutes must be >= 0", "a negative checkpoint interval"),
    Case("sgm-train", "config", "data.batch_size=1", "data.batch_size must be >= 2", "a batch of one window (was: batch norm failed at the first step)"),
    Case("sgm-train", "config", "model.scene_encoder.pretrained_path={cwd}/resnet18.pth",
         "model.scene_encoder.pretrained_path=", "missing pretrained ResNet weights"),
    # ---- sgm-train: data files, checkpoints, disk -------------------------------------------------
    Case("sgm-train", "data file", "data.root={cwd}/nope", "data.root=", "a data root that does not exist"),
    Case("sgm-train", "data file", "data.root={empty}", "index.json", "a folder that is not a processed root"),
    Case("sgm-train", "data file", "data.root={bad_index}", "index.json", "an index.json that is not JSON"),
    Case("sgm-train", "data file", "data.root={truncated}", "synth_", "a truncated sequence .npz (read for the image size)"),
    Case("sgm-train", "checkpoint", "ckpt_path={junk}", "ckpt_path=", "resume from random bytes"),
    Case("sgm-train", "checkpoint", "ckpt_path={evil_ckpt}", "is not a loadable checkpoint", "resume from a malicious torch.save file"),
    Case("sgm-train", "checkpoint", "ckpt_path={cwd}/missing.ckpt", "ckpt_path=", "resume from a missing file"),
    Case("sgm-train", "checkpoint", "ckpt_path=last", "last.ckpt does not exist", "ckpt_path=last in a fresh run_dir"),
    Case("sgm-train", "checkpoint", "ablation=mdpc ckpt_path={ckpt}", "is a checkpoint of ablation=md, not ablation=mdpc", "resume with another ablation's checkpoint"),
    Case("sgm-train", "corrupted file", "ablation=md ckpt_path={corrupt_ckpt}", "corrupt.ckpt: corrupted (its record", "resume from a checkpoint with 64 KB overwritten (was: resumed)"),
    Case("sgm-train", "corrupted file", "ablation=md init_from={corrupt_ckpt}", "corrupt.ckpt: corrupted (its record", "init_from a checkpoint with 64 KB overwritten"),
    Case("sgm-train", "corrupted file", "ablation=md ckpt_path={truncated_ckpt}", "ckpt_path=", "resume from a truncated checkpoint"),
    Case("sgm-train", "disk", "run_dir={run}", "holds another run", "a run_dir holding another run"),
    Case("sgm-train", "disk", "run_dir={file}/run", "run_dir=", "a run_dir that cannot be created (under a file)"),
    Case("sgm-train", "disk", "run_dir={file}", "is a file, not a folder", "a run_dir that is a file"),
    Case("sgm-train", "disk", "run_dir=/proc/sgm/run", "cannot be created", "a run_dir on a file system that refuses it"),
    # ---- sgm-data ---------------------------------------------------------------------------------
    Case("sgm-data", "config", "source=nope", "source='nope' is not a known data source", "an unknown source"),
    Case("sgm-data", "config", "preset=huge", "preset='huge' is not a synthetic preset", "an unknown preset"),
    Case("sgm-data", "config", "preset=tiny seed=abc", "seed: expected an integer", "seed given a word"),
    Case("sgm-data", "config", "preset=tiny workers=0", "workers must be >= 1", "zero workers"),
    Case("sgm-data", "config", "preset=tiny +sumary=false", "sumary is not a config key (did you mean summary?)", "a typo added with +"),
    Case("sgm-data", "config", "source=gta_im raw={gta_raw} gta_im.height=abc", "gta_im.height: expected an integer", "image height given a word"),
    Case("sgm-data", "config", "source=gta_im raw={gta_raw} gta_im.fps=0", "gta_im.fps must be > 0", "a frame rate of 0"),
    Case("sgm-data", "config", "source=gta_im", "raw is required", "GTA-IM without raw"),
    Case("sgm-data", "raw dataset", "source=gta_im raw={cwd}/nope", "raw=", "a raw folder that does not exist"),
    Case("sgm-data", "raw dataset", "source=gta_im raw={empty}", "not a GTA-IM raw folder", "a raw folder without sequences"),
    Case("sgm-data", "raw dataset", "source=gta_im raw={gta_evil}", "refused to unpickle global", "a malicious info_frames.pickle"),
    Case("sgm-data", "disk", "out={folder} preset=tiny", "already exists", "out exists", base=False),
    Case("sgm-data", "disk", "out={folder} overwrite=true preset=tiny", "is not a processed dataset (no index.json)", "overwrite=true on a folder that is not a processed root", base=False),
    Case("sgm-data", "disk", "out={file} overwrite=true preset=tiny", "is a file", "overwrite=true on a file", base=False),
    Case("sgm-data", "disk", "out=/proc/sgm/out preset=tiny", "cannot be created", "an out that cannot be created", base=False),
    # ---- sgm-eval -----------------------------------------------------------------------------------
    Case("sgm-eval", "config", "ckpt=null", "ckpt is required", "no checkpoint"),
    Case("sgm-eval", "config", "task=test", "task='test' is not one of", "an unknown task"),
    Case("sgm-eval", "config", "num_samples=abc", "num_samples: expected an integer", "K given a word"),
    Case("sgm-eval", "config", "num_samples=0", "num_samples must be >= 1", "K of 0"),
    Case("sgm-eval", "config", "max_windows=-5", "max_windows must be >= 1", "negative windows"),
    Case("sgm-eval", "config", "data.window_step=0", "data.window_step must be >= 1", "a window step of 0 (was WindowSpec.step)"),
    Case("sgm-eval", "config", "splits=[tests]", "splits: 'tests' is not a split", "an unknown split"),
    Case("sgm-eval", "config", "collision.radii_mm=[]", "collision.radii_mm must be a non-empty list", "no collision radius"),
    Case("sgm-eval", "config", "collision.workers=0", "collision.workers must be >= 1", "no counting thread"),
    Case("sgm-eval", "config", "references.rows=[walk]", "references.rows", "an unknown reference row"),
    Case("sgm-eval", "config", "+num_sample=3", "num_sample is not a config key (did you mean num_samples?)", "a typo added with +"),
    Case("sgm-eval", "config", "quality.bone_radius_m=-1", "quality.bone_radius_m must be >= 0", "a negative capsule radius"),
    Case("sgm-eval", "config", "quality.skating_speed_m_s=nan", "quality.skating_speed_m_s: expected a finite number, got nan", "NaN threshold (was: a metric reading 0.000)"),
    Case("sgm-eval", "config", "bootstrap.level=inf", "bootstrap.level: expected a finite number, got inf", "an infinite interval level"),
    Case("sgm-eval", "config", "task=train_erd erd.lengths=[16,128]", "erd.lengths[1]=128: an ERD is trained on clips of 2 to 64 frames", "ERD clips longer than a window (was: a late error naming no key)"),
    Case("sgm-eval", "checkpoint", "ckpt={cwd}/none.ckpt", "ckpt=", "a checkpoint that does not exist"),
    Case("sgm-eval", "checkpoint", "ckpt={junk}", "is not a loadable SGM checkpoint", "a checkpoint of random bytes"),
    Case("sgm-eval", "checkpoint", "ckpt={evil_pickle}", "is not a loadable SGM checkpoint", "a malicious pickle renamed .ckpt"),
    Case("sgm-eval", "checkpoint", "ckpt={evil_ckpt}", "is not a loadable SGM checkpoint", "a torch.save file holding a malicious object"),
    Case("sgm-eval", "checkpoint", "ckpt={erd}", "is not a loadable SGM checkpoint", "an ERD bundle given as the checkpoint"),
    Case("sgm-eval", "data file", "erd.path={junk}", "not a readable ERD bundle", "an ERD bundle of random bytes"),
    Case("sgm-eval", "corrupted file", "ckpt={corrupt_ckpt}", "corrupt.ckpt: corrupted (its record", "a checkpoint with 64 KB overwritten (was: evaluated)"),
    Case("sgm-eval", "corrupted file", "ckpt={truncated_ckpt}", "truncated or corrupted", "a truncated checkpoint"),
    Case("sgm-eval", "corrupted file", "erd.path={corrupt_erd}", "corrupt_erd.pt: not a readable ERD bundle, corrupted (its record", "an ERD bundle with bytes overwritten (was: used)"),
    Case("sgm-eval", "data file", "erd.path={evil_ckpt}", "not a readable ERD bundle", "a malicious ERD bundle"),
    Case("sgm-eval", "data file", "data.root={cwd}/nope", "does not exist", "a data root that does not exist"),
    Case("sgm-eval", "disk", "out={file}/eval", "out=", "an out folder that cannot be created"),
    # ---- sgm-sweep / sgm-report --------------------------------------------------------------------
    Case("sgm-sweep", "sweep file", "{cwd}/missing.yaml", "missing.yaml does not exist", "a sweep file that does not exist"),
    Case("sgm-sweep", "sweep file", "{sweep_yaml_error}", "not valid YAML", "a sweep file that is not YAML"),
    Case("sgm-sweep", "sweep file", "{sweep} trails=3", "trails is not a config key", "a misspelt sweep key (taken as a train override)"),
    Case("sgm-sweep", "sweep file", "{sweep} objective.metric=test/fid_avg", "objective.metric='test/fid_avg' is not a metric this evaluation produces (did you mean test/fid_ave?)", "a misspelt objective metric (before any trial)"),
    Case("sgm-sweep", "sweep file", "{sweep} objective.metric=test_view/fid_ave", "objective.metric='test_view/fid_ave' is not a metric", "an objective on a split the evaluation leaves out"),
    Case("sgm-sweep", "sweep file", "{sweep_constraint}", "objective.constraints[0].metric='test/nc_avg'", "a misspelt constraint metric"),
    Case("sgm-sweep", "sweep file", "{sweep} eval.max_windows=0", "eval.max_windows must be >= 1", "an eval key out of range"),
    Case("sgm-sweep", "sweep file", "{sweep_nan}", "space.model.alpha.low: expected a finite number, got nan", "a search-space bound of NaN"),
    Case("sgm-sweep", "sweep file", "{sweep} eval.num_sample=2", "eval.num_sample is not a config key", "an unknown eval key"),
    Case("sgm-sweep", "sweep file", "{sweep_grid_typo}", "model.alpah is not a config key", "a grid over a misspelt key"),
    Case("sgm-sweep", "sweep file", "{sweep_grid_type}", "model.alpha: expected a float, got 'abc'", "a grid value of the wrong type"),
    Case("sgm-sweep", "sweep file", "{sweep} data.batch_size=abc", "data.batch_size: expected an integer", "a train override of the wrong type"),
    Case("sgm-sweep", "sweep file", "{sweep} protocol=gpu", "protocol='gpu' is not one of", "an unknown protocol"),
    Case("sgm-sweep", "sweep file", "{sweep} max_trials", "give max_trials=<value>", "a driver word without a value"),
    Case("sgm-sweep", "storage", "{sweep} storage=postgres://nohost", "storage=postgres://nohost is not a usable Optuna storage URL", "an invalid storage URL"),
    Case("sgm-sweep", "storage", "{sweep} storage=sqlite:///{cwd}/no/such/dir/study.db", "the folder", "a SQLite storage in a missing folder"),
    Case("sgm-report", "storage", "{sweep}", "no study database", "a report before any trial"),
    Case("sgm-report", "storage", "{sweep} storage=postgres://nohost", "is not a usable Optuna storage URL", "an invalid storage URL"),
    Case("sgm-report", "storage", "{sweep_other_study}", "no study 'other'", "a study name the database lacks"),
    Case("sgm-report", "sweep file", "{cwd}/missing.yaml", "does not exist", "a sweep file that does not exist"),
]


def _mains():
    from sgm.cli import data, eval, sweep, train

    return {"sgm-data": data.main, "sgm-train": train.main, "sgm-eval": eval.main, "sgm-sweep": sweep.main,
            "sgm-report": sweep.report_main}


class Payload:
    """Unpickling this creates the marker file: it exists iff code from the file ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def env(tiny_synth, tiny_erd, tmp_path_factory):
    """The files the cases name: a trained tiny checkpoint (ablation md), broken and malicious
    files, a truncated copy of the tiny benchmark, GTA-IM raw folders and sweep files."""
    from gta_fixture import make_gta_im_sequence

    from sgm.config import compose
    from sgm.training.train import make_datamodule, make_module

    root = tmp_path_factory.mktemp("bad_inputs")
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    cfg = compose("train", [f"data.root={tiny_synth}", *SMALL, "ablation=md"])
    dm = make_datamodule(cfg)
    module = make_module(cfg, dm, None)
    # what Lightning's save_checkpoint writes that load_from_checkpoint reads (no training needed)
    run = root / "run"
    (run / "checkpoints").mkdir(parents=True)
    ckpt = run / "checkpoints" / "final.ckpt"
    import lightning

    state = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
             "pytorch-lightning_version": lightning.__version__, "epoch": 0, "global_step": 0}
    module.on_save_checkpoint(state)
    torch.save(state, ckpt)
    (run / "result.json").write_text(json.dumps({"run_dir": str(run), "ablation": "md"}))
    res = {"checkpoint": ckpt}
    marker = root / "marker_code_ran"
    p = {"data": tiny_synth, "erd": tiny_erd, "ckpt": res["checkpoint"], "run": root / "run", "marker": marker}
    (root / "junk.bin").write_bytes(os.urandom(4096))
    p["junk"] = root / "junk.bin"
    (root / "evil.ckpt").write_bytes(pickle.dumps({"state_dict": Payload(marker)}))
    p["evil_pickle"] = root / "evil.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1)}, "payload": Payload(marker)}, root / "evil_torch.ckpt")
    p["evil_ckpt"] = root / "evil_torch.ckpt"
    corrupt = root / "corrupt.ckpt"
    shutil.copyfile(ckpt, corrupt)
    data = bytearray(corrupt.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 65536] = bytes(255 - b for b in data[mid:mid + 65536])  # 64 KB inside a weight record
    corrupt.write_bytes(bytes(data))
    p["corrupt_ckpt"] = corrupt
    (root / "truncated.ckpt").write_bytes(Path(ckpt).read_bytes()[:len(data) // 3])
    p["truncated_ckpt"] = root / "truncated.ckpt"
    erd = bytearray(Path(tiny_erd).read_bytes())
    erd[len(erd) // 2:len(erd) // 2 + 4096] = bytes(4096)
    (root / "corrupt_erd.pt").write_bytes(bytes(erd))
    p["corrupt_erd"] = root / "corrupt_erd.pt"
    (root / "a_file.txt").write_text("not a folder")
    p["file"] = root / "a_file.txt"
    (root / "empty").mkdir()
    p["empty"] = root / "empty"
    (root / "mine").mkdir()
    (root / "mine" / "thesis.tex").write_text("keep me")
    p["folder"] = root / "mine"
    bad = root / "bad_index"
    bad.mkdir()
    (bad / "index.json").write_text("{not json")
    p["bad_index"] = bad
    trunc = root / "truncated"
    shutil.copytree(tiny_synth, trunc)
    first = json.loads((trunc / "index.json").read_text())["sequences"][0]["file"]
    f = trunc / first if (trunc / first).is_file() else trunc / "sequences" / first
    f.write_bytes(f.read_bytes()[:2000])
    p["truncated"] = trunc
    make_gta_im_sequence(root / "gta_raw", num_frames=70)
    p["gta_raw"] = root / "gta_raw"
    make_gta_im_sequence(root / "gta_evil", num_frames=70)
    (next((root / "gta_evil").iterdir()) / "info_frames.pickle").write_bytes(pickle.dumps([Payload(marker)]))
    p["gta_evil"] = root / "gta_evil"

    spec = {"name": "bad", "base": [f"data.root={tiny_synth}", *SMALL, "max_batches=1", "sample_sheet=false"],
            "grid": {"ablation": ["m"]}, "objective": {"metric": "test/fid_ave"},
            "eval": {"splits": ["test"], "max_windows": 4, "erd.path": str(tiny_erd)},
            "dir": str(root / "sweep_dir")}

    def sweep_file(fname, **edit):
        s = json.loads(json.dumps(spec))
        s.update(edit)
        path = root / f"{fname}.yaml"
        path.write_text(yaml.safe_dump(s, sort_keys=False))
        return path

    p["sweep"] = sweep_file("sweep")
    p["sweep_constraint"] = sweep_file("constraint", objective={"metric": "test/fid_ave", "constraints": [
        {"metric": "test/nc_avg", "min": 0.5}]})
    p["sweep_grid_typo"] = sweep_file("grid_typo", grid={"model.alpah": [0.1]})
    p["sweep_nan"] = sweep_file("nan", grid=None, space={"model.alpha": {"type": "float", "low": float("nan"), "high": 0.1}})
    p["sweep_grid_type"] = sweep_file("grid_type", grid={"model.alpha": ["abc"]})
    (root / "yaml_error.yaml").write_text("name: x\nbase: [a=1\n")
    p["sweep_yaml_error"] = root / "yaml_error.yaml"
    import optuna

    other_dir = root / "other_dir"
    other_dir.mkdir()
    optuna.create_study(study_name="something_else", storage=f"sqlite:///{other_dir}/study.db")
    p["sweep_other_study"] = sweep_file("other", name="other", dir=str(other_dir))
    return p


def _snapshot(*roots: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for r in roots:
        for f in Path(r).rglob("*"):
            st = f.stat()
            out[str(f)] = (st.st_size, st.st_mtime_ns) if f.is_file() else (-1, 0)
    return out


def _run_in_process(prog: str, argv: list[str], cwd: Path) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    old = Path.cwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                _mains()[prog](argv)
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
    finally:
        os.chdir(old)
    return code, err.getvalue()


def _argv(case: Case, env: dict, cwd: Path) -> list[str]:
    text = (BASES[case.prog] + " " if case.base else "") + case.args
    return text.format(cwd=cwd, **env).split()


def _check(case: Case, code: int, stderr: str) -> None:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert code == 2, f"exit {code}, stderr:\n{stderr}"
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1, f"{len(lines)} lines:\n{stderr}"
    assert lines[0].startswith(f"{case.prog}: error: "), lines[0]
    assert case.names in lines[0], f"{case.names!r} not in {lines[0]!r}"


@pytest.mark.parametrize("case", CASES, ids=[f"{c.prog}-{i:02d}" for i, c in enumerate(CASES)])
def test_bad_input(case, env, tmp_path):
    if case.args == "trainer=gpu" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    watched = [cwd, env["data"], Path(env["erd"]).parent, Path(env["sweep"]).parent]
    before = _snapshot(*watched)
    code, stderr = _run_in_process(case.prog, _argv(case, env, cwd), cwd)
    _check(case, code, stderr)
    assert not env["marker"].exists(), "code from a file ran"
    after = _snapshot(*watched)
    assert after == before, f"written or changed: {sorted(set(after) ^ set(before)) or 'modified files'}"


def test_the_catalogue_covers_every_command_and_kind():
    assert len(CASES) >= 60
    assert {c.prog for c in CASES} == {"sgm-data", "sgm-train", "sgm-eval", "sgm-sweep", "sgm-report"}
    assert {c.kind for c in CASES} == {"config", "data file", "raw dataset", "checkpoint", "sweep file", "storage",
                                       "disk", "corrupted file"}


def test_docs_table_is_the_catalogue():
    from test_nothing_lost import SAFETY
    from test_study_security import PROBES

    sys.path.insert(0, str(REPO / "docs"))
    try:
        from bad_inputs_table import document
    finally:
        sys.path.pop(0)
    assert (REPO / "docs" / "bad_inputs.md").read_text() == document(CASES, PROBES, SAFETY), \
        "docs/bad_inputs.md is stale: run python docs/bad_inputs_table.py > docs/bad_inputs.md"


@pytest.mark.parametrize("prog, module, args, names", [
    ("sgm-train", "sgm.cli.train", ["model.alpha=abc"], "model.alpha: expected a float, got 'abc'"),
    ("sgm-train", "sgm.cli.train", ["+model.alpah=0.1"], "model.alpah is not a config key"),
    ("sgm-eval", "sgm.cli.eval", ["ckpt={junk}", "data.root={data}"], "is not a loadable SGM checkpoint"),
    ("sgm-data", "sgm.cli.data", ["out={folder}", "overwrite=true"], "is not a processed dataset"),
    ("sgm-sweep", "sgm.cli.sweep", ["{file}.yaml"], "a_file.txt.yaml does not exist"),
])
def test_console_path(prog, module, args, names, env, tmp_path):
    """The same through a real process (Hydra's own error handling and logging set up)."""
    before = _snapshot(tmp_path, env["folder"])
    envvars = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-m", module, *[a.format(**env) for a in args]], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600, env=envvars)
    _check(Case(prog, "", "", names, ""), p.returncode, p.stderr)
    assert _snapshot(tmp_path, env["folder"]) == before and not env["marker"].exists()
