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
from sgm.training.init_from import InitFromError, init_from_checkpoint
from sgm.skeleton import GTA19, PROX16
from sgm.training.train import ConfigError, make_datamodule, make_module, train
from helpers import compose_cfg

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
    import fnmatch
    from pathlib import Path

    from sgm.sweep.driver import train_config, trial_label
    from sgm.sweep.spec import load_sweep

    repo = Path(__file__).resolve().parents[1]

    def size(sw):  # the overrides that fix the model's shapes: both stages must agree on them
        return [o for o in sw.train if o.startswith(("experiment=", "~experiment=", "data.crop_size", "model."))]

    def ckpt(sweep_dir, number, params):
        return f"{sweep_dir}/trials/{trial_label(number, params)}/checkpoints/final.ckpt"

    # tiny and gpu: stage 1 is sweeps/prox_pretrain.yaml under the same protocol
    for p in ("tiny", "gpu"):
        pre = load_sweep(repo / "sweeps" / "prox_pretrain.yaml", [f"protocol={p}"])
        tab = load_sweep(repo / "sweeps" / "prox_tables.yaml", [f"protocol={p}"])
        assert pre.grid == tab.grid and set(tab.grid["ablation"]) >= {"two_stage", "hp_gan", "csgn", "md", "mdp",
                                                                       "mdc", "mdpc"}
        assert size(pre) == size(tab)
        params = {"ablation": "mdp", "seed": 1}
        cfg = train_config(tab, params, tmp_path / p, trial_label(7, params))
        assert cfg.init_from == f"{pre.dir}/trials/t*-mdp-seed1/checkpoints/final.ckpt"
        assert fnmatch.fnmatch(ckpt(pre.dir, 3, params), cfg.init_from)
        assert not fnmatch.fnmatch(ckpt(pre.dir, 3, {"ablation": "mdpc", "seed": 1}), cfg.init_from)
        assert not fnmatch.fnmatch(ckpt(pre.dir, 3, {"ablation": "mdp", "seed": 0}), cfg.init_from)
        assert str(cfg.data.root) == "data/synth_prox_like"

    # cpu: stage 1 is Tables 1 and 2 (the same rows and seeds, the same sizes)
    tab = load_sweep(repo / "sweeps" / "prox_tables.yaml")
    t1 = load_sweep(repo / "sweeps" / "ablation_table1.yaml")
    t2 = load_sweep(repo / "sweeps" / "baselines_table2.yaml")
    assert tab.protocol == t1.protocol == t2.protocol == "cpu" and size(tab) == size(t1) == size(t2)
    for params in tab.grid_points():
        home = t1 if params["ablation"] in t1.grid["ablation"] else t2
        assert params["ablation"] in home.grid["ablation"] and params["seed"] in home.grid["seed"]
        cfg = train_config(tab, params, tmp_path / "cpu", trial_label(0, params))
        assert fnmatch.fnmatch(ckpt(home.dir, 12, params), cfg.init_from), (params, cfg.init_from)
        assert not fnmatch.fnmatch(ckpt(home.dir, 12, {**params, "seed": params["seed"] + 1}), cfg.init_from)
        assert not fnmatch.fnmatch(ckpt(tab.dir, 12, params), cfg.init_from)  # never its own trials


def test_init_from_glob_must_match_one_file(pretrained, tmp_path):
    from sgm.training.init_from import resolve

    assert resolve(pretrained) == __import__("pathlib").Path(pretrained)
    pattern = str(pretrained).replace("checkpoints", "check*")
    assert str(resolve(pattern)) == str(pretrained)
    with pytest.raises(InitFromError, match="matches 0 files"):
        resolve(tmp_path / "x*" / "final.ckpt")


# ---- the baselines across joint sets: re-indexing must keep what each shared joint computes -------
def _baseline(kind, js, F):
    from sgm.models.baselines import HPGANGenerator, TwoStageGenerator

    cond = F + 3 * js.num_joints
    if kind == "hp_gan":
        return HPGANGenerator(cond, js, T=6, latent_dim=4, hidden=16, layers=2, embed=8)
    return TwoStageGenerator(cond, js, T=6, latent_dim=4, hidden=16, frame_latent_dim=5, spatial_hidden=12,
                             spatial_layers=2, embed=8)


class _Holder(torch.nn.Module):
    """What init_from_checkpoint needs of a module: ``js`` and the tensors."""

    def __init__(self, js, gen, critic=None):
        super().__init__()
        self.js, self.gen, self.critics = js, gen, torch.nn.ModuleDict({} if critic is None else {"frame": critic})


@pytest.mark.parametrize("kind", ["hp_gan", "two_stage"])
def test_baselines_gta19_to_prox16_keep_every_shared_joint(kind, tmp_path):
    """Source weights that ignore GTA19's three extra joints: after init_from, the PROX16 model
    must compute exactly the source's motion on the 16 shared joints (a block read at the wrong
    place, e.g. the velocity rows of the output taken for a joint, breaks the equality)."""
    from sgm.training.init_from import joint_index
    from sgm.models.critics import FrameCritic

    torch.manual_seed(0)
    F = 7
    idx = joint_index("GTA19", "PROX16")
    extra = [j for j in range(GTA19.num_joints) if j not in idx]
    src = _Holder(GTA19, _baseline(kind, GTA19, F), FrameCritic(GTA19, F, hidden=8, embed=4))
    with torch.no_grad():
        for name, w in src.gen.named_parameters():  # every input column of an extra joint -> 0
            cols = {"cond_embed.0.weight": [F + 3 * j + a for j in extra for a in range(3)],
                    "encoder.weight_ih_l0": [3 * j + a for j in extra for a in range(3)],
                    "cells.0.weight_ih": [3 * j + a for j in extra for a in range(3)]}.get(name)
            if cols:
                w[:, cols] = 0
    path = tmp_path / "src.ckpt"
    torch.save({"state_dict": src.state_dict(), "sgm_state": {"joint_set": "GTA19"}}, path)
    tgt = _Holder(PROX16, _baseline(kind, PROX16, F), FrameCritic(PROX16, F, hidden=8, embed=4))
    report = init_from_checkpoint(tgt, path)
    assert report["remapped"] >= 3 and not report["fresh"]

    init = torch.randn(2, GTA19.num_joints, 3) * 0.3
    init -= init[:, GTA19.root:GTA19.root + 1]
    scene = torch.randn(2, F)
    z = torch.randn(2, 4)
    a = src.gen(torch.cat([scene, init.flatten(1)], 1), init, latent=z)
    b = tgt.gen(torch.cat([scene, init[:, idx].flatten(1)], 1), init[:, idx], latent=z)
    torch.testing.assert_close(b.velocities, a.velocities)
    torch.testing.assert_close(b.poses, a.poses[:, :, idx])
    # the frame critic reads the same pose and initial-pose blocks
    with torch.no_grad():
        w = src.critics["frame"].net[0].weight
        w[:, [3 * j + a for j in extra for a in range(3)]] = 0
        w[:, [3 * GTA19.num_joints + 3 * j + a for j in extra for a in range(3)]] = 0
    torch.save({"state_dict": src.state_dict(), "sgm_state": {"joint_set": "GTA19"}}, path)
    init_from_checkpoint(tgt, path)
    torch.testing.assert_close(tgt.critics["frame"](a.poses[:, :, idx], init[:, idx], scene),
                               src.critics["frame"](a.poses, init, scene))
