"""init_from=<ckpt>: weights only (no code runs), fresh optimisers and counters, the GTA19 ->
PROX16 mapping, one-line errors; and the prox_like synthetic benchmark it fine-tunes on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sgm.data import load_sequence
from sgm.data.synth.build import PRESETS, build_synth, kinect_intrinsics
from sgm.data.synth.kinect import axial_sigma, kinect_depth
from sgm.init_from import InitFromError, init_from_checkpoint
from sgm.skeleton import GTA19, PROX16
from sgm.train import ConfigError, make_datamodule, make_module, train
from test_module import compose_cfg

FAST = ("max_batches=1", "sample_sheet=false", "trainer.limit_val_batches=0", "quick_eval.windows=0",
        "checkpoint_every=null", "data.batch_size=2", "logger=none")


@pytest.fixture(scope="module")
def tiny_prox_like(tmp_path_factory):
    cfg = dataclasses.replace(PRESETS["prox_like"], scenes=3, train_scenes=2, train_seqs_per_view=2,
                              val_seqs_per_view=1, test_seqs_per_view=1, height=90, width=160, legs=(2, 3))
    root = tmp_path_factory.mktemp("prox_like") / "d"
    build_synth(root, preset="prox_like", config=cfg, seed=0, workers=1, progress=False, summary=False)
    return root


@pytest.fixture(scope="module")
def pretrained(tiny_synth, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pre")
    res = train(compose_cfg(tiny_synth, tmp, "ablation=mdpc", *FAST, "max_batches=2"))
    return res["checkpoint"]


# ---- the prox_like preset -----------------------------------------------------------------------
def test_prox_like_has_prox_camera_joints_scenes_and_kinect_depth(tiny_prox_like, tiny_synth):
    import json

    index = json.loads((tiny_prox_like / "index.json").read_text())
    splits = {e["split"] for e in index["sequences"]}
    assert splits == {"train", "val", "test"}  # PROX: 10 train / 2 test scenes, no test_view
    seq = load_sequence(tiny_prox_like / "sequences" / f"{index['sequences'][0]['name']}.npz")
    assert seq.joint_set == "PROX16" and seq.joints_world.shape[1] == 16 and seq.fps == 30.0
    np.testing.assert_allclose(seq.intrinsics, kinect_intrinsics(90, 160))
    assert seq.intrinsics[0, 0] == pytest.approx(1060.53 / 12)
    assert seq.scene_id.startswith("prox_like_scene_")
    holes = (seq.depth == 0).mean()
    assert 0.005 < holes < 0.6 and seq.depth.max() <= 4.5 + 0.1
    # Own scenes: not the tiny/default preset's rooms.
    other = json.loads((tiny_synth / "index.json").read_text())["sequences"][0]
    g = load_sequence(tiny_synth / other["file"]).geometry
    assert not np.array_equal(g.room_size, seq.geometry.room_size)


def test_kinect_depth_noise_range_and_quantisation():
    rng = np.random.default_rng(0)
    z = np.full((200, 200), 3.0)
    z[:, :20] = 6.0  # beyond range
    z[:20, 20:] = 0.3  # too near
    d = kinect_depth(z, rng)
    assert np.all(d[:, :19] == 0) and np.all(d[:19, 21:] == 0)
    ok = d[30:, 30:][d[30:, 30:] > 0]
    assert ok.std() == pytest.approx(axial_sigma(3.0), rel=0.1)  # 1.2 mm + 1.9 mm * 2.6^2 = 14 mm
    assert np.allclose(ok * 8000, np.round(ok * 8000), atol=1e-2)  # 1/8 mm units
    assert 0.003 < (d[30:, 30:] == 0).mean() < 0.2


# ---- init_from ----------------------------------------------------------------------------------
def test_fine_tune_gta19_to_prox16_maps_the_shared_joints(pretrained, tiny_prox_like, tmp_path):
    cfg = compose_cfg(tiny_prox_like, tmp_path, "ablation=mdpc", *FAST)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    module = make_module(cfg, dm, None)
    assert module.js.name == "PROX16"
    report = init_from_checkpoint(module, pretrained)
    assert report["source_joint_set"] == "GTA19" and report["target_joint_set"] == "PROX16"
    assert report["loaded"] > 50 and report["remapped"] > 0 and report["fresh"] == []
    src = torch.load(pretrained, map_location="cpu", weights_only=True)["state_dict"]
    sd = module.state_dict()
    idx = [GTA19.names.index(n) for n in PROX16.names]
    # A scene-encoder weight: copied as it is.
    k = next(k for k in sd if k.startswith("encoder.") and sd[k].ndim == 4)
    assert torch.equal(sd[k], src[k])
    # A per-joint parameter (graph edge weights J x J) and a conditioning input (scene + 3J).
    k = next(k for k in sd if k.endswith("edge_importance") and sd[k].shape == (16, 16))
    assert torch.equal(sd[k], src[k][idx][:, idx])
    k = next(k for k in sd if src.get(k) is not None and sd[k].ndim == 2 and src[k].shape[1] - sd[k].shape[1] == 9)
    F = sd[k].shape[1] - 48
    j3 = [3 * j + c for j in idx for c in range(3)]
    assert torch.equal(sd[k], src[k][:, list(range(F)) + [F + i for i in j3]])
    # The graph structure is PROX16's own, not a slice of GTA19's.
    k = next(k for k in sd if k.endswith(".adj") and sd[k].shape == (16, 16))
    assert not torch.equal(sd[k], src[k][idx][:, idx])


def test_init_from_trains_with_fresh_counters(pretrained, tiny_prox_like, tmp_path):
    res = train(compose_cfg(tiny_prox_like, tmp_path, "ablation=mdpc", *FAST, f"init_from={pretrained}"))
    assert res["batches_seen"] == 1  # the source ran 2 batches: counters start at 0
    assert res["init_from"]["remapped"] > 0
    ck = torch.load(res["checkpoint"], map_location="cpu", weights_only=True)
    pre = torch.load(pretrained, map_location="cpu", weights_only=True)
    assert pre["sgm_state"]["batches_seen"] == 2 and ck["sgm_state"]["batches_seen"] == 1
    assert 0 < ck["global_step"] and 2 * ck["global_step"] == pre["global_step"]  # optimiser steps restart
    # Fresh optimisers: their state holds only this run's steps (Adam's step count).
    steps = [s["step"] for o in ck["optimizer_states"] for s in o["state"].values()]
    pre_steps = [s["step"] for o in pre["optimizer_states"] for s in o["state"].values()]
    assert max(float(x) for x in steps) * 2 == max(float(x) for x in pre_steps)


def test_new_critics_start_fresh(tiny_synth, tmp_path):
    md = train(compose_cfg(tiny_synth, tmp_path / "a", "ablation=md", *FAST))["checkpoint"]
    cfg = compose_cfg(tiny_synth, tmp_path / "b", "ablation=mdpc", *FAST)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    report = init_from_checkpoint(make_module(cfg, dm, None), md)
    assert report["fresh"] and all(k.startswith(("critics.proj", "critics.context")) for k in report["fresh"])


def test_a_malicious_init_checkpoint_runs_no_code(tiny_synth, tmp_path):
    import pickle

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "sgm_state": {}, "payload": Evil()}, bad)
    raw = tmp_path / "raw.ckpt"
    raw.write_bytes(pickle.dumps(Evil()))
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=md", *FAST)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    module = make_module(cfg, dm, None)
    for p in (bad, raw):
        with pytest.raises(InitFromError, match="not a loadable SGM checkpoint") as e:
            init_from_checkpoint(module, p)
        assert "\n" not in str(e.value)
    assert not marker.exists()
    with pytest.raises(ConfigError, match="not both"):
        train(compose_cfg(tiny_synth, tmp_path, "ablation=md", *FAST, f"init_from={bad}", "ckpt_path=x"))
    assert not marker.exists()


def test_shape_and_joint_set_mismatches_are_one_line(pretrained, tiny_synth, tiny_prox_like, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", *FAST, "model.hidden=24")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    with pytest.raises(InitFromError, match=r"tensor '.*' has shape .* \(the model configs differ\)") as e:
        init_from_checkpoint(make_module(cfg, dm, None), pretrained)
    assert "\n" not in str(e.value)
    # PROX16 -> GTA19: the checkpoint lacks GTA19 joints.
    prox = train(compose_cfg(tiny_prox_like, tmp_path / "p", "ablation=mdpc", *FAST))["checkpoint"]
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", *FAST)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    with pytest.raises(InitFromError, match=r"joint set PROX16 lacks joints \['right_clavicle'"):
        init_from_checkpoint(make_module(cfg, dm, None), prox)
    with pytest.raises(InitFromError, match="does not exist"):
        init_from_checkpoint(make_module(cfg, dm, None), tmp_path / "nope.ckpt")


def test_prox_sweeps_point_each_row_at_its_pretraining(tmp_path):
    from pathlib import Path

    from sgm.sweep.driver import train_config, trial_label
    from sgm.sweep.spec import load_sweep

    repo = Path(__file__).resolve().parents[1]
    pre = load_sweep(repo / "sweeps" / "prox_pretrain.yaml")
    tab = load_sweep(repo / "sweeps" / "prox_tables.yaml")
    assert pre.grid == tab.grid and set(tab.grid["ablation"]) >= {"csgn", "m", "md", "mdp", "mdc", "mdpc"}
    params = {"ablation": "mdp", "seed": 0}
    label = trial_label(7, params)
    cfg = train_config(tab, params, tmp_path / "run", label)
    # The pattern names the pre-training trial folder of the same row and seed.
    pre_dir = pre.dir / "trials" / trial_label(3, params)
    assert cfg.init_from == f"{pre.dir}/trials/t*-mdp-seed0/checkpoints/final.ckpt"
    import fnmatch

    assert fnmatch.fnmatch(f"{pre_dir}/checkpoints/final.ckpt", cfg.init_from)
    assert not fnmatch.fnmatch(f"{pre.dir}/trials/{trial_label(3, {'ablation': 'mdpc', 'seed': 0})}"
                               "/checkpoints/final.ckpt", cfg.init_from)
    assert str(cfg.data.root) == "data/synth_prox_like"
    # Both stages use the same model sizes in every protocol (else init_from would refuse).
    for p in ("cpu", "tiny", "gpu"):
        a = load_sweep(repo / "sweeps" / "prox_pretrain.yaml", [f"protocol={p}"])
        b = load_sweep(repo / "sweeps" / "prox_tables.yaml", [f"protocol={p}"])
        size = [o for o in a.train if o.startswith(("experiment=", "data.crop_size", "model."))]
        assert size == [o for o in b.train if o.startswith(("experiment=", "data.crop_size", "model."))]


def test_init_from_glob_must_match_one_file(pretrained, tmp_path):
    from sgm.init_from import resolve

    assert resolve(pretrained) == __import__("pathlib").Path(pretrained)
    pattern = str(pretrained).replace("checkpoints", "check*")
    assert str(resolve(pattern)) == str(pretrained)
    with pytest.raises(InitFromError, match="matches 0 files"):
        resolve(tmp_path / "x*" / "final.ckpt")
