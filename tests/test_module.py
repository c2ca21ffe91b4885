"""SGMModule and train(cfg): every ablation row runs, gradients go where they should, resume is exact."""

import subprocess
import sys
import time

import lightning as L
import pytest
import torch

from sgm.training.train import ConfigError, make_datamodule, make_module, train, validate_config
from helpers import SMALL, _Recorder, compose_cfg, record_gan_steps


@pytest.mark.parametrize("ablation", ["csgn", "csgn_split", "m", "md", "mdp", "mdc", "mdpc"])
def test_fast_dev_run_every_ablation(tiny_synth, tmp_path, ablation):
    cfg = compose_cfg(tiny_synth, tmp_path, f"ablation={ablation}", "debug=fdr", "data.batch_size=2")
    result = train(cfg)
    assert result["batches_seen"] == 1


def test_transposed_upsampling_option_and_max_batches(tiny_synth, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=csgn", "model.upsample=transpose", "max_batches=3",
                      "trainer.limit_val_batches=0", "sample_sheet=false")
    result = train(cfg)
    assert result["batches_seen"] == 3  # stopped by max_batches, not by the epoch's 100+ batches
    with pytest.raises(ConfigError, match="max_batches must be >= 1"):
        validate_config(compose_cfg(tiny_synth, tmp_path, "max_batches=0"))


def test_critics_exist_only_when_enabled(tiny_synth, tmp_path):
    for ab, critics, depth in [("csgn", {"motion"}, False), ("csgn_split", {"traj", "pose"}, False),
                               ("md", {"traj", "pose"}, True),
                               ("mdp", {"traj", "pose", "proj"}, True), ("mdpc", {"traj", "pose", "proj", "context"}, True)]:
        cfg = compose_cfg(tiny_synth, tmp_path, f"ablation={ab}")
        dm = make_datamodule(cfg)
        m = make_module(cfg, dm, None)
        assert set(m.critics) == critics
        assert (m.encoder.depth_decoder is not None) == depth
        one = ab.startswith("csgn")
        assert hasattr(m, "joint_gen") == one and hasattr(m, "traj_gen") == (not one)


def _fit_recorded(root, tmp_path, steps: int, *overrides):
    """A module trained for ``steps`` optimiser steps with its GAN steps recorded (_Recorder.log).
    Random output heads: zero-initialised ones (the default) pass no gradient beyond themselves
    in the first generator step, by design."""
    cfg = compose_cfg(root, tmp_path, "trainer.limit_val_batches=0", "model.zero_out=false", *overrides)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    module = make_module(cfg, dm, None)
    record_gan_steps(module)
    trainer = L.Trainer(logger=False, enable_checkpointing=False, max_steps=steps, limit_val_batches=0,
                        enable_progress_bar=False, accelerator="cpu")
    trainer.fit(module, datamodule=dm)
    return module


@pytest.mark.parametrize("ablation", ["m", "mdpc"])
def test_critic_steps_touch_only_critics_and_generator_steps_never_critics(tiny_synth, tmp_path, ablation):
    module = _fit_recorded(tiny_synth, tmp_path, 3, f"ablation={ablation}", "model.optim.n_critic=2")
    assert [t for t, _ in _Recorder.log] == ["d", "d", "g"]  # n_critic critic steps, then the generator
    critic_names = {n for n, _ in module.named_parameters() if n.startswith("critics.")}
    for tag, changed in _Recorder.log:
        if tag == "d":
            assert changed and changed <= critic_names
        else:
            assert changed and not changed & critic_names
            assert any(n.startswith("encoder.trunk") for n in changed)
            if ablation == "mdpc":
                assert any(n.startswith("encoder.depth_decoder") for n in changed)


@pytest.mark.parametrize("ablation", ["m", "mdpc"])
def test_critic_warmup_trains_the_critics_alone_first(tiny_synth, tmp_path, ablation):
    """optim.critic_warmup=2: two batches in which no generator weight moves (with D the encoder
    takes its berHu step, without D no generator-side step at all), then the usual GAN batches."""
    warm = ["d", "g", "d", "g"] if ablation == "mdpc" else ["d", "d"]
    expected = warm + ["d", "g", "d", "g"]  # two warm-up batches, then two GAN batches
    module = _fit_recorded(tiny_synth, tmp_path, len(expected), f"ablation={ablation}", "model.optim.n_critic=1",
                           "model.optim.critic_warmup=2")
    assert [t for t, _ in _Recorder.log] == expected and module.batches_seen == 4
    generators = {n for n, _ in module.named_parameters() if n.startswith(("traj_gen.", "pose_gen."))}
    for i, (tag, changed) in enumerate(_Recorder.log):
        if tag == "g" and i < len(warm):  # berHu alone: the encoder's trunk and depth decoder
            assert changed and all(n.startswith("encoder.") for n in changed)
            assert any(n.startswith("encoder.depth_decoder") for n in changed)
        elif tag == "g":
            assert changed & generators


def test_depth_head_gets_gradient_only_from_berhu_with_d(tiny_synth, tmp_path):
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None)
    batch = next(iter(dm.train_dataloader()))
    enc = m.encoder(batch["rgb"])
    ctx = m._context(batch, enc.feature.detach(), enc.depth.detach())
    logs = {}
    m.hparams.loss["berhu_weight"] = 0.0
    m.generator_objective(batch, enc, ctx, logs).backward()
    head = [p.grad for p in m.encoder.depth_decoder.head.parameters()]
    assert all(g is None or float(g.abs().sum()) == 0.0 for g in head), "critics must not train the depth head"
    m.zero_grad()
    m.hparams.loss["berhu_weight"] = 1.0
    enc = m.encoder(batch["rgb"])
    m.generator_objective(batch, enc, ctx, logs).backward()
    assert any(g is not None and float(g.abs().sum()) > 0 for g in (p.grad for p in m.encoder.depth_decoder.parameters()))


def _fit(cfg):
    return train(cfg)


#: The runs the resume / extension tests compare: mdpc, one critic step, no validation or sample sheet
SHORT_RUN = ["ablation=mdpc", "trainer.limit_val_batches=0", "sample_sheet=false", "model.optim.n_critic=1"]


def _assert_same_weights(path_a, path_b):
    """The two checkpoints' state dicts are equal bit for bit (checkpoints these tests wrote)."""
    a = torch.load(path_a, weights_only=False)["state_dict"]
    b = torch.load(path_b, weights_only=False)["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_resume_equals_uninterrupted(tiny_synth, tmp_path):
    """N batches, checkpoint, resume for M more == N + M uninterrupted (same seed, CPU)."""
    common = ["ablation=mdpc", "trainer.limit_train_batches=2", "trainer.limit_val_batches=0",
              "sample_sheet=false", "model.optim.n_critic=1"]
    full = train(compose_cfg(tiny_synth, tmp_path / "a", *common, "trainer.max_epochs=2"))
    first = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "trainer.max_epochs=1"))
    resumed = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "trainer.max_epochs=2",
                                f"ckpt_path={tmp_path}/b/run/checkpoints/last.ckpt"))
    assert full["batches_seen"] == 4 and first["batches_seen"] == 2 and resumed["batches_seen"] == 4
    _assert_same_weights(full["checkpoint"], resumed["checkpoint"])


def test_extending_a_finished_run_equals_the_longer_run(tiny_synth, tmp_path):
    """A run stopped by max_batches mid-epoch, resumed from last.ckpt with max_batches raised ==
    the longer run from scratch: the extension continues the stopped epoch's windows (before the
    fix it began a new epoch, other windows: round 13 of docs/results/scene_probes.md)."""
    common = SHORT_RUN
    full = train(compose_cfg(tiny_synth, tmp_path / "a", *common, "max_batches=4"))
    first = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=2"))
    ck = torch.load(first["checkpoint"], weights_only=False)
    assert ck["loops"]["fit_loop"]["epoch_progress"]["current"]["completed"] == 0  # mid-epoch, as at the batch's end
    resumed = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=4", "ckpt_path=last"))
    assert full["batches_seen"] == 4 and first["batches_seen"] == 2 and resumed["batches_seen"] == 4
    _assert_same_weights(full["checkpoint"], resumed["checkpoint"])


def test_extending_a_run_stopped_by_max_time_equals_the_longer_run(tiny_synth, tmp_path):
    """The main job stops on trainer.max_time: Lightning's Timer, a callback that runs after ours.
    Its final.ckpt too is the stop batch's state, so that a raised budget continues the epoch."""
    common = SHORT_RUN
    full = train(compose_cfg(tiny_synth, tmp_path / "a", *common, "max_batches=3"))

    class SlowFirstBatch(L.Callback):  # the first batch outlasts the 1 s budget; the Timer checks after us
        def on_train_batch_end(self, trainer, pl_module, *args):
            if pl_module.batches_seen == 1:
                time.sleep(1.1)

    first = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "trainer.max_time=00:00:00:01"),
                  callbacks=[SlowFirstBatch()])
    assert first["batches_seen"] == 1
    ck = torch.load(first["checkpoint"], weights_only=False)
    assert ck["loops"]["fit_loop"]["epoch_progress"]["current"]["completed"] == 0
    resumed = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=3", "trainer.max_time=null",
                                "ckpt_path=last"))
    assert resumed["batches_seen"] == 3
    _assert_same_weights(full["checkpoint"], resumed["checkpoint"])


#: the clearance hinge on the path, within reach of every joint (5 m), for the body-frames switch
_HINGE = ["model.scene_terms.clearance_weight=1", "model.scene_terms.margin=5", "model.scene_terms.clearance_moves=path"]


@pytest.mark.parametrize("base, scheduled, resumed", [
    # round 14's P_divpath10: the mode-seeking term moved from the motion to the path alone
    ([], ["model.loss.path_diversity_weight=1", "model.weight_schedules.diversity=[[1,1.0],[2,0.0]]",
          "model.weight_schedules.path_diversity=[[1,0.0],[2,1.0]]"],
     ["model.loss.diversity_weight=0", "model.loss.path_diversity_weight=1"]),
    # round 16's B_body8: the first frames' hinge moves the body from then on
    (_HINGE, ["model.scene_terms.clearance_body_frames=8", "model.weight_schedules.clearance_body=[[1,0.0],[2,1.0]]"],
     ["model.scene_terms.clearance_body_frames=8"]),
    # round 18's E_swa1200: the EMA copy restarts after batch 2 (a resume at that batch restarts it on loading)
    ([], ["model.ema.start=2", "model.ema.warmup=2"], ["model.ema.start=2", "model.ema.warmup=2"]),
], ids=["path_diversity", "clearance_body", "ema_start"])
def test_switching_a_term_by_schedule_equals_switching_it_on_resume(tiny_synth, tmp_path, base, scheduled, resumed):
    """The scene probes resumed a run at batch 800 with a term switched (rounds 14 and 16); the
    recipe writes each switch as schedules, which must give the same run: a term at weight 0 stays
    out of the graph, and no body frames route the hinge as clearance_body_frames=0 does. The same
    for an EMA restart resumed at its batch (the copy of the first batches, with the default
    warm-up, is discarded)."""
    common = [*SHORT_RUN, *base]
    full = train(compose_cfg(tiny_synth, tmp_path / "a", *common, "max_batches=4", *scheduled))
    train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=2"))
    switched = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=4", "ckpt_path=last", *resumed))
    _assert_same_weights(full["checkpoint"], switched["checkpoint"])
    unswitched = train(compose_cfg(tiny_synth, tmp_path / "c", *common, "max_batches=4"))
    with pytest.raises(AssertionError):  # and the switch changed the run
        _assert_same_weights(full["checkpoint"], unswitched["checkpoint"])


def test_sample_shapes_and_diversity(tiny_synth, tmp_path):
    # random output heads: the zero-initialised default starts every sample as the same standing pose
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", "model.zero_out=false")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None).eval()
    batch = next(iter(dm.train_dataloader()))
    out = m.sample(batch, num_samples=3, seed=0)
    B, J = batch["rgb"].shape[0], dm.num_joints
    assert out["motion"].shape == (B, 3, 64, J, 3) and out["traj"].shape == (B, 3, 64, 3)
    root = out["motion"][:, :, :, m.js.root]
    torch.testing.assert_close(root, batch["start_root"][:, None, None] + out["traj"])
    assert (out["motion"][:, 0] - out["motion"][:, 1]).abs().max() > 1e-4, "samples differ"
    again = m.sample(batch, num_samples=3, seed=0)
    torch.testing.assert_close(out["motion"], again["motion"])


@pytest.mark.parametrize("overrides, needle", [
    (["model.alpha=0"], "model.alpha"),
    (["model.alpha=-1"], "model.alpha"),
    (["model.sigma_min=0"], "model.sigma_min"),
    (["model.sigma_min=5", "model.sigma_max=1"], "larger than model.sigma_max"),
    (["model.K=3"], "model.T0 * 2^model.K"),
    (["data.window_length=60"], "data.window_length"),
    (["ablation.depth=false"], "ablation.context=true needs ablation.depth=true"),
    (["data.crop_px=500"], "data.crop_px=500"),
    (["model.context.crop_size=64"], "model.context.crop_size"),
    (["model.weight_schedules.path_diversity=[[0,1.0]]"], "scales model.loss.path_diversity_weight, which is 0"),
    (["model.scene_terms.clearance_moves=body"], "model.scene_terms.clearance_moves: expected all or path"),
])
def test_config_validation(tiny_synth, tmp_path, overrides, needle):
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", *overrides)
    with pytest.raises(ConfigError, match=needle.replace("^", r"\^").replace("*", r"\*")):
        validate_config(cfg)


def test_data_root_errors(tmp_path):
    cfg = compose_cfg(tmp_path / "missing", tmp_path)
    with pytest.raises(ConfigError, match="does not exist"):
        validate_config(cfg)
    (tmp_path / "empty").mkdir()
    cfg = compose_cfg(tmp_path / "empty", tmp_path)
    with pytest.raises(ConfigError, match="index.json"):
        validate_config(cfg)


@pytest.mark.parametrize("args, needle", [
    (["ablation=mdx"], "ablation='mdx' is not a known ablation option; choose one of csgn, csgn_split, deterministic, "
                       "hp_gan, m, md, mdc, mdp, mdpc, two_stage"),
    (["data=prox"], "data='prox' is not a known data option"),
    (["model.alpha=0", "data.root=/nonexistent"], "model.alpha must be > 0"),
    (["data.root=/nonexistent"], "data.root=/nonexistent does not exist"),
])
def test_cli_one_line_errors(tmp_path, args, needle):
    p = subprocess.run([sys.executable, "-m", "sgm.cli.train", *args, "logger=none", f"run_dir={tmp_path}/r"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr


def test_divergence_stops_with_saved_state(tiny_synth, tmp_path, monkeypatch):
    import sgm.training.module as mod
    from sgm.training.module import DivergenceError

    # a NaN in the config is refused before training (model.loss.gp_weight=nan): diverge in the loss itself
    monkeypatch.setattr(mod, "critic_loss", lambda real, fake, drift=0.0: (real.mean() - fake.mean()) * float("nan"))
    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "trainer.max_steps=6", "trainer.limit_val_batches=0",
                      "sample_sheet=false")
    with pytest.raises(DivergenceError, match="non-finite critic_loss.*saved to"):
        train(cfg)
    assert (tmp_path / "run" / "diverged.ckpt").is_file()


@pytest.mark.slow
def test_ddp_two_cpu_processes_gloo(tiny_synth, tmp_path):
    """The multi-process path: 2 ranks with gloo on CPU, through the CLI (Lightning re-launches it)."""
    run = tmp_path / "ddp"
    p = subprocess.run(
        [sys.executable, "-m", "sgm.cli.train", f"data.root={tiny_synth}", f"run_dir={run}", "trainer=ddp_cpu",
         "ablation=mdpc", "trainer.max_steps=4", "trainer.limit_val_batches=0", "sample_sheet=false",
         "model.optim.n_critic=1", *SMALL[:-1]],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert (run / "checkpoints" / "final.ckpt").is_file()
    ck = torch.load(run / "checkpoints" / "final.ckpt", weights_only=False)
    # max_steps counts optimizer steps: (n_critic + 1) per batch -> 2 batches per rank
    assert ck["sgm_state"]["batches_seen"] == 2


class RecordValidation(L.Callback):
    """Writes each rank's logged validation statistics to <dir>/rank<r>.json (after the module's
    epoch-end hook has logged them)."""

    def __init__(self, out):
        self.out = str(out)

    def on_validation_end(self, trainer, pl_module):
        import json
        from pathlib import Path

        vals = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
        Path(self.out, f"rank{trainer.global_rank}.json").write_text(json.dumps(vals))


@pytest.mark.slow
def test_ddp_ranks_log_the_same_validation_statistics(tiny_synth, tmp_path):
    """2 gloo ranks validate different shards of the val split; the statistics they log are those
    of all shards, identical on both ranks."""
    import json

    cfg = compose_cfg(tiny_synth, tmp_path, "trainer=ddp_cpu", "trainer.strategy=ddp_spawn_find_unused_parameters_true",
                      "ablation=m", "trainer.limit_train_batches=1", "trainer.max_epochs=1",
                      "trainer.limit_val_batches=2", "data.batch_size=3", "sample_sheet=false", "quick_eval.windows=0",
                      "checkpoint_every=null", "model.optim.n_critic=1", "val_samples=2")
    train(cfg, callbacks=[RecordValidation(tmp_path)])
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert {"val/stat_gap", "val/real_speed", "val/fake_speed", "val/apd"} <= set(ranks[0]), ranks[0]
    assert ranks[0] == ranks[1]


def _twin_modules(tiny_synth, tmp_path, *variants):
    """Modules built from configs that differ only by ``variants`` (one override list each), with
    the same initial weights and noise, and one training batch."""
    mods = []
    for extra in variants:
        cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", "model.zero_out=false", *extra)
        dm = make_datamodule(cfg)
        dm.setup("fit")
        L.seed_everything(0)
        mods.append(make_module(cfg, dm, None))
    return mods, next(iter(dm.train_dataloader()))


def test_gp_scale_by_target_from_the_config_reaches_the_penalty(tiny_synth, tmp_path):
    from sgm.training.module import real_motion

    common = ["model.loss.gp_target=0.1", "model.loss.gp_every=1"]
    mods, batch = _twin_modules(tiny_synth, tmp_path, [*common, "model.loss.gp_scale_by_target=false"],
                                [*common, "model.loss.gp_scale_by_target=true"])
    gps = []
    for m in mods:
        enc = m.encoder(batch["rgb"])
        logs = {}
        m.critic_objective(batch, m._context(batch, enc.feature.detach(), enc.depth.detach()), real_motion(batch),
                           logs)
        gps.append({k: float(v) for k, v in logs.items() if k.endswith("/gp")})
    assert set(gps[0]) == {f"critic/{n}/gp" for n in ("traj", "pose", "proj", "context")}
    for k, literal in gps[0].items():
        assert literal > 0 and gps[1][k] == pytest.approx(literal / 0.1**2, rel=1e-4), k  # lambda / gamma^2


def test_generator_objective_weights_each_critic_by_model_loss_weights(tiny_synth, tmp_path):
    weights = {"traj": 0.5, "pose": 2.0, "proj": 0.25, "context": 3.0}
    mods, batch = _twin_modules(tiny_synth, tmp_path, [],
                                [f"model.loss.weights.{k}={v}" for k, v in weights.items()])
    totals, terms = [], []
    for m in mods:
        enc = m.encoder(batch["rgb"])
        logs = {}
        totals.append(float(m.generator_objective(batch, enc, m._context(batch, enc.feature.detach(),
                                                                          enc.depth.detach()), logs)))
        terms.append({k: float(v) for k, v in logs.items()})
    assert terms[0] == terms[1]  # the same critic scores, berHu and diversity terms in both
    g = terms[0]
    assert all(abs(g[f"gen/{k}"]) > 1e-6 for k in weights)
    expected = sum((w - 1.0) * g[f"gen/{k}"] for k, w in weights.items())
    assert totals[1] - totals[0] == pytest.approx(expected, rel=1e-4, abs=1e-6)
