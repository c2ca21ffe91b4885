"""Table 2's baselines (HP-GAN, Two-Stage GAN) and Fig. 7's deterministic predictor: they train
through the same suite, emit SGM's shapes, steps move only the intended weights, sgm-eval and
the Fig. 7 tool work on their checkpoints."""

import json
import subprocess
import sys

import lightning as L
import pytest
import torch

from sgm.models.baselines import HPGANGenerator, TwoStageGenerator
from sgm.models.critics import FrameCritic
from sgm.training.module import Motion, regression_loss
from sgm.skeleton import GTA19
from sgm.training.train import ConfigError, make_datamodule, make_module, train, validate_config
from helpers import _Recorder, compose_cfg, eval_cfg, record_gan_steps

BASELINES = ["hp_gan", "two_stage", "deterministic"]
GENERATOR = {"hp_gan": "hp_gen", "two_stage": "two_stage_gen", "deterministic": "regressor"}
CRITICS = {"hp_gan": {"motion"}, "two_stage": {"motion", "frame"}, "deterministic": set()}


def _module(tiny_synth, tmp_path, ablation, *extra):
    cfg = compose_cfg(tiny_synth, tmp_path, f"ablation={ablation}", *extra)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    return cfg, dm, make_module(cfg, dm, None)


def _init_pose(n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(n, GTA19.num_joints, 3, generator=g) * 0.3
    return p - p[:, GTA19.root:GTA19.root + 1]


@pytest.mark.parametrize("ablation", BASELINES)
def test_fast_dev_run_and_the_row_selects_its_model(tiny_synth, tmp_path, ablation):
    cfg = compose_cfg(tiny_synth, tmp_path, f"ablation={ablation}", "debug=fdr", "data.batch_size=2")
    assert cfg.model.arch == ablation
    assert train(cfg)["batches_seen"] == 1
    m = make_module(cfg, make_datamodule(cfg), None)
    assert m.generator_names == ("encoder", GENERATOR[ablation]) and set(m.critics) == CRITICS[ablation]
    assert not hasattr(m, "joint_gen") and not hasattr(m, "traj_gen")
    assert set(m.ema) == set(m.generator_names)


def test_shapes_equal_the_sgm_generators(tiny_synth, tmp_path):
    _, dm, ref = _module(tiny_synth, tmp_path, "md")
    batch = next(iter(dm.train_dataloader()))
    want = ref.sample(batch, 3, seed=0)
    for ab in BASELINES:
        _, _, m = _module(tiny_synth, tmp_path, ab, "model.zero_out=false")
        out = m.sample(batch, 3, seed=0)
        for k in ("motion", "traj", "poses"):
            assert out[k].shape == want[k].shape, (ab, k)
        assert torch.all(out["poses"][:, :, :, m.js.root] == 0)
        torch.testing.assert_close(out["motion"][:, :, :, m.js.root], batch["start_root"][:, None, None] + out["traj"])
        enc = m.encoder(batch["rgb"])
        f = m.generate(enc.feature, batch["init_pose"])
        torch.testing.assert_close(f.traj, torch.cumsum(f.velocities, 1))
        assert f.velocities.abs().max() <= float(m.hparams.model["alpha"]) + 1e-6


@pytest.mark.parametrize("ablation", ["hp_gan", "two_stage"])
def test_critic_steps_touch_only_critics_and_generator_steps_never_critics(tiny_synth, tmp_path, ablation):
    # random output heads: zero-initialised ones pass no gradient beyond themselves in step one
    cfg, dm, module = _module(tiny_synth, tmp_path, ablation, "model.optim.n_critic=2", "model.zero_out=false")

    record_gan_steps(module)
    L.Trainer(logger=False, enable_checkpointing=False, max_steps=3, limit_val_batches=0, enable_progress_bar=False,
              accelerator="cpu").fit(module, datamodule=dm)
    assert [t for t, _ in _Recorder.log] == ["d", "d", "g"]
    critic_names = {n for n, _ in module.named_parameters() if n.startswith("critics.")}
    gen_names = {n for n, _ in module.named_parameters() if n.startswith(GENERATOR[ablation] + ".")}
    for tag, changed in _Recorder.log:
        if tag == "d":
            assert changed and changed <= critic_names
            assert {n.split(".")[1] for n in changed} == CRITICS[ablation]  # every critic learns
        else:
            assert changed and not changed & critic_names
            assert changed & gen_names and any(n.startswith("encoder.trunk") for n in changed)
            assert changed <= gen_names | {n for n, _ in module.named_parameters() if n.startswith("encoder.")}


def test_deterministic_step_trains_the_regressor_by_regression(tiny_synth, tmp_path):
    cfg, dm, module = _module(tiny_synth, tmp_path, "deterministic", "model.zero_out=false")
    assert len(module.critics) == 0 and not module.adversarial
    opts = []

    def configure_optimizers():
        opts.append(_Recorder(module.parameters(), module, "g", lr=1e-3, betas=(0.5, 0.999)))
        return opts[0]

    module.configure_optimizers = configure_optimizers
    _Recorder.log = []
    batch = next(iter(dm.train_dataloader()))

    def loss():
        with torch.no_grad():
            enc = module.encoder.eval()(batch["rgb"])
            from sgm.training.module import real_motion
            return sum(regression_loss(module.generate(enc.feature, batch["init_pose"]), real_motion(batch)))

    before = float(loss())
    module.train()
    L.Trainer(logger=False, enable_checkpointing=False, max_steps=5, limit_val_batches=0, enable_progress_bar=False,
              accelerator="cpu").fit(module, datamodule=dm)
    assert [t for t, _ in _Recorder.log] == ["g"] * 5  # one step per batch, no critic step
    for _, changed in _Recorder.log:
        assert any(n.startswith("regressor.path.") for n in changed) and any(n.startswith("regressor.pose.")
                                                                             for n in changed)
        assert not any(n.startswith("ema.") for n in changed)
    assert module.batches_seen == 5 and float(loss()) < before


def test_regression_loss_values():
    T, J = 4, GTA19.num_joints
    real = Motion(torch.zeros(2, T, 3), torch.zeros(2, T, 3), torch.zeros(2, T, J, 3))
    off = Motion(real.velocities, real.traj + torch.tensor([0.1, -0.2, 0.0]), real.poses + 0.05)
    lt, lp = regression_loss(off, real, "l1")
    assert lt.item() == pytest.approx(0.3) and lp.item() == pytest.approx(0.15)
    lt, lp = regression_loss(off, real, "l2", traj_weight=2.0, pose_weight=0.0)
    assert lt.item() == pytest.approx(2 * 0.05) and lp.item() == 0
    assert sum(regression_loss(real, real)).item() == 0
    with pytest.raises(ValueError, match="l1 or l2"):
        regression_loss(real, real, "huber")


@pytest.mark.parametrize("ablation", BASELINES)
def test_sample_path_of_sgm_eval(tiny_synth, tmp_path, ablation):
    _, dm, m = _module(tiny_synth, tmp_path, ablation, "model.zero_out=false")
    m.eval()
    batch = next(iter(dm.train_dataloader()))
    a, b = m.sample(batch, 3, seed=0), m.sample(batch, 3, seed=0)
    torch.testing.assert_close(a["motion"], b["motion"])  # seeded
    spread = (a["motion"] - a["motion"][:, :1]).abs().max()
    if ablation == "deterministic":
        assert spread == 0  # the same motion for every k ...
        torch.testing.assert_close(m.sample(batch, 3, seed=5)["motion"], a["motion"], rtol=0, atol=0)  # ... and seed
    else:
        assert spread > 1e-4


def test_hp_gan_is_autoregressive_from_the_initial_pose():
    init = _init_pose()
    g = HPGANGenerator(40, GTA19, T=8, latent_dim=4, hidden=16, embed=8, zero_out=True)
    s = g(torch.randn(2, 40), init, num_samples=3)
    assert s.poses.shape == (6, 8, 19, 3) and torch.count_nonzero(s.velocities) == 0
    torch.testing.assert_close(s.poses, init.repeat_interleave(3, 0)[:, None].expand_as(s.poses))
    g = HPGANGenerator(40, GTA19, T=8, latent_dim=4, hidden=16, embed=8)
    cond, z = torch.randn(2, 40), torch.randn(2, 4)
    full = g(cond, init, latent=z)
    g.T = 5  # a shorter roll-out is the prefix of the longer one: frame t reads only frames < t
    torch.testing.assert_close(g(cond, init, latent=z).poses, full.poses[:, :5])
    assert not torch.allclose(g(cond, init, latent=z + 1).poses, g(cond, init, latent=z).poses)


def test_two_stage_spatial_generator_sees_one_frame():
    init = _init_pose()
    g = TwoStageGenerator(40, GTA19, T=8, latent_dim=4, hidden=16, frame_latent_dim=6, spatial_hidden=32, embed=8)
    cond, z = torch.randn(2, 40), torch.randn(2, 4)
    base = g(cond, init, latent=z)
    perm = torch.randperm(8, generator=torch.Generator().manual_seed(0))
    real_frames = g.frame_latents
    g.frame_latents = lambda c, zz: real_frames(c, zz)[:, perm]  # reorder the temporal stage's output
    swapped = g(cond, init, latent=z)
    torch.testing.assert_close(swapped.poses, base.poses[:, perm])
    torch.testing.assert_close(swapped.velocities, base.velocities[:, perm])


def test_frame_critic_scores_frames_independently_of_order():
    D = FrameCritic(GTA19, 10, hidden=16, embed=4)
    poses, init, scene = torch.randn(3, 6, 19, 3), _init_pose(3), torch.randn(3, 10)
    s = D(poses, init, scene)
    assert s.shape == (3,)
    torch.testing.assert_close(D(poses[:, torch.tensor([5, 4, 3, 2, 1, 0])], init, scene), s)
    per_frame = torch.stack([D(poses[:, t:t + 1], init, scene) for t in range(6)], 1)
    torch.testing.assert_close(per_frame.mean(1), s)


@pytest.mark.parametrize("overrides, needle", [
    (["model=hp_gan"], "ablation=mdpc is a row of model.arch=sgm but model.arch=hp_gan (use ablation=hp_gan)"),
    (["ablation=hp_gan", "model=sgm"], "ablation=hp_gan is a row of model.arch=hp_gan but model.arch=sgm"),
    (["ablation=two_stage", "ablation.separate=true"], "ablation.separate=true selects SGM"),
    (["ablation=deterministic", "ablation.motion_critic=true"], "has no critic"),
    (["ablation=hp_gan", "model.arch=gru"], "model.arch='gru' is not one of"),
])
def test_arch_config_errors(tiny_synth, tmp_path, overrides, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        validate_config(compose_cfg(tiny_synth, tmp_path, *overrides))


@pytest.fixture(scope="module")
def tiny_ckpts(tiny_synth, tmp_path_factory):
    """A few batches of HP-GAN and of the deterministic predictor (random output heads)."""
    out = {}
    for ab in ("hp_gan", "deterministic"):
        tmp = tmp_path_factory.mktemp(ab)
        res = train(compose_cfg(tiny_synth, tmp, f"ablation={ab}", "debug=limit", "trainer.limit_val_batches=0",
                                "sample_sheet=false", "model.zero_out=false", "quick_eval.windows=0"))
        out[ab] = res["checkpoint"]
    return out


def test_sgm_eval_and_fig7_on_baseline_checkpoints(tiny_ckpts, tiny_synth, tiny_erd, tmp_path):
    from sgm.eval.evaluate import evaluate
    from sgm.eval.fig7 import fig7

    common = [f"data.root={tiny_synth}", f"erd.path={tiny_erd}", "splits=[test]", "max_windows=12",
              "reference_windows=150", "num_samples=3", "batch_size=5", "progress=false", "multimodal.enabled=false"]
    ev = {}
    for ab, ckpt in tiny_ckpts.items():
        ev[ab] = evaluate(eval_cfg(f"ckpt={ckpt}", f"out={tmp_path / ab}", *common))["splits"]["test"]
        assert ev[ab]["generated"]["name"] == ab
    assert ev["deterministic"]["generated"]["diversity"]["apd"] == 0
    res = fig7(list(tiny_ckpts.values()), ["HP-GAN", "Deterministic"], tiny_synth, tmp_path / "fig7.png",
               num_samples=3, max_windows=12, batch_size=5, progress=False)
    hp, det = res["rows"]
    assert len(hp["curve"]) == 64 and hp["windows"] == 12
    assert all(v == 0.0 for v in det["curve"])
    assert min(hp["curve"]) > 0
    for row, ab in ((hp, "hp_gan"), (det, "deterministic")):  # the same windows and seeds as sgm-eval
        assert row["curve"] == pytest.approx(ev[ab]["generated"]["diversity"]["traj_std_curve_m"], abs=1e-7)
    assert (tmp_path / "fig7.png").stat().st_size > 0
    assert json.loads((tmp_path / "fig7.json").read_text())["rows"][1]["name"] == "Deterministic"


def test_fig7_errors(tiny_ckpts, tiny_synth, tmp_path):
    from sgm.eval.fig7 import fig7

    with pytest.raises(ValueError, match="names has 2 entries for 1 ckpts"):
        fig7([tiny_ckpts["hp_gan"]], ["a", "b"], tiny_synth, tmp_path / "x.png")
    with pytest.raises(ValueError, match="num_samples must be >= 2"):
        fig7([tiny_ckpts["hp_gan"]], None, tiny_synth, tmp_path / "x.png", num_samples=1, progress=False)
    # the command line: one line, exit 2, nothing written (every checkpoint is loaded before sampling)
    r = subprocess.run([sys.executable, "-m", "sgm.cli.fig7", f"ckpts=[{tiny_ckpts['hp_gan']},{tmp_path}/missing.ckpt]",
                        f"data.root={tiny_synth}", f"out={tmp_path}/x.png"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [f"sgm-fig7: error: ckpt={tmp_path}/missing.ckpt "
                                                                   "does not exist"]
    assert not list(tmp_path.glob("x.*"))


def test_table2_sweep_rows_compose_to_their_models(tiny_synth):
    from sgm import PROJECT_ROOT
    from sgm.sweep.driver import check_compose, train_config
    from sgm.sweep.report import group_rows, markdown
    from sgm.sweep.spec import load_sweep

    path = PROJECT_ROOT / "sweeps" / "baselines_table2.yaml"
    want = {"two_stage": "two_stage", "hp_gan": "hp_gan", "csgn": "sgm", "md": "sgm", "mdpc": "sgm"}
    gpu = load_sweep(path, ["protocol=gpu", f"data.root={tiny_synth}"])  # composes (this machine cannot run it)
    cfg = train_config(gpu, gpu.grid_points()[0], gpu.dir / "x", "x")
    assert cfg.trainer.accelerator == "gpu" and cfg.model.hidden != 64  # the CPU experiment is dropped
    sweep = load_sweep(path, [f"data.root={tiny_synth}"])
    check_compose(sweep)
    # the two baselines are trained here; CSGN, M+D and M+D+P+C are Table 1's trials (report.include)
    assert sweep.protocol == "cpu" and sweep.grid["ablation"] == ["two_stage", "hp_gan"]
    assert len(sweep.grid["seed"]) >= 3 and sweep.report["include"][0]["rows"] == ["csgn", "md", "mdpc"]
    table1 = load_sweep(PROJECT_ROOT / sweep.report["include"][0]["sweep"], [f"data.root={tiny_synth}"])
    assert table1.train == sweep.train and table1.eval == sweep.eval
    for sw, rows in ((sweep, ["two_stage", "hp_gan"]), (table1, ["csgn", "md", "mdpc"])):
        for row in rows:
            cfg = train_config(sw, {"ablation": row, "seed": 0}, sw.dir / "x", "x")
            validate_config(cfg)
            assert cfg.model.arch == want[row] and cfg.ablation.name == row
            assert cfg.model.hidden == 64  # experiment=cpu_budget shrinks the baselines with the others
    records = [{"number": i, "params": {"ablation": a, "seed": 0}, "metrics": {"test/fid_ave": float(i)}}
               for i, a in enumerate(reversed(list(want)))]
    table = markdown(group_rows(records, ["ablation"], "test"), labels=sweep.report["labels"])
    labels = [line.split("|")[1].strip() for line in table.splitlines()[2:]]
    assert labels == ["Two-Stage GAN", "HP-GAN", "CSGN", "CSGN + M (M+D)", "CSGN + M + G (M+D+P+C)"]
