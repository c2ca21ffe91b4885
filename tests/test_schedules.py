"""Loss weights that change with training (sgm.training.schedules, ``model.weight_schedules``)."""

import pytest
import torch

from sgm.errors import ConfigError
from sgm.training.schedules import FALLBACK, SCALES, base_value, check_schedules, factor_at


def test_a_schedule_is_linear_between_its_points_and_flat_outside():
    pts = check_schedules({"weight_schedules": {"clearance": [[100, 1.0], [300, 3.0], [400, 0.0]]},
                           "scene_terms": {"clearance_weight": 10.0}})["clearance"]
    got = [factor_at(pts, b) for b in (0, 100, 150, 300, 350, 400, 10_000)]
    assert got == pytest.approx([1.0, 1.0, 1.5, 3.0, 1.5, 0.0, 0.0])


@pytest.mark.parametrize("schedules, message", [
    ({"clearnce": [[0, 1.0]]}, "model.weight_schedules.clearnce is not a schedule"),
    ({"clearance": []}, r"model.weight_schedules.clearance: expected a list of \[batch, factor\] points"),
    ({"clearance": [[0, 1.0], [0, 2.0]]}, r"clearance\[1\]: the batches must rise strictly from >= 0, got 0 after 0"),
    ({"clearance": [[-5, 1.0]]}, r"clearance\[0\]: the batches must rise strictly from >= 0, got -5"),
    ({"clearance": [[0, -1.0]]}, r"clearance\[0\]: the factor must be a finite number >= 0, got -1.0"),
    ({"clearance": [[0.5, 1.0]]}, r"clearance\[0\]: expected \[batch, factor\]"),
    ({"clearance": [[0, 1.0, 2.0]]}, r"clearance\[0\]: expected \[batch, factor\]"),
    ({"diversity": [[0, 1.0]]}, "scales model.loss.diversity_weight, which is 0: a schedule scales a weight"),
    ({"frame": [[0, 1.0]]}, "model.weight_schedules.frame scales the per-frame pose critic, which model.critic.frame=false"),
])
def test_bad_schedules_are_one_line(schedules, message):
    model = {"weight_schedules": schedules, "scene_terms": {"clearance_weight": 1.0}, "loss": {"diversity_weight": 0.0,
             "weights": {"frame": 1.0}}, "critic": {"frame": False}}
    with pytest.raises(ConfigError, match=message) as info:
        check_schedules(model)
    assert "\n" not in str(info.value)


def test_every_schedule_has_its_key_in_the_yaml_and_scales_a_weight_there():
    """The YAML's weight_schedules keys are SCALES' names, and each names a weight of the model
    config (or, for clearance_body, the frame count it scales; for lr_critic a rate that may be null,
    standing for optim.lr)."""
    from omegaconf import OmegaConf

    from sgm.config import compose

    m = OmegaConf.to_container(compose("train", []).model, resolve=True)
    assert set(m["weight_schedules"]) == set(SCALES)
    for path in SCALES.values():
        *groups, key = path.split(".")
        node = m
        for g in groups:
            node = node[g]
        value = node[key] if node[key] is not None or path not in FALLBACK else base_value(m, path)
        assert isinstance(value, int if key.endswith("_frames") else float), path
    assert base_value(m, "optim.lr_critic") == m["optim"]["lr"] > 0


def test_sgm_train_refuses_a_bad_schedule_in_one_line(tiny_synth, tmp_path):
    from helpers import compose_cfg

    from sgm.training.train import validate_config

    with pytest.raises(ConfigError, match=r"model.weight_schedules.pace scales model.scene_terms.pace_weight, which is 0"):
        validate_config(compose_cfg(tiny_synth, tmp_path, "model.weight_schedules.pace=[[0,1.0]]"))
    with pytest.raises(ConfigError, match="model.weight_schedules.pase is not a (config key|schedule)"):
        validate_config(compose_cfg(tiny_synth, tmp_path, "+model.weight_schedules.pase=[[0,1.0]]"))


def _scheduled_module(tiny_synth, tmp_path, *overrides):
    from helpers import compose_cfg

    from sgm.training.train import make_datamodule, make_module

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", *overrides)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    return make_module(cfg, dm, None), next(iter(dm.train_dataloader()))


def test_the_scene_terms_weights_follow_their_schedules(tiny_synth, tmp_path):
    """clearance 1 x factor 1 -> 3 over batches 10..20, pace 2 unscheduled: the total at batches 0,
    15 and 50 is f * clearance + 2 * pace, and the factor is logged."""
    from sgm.training.module import real_motion

    m, batch = _scheduled_module(tiny_synth, tmp_path, "model.scene_terms.clearance_weight=1",
                                 "model.scene_terms.margin=5", "model.scene_terms.pace_weight=2",
                                 "model.weight_schedules.clearance=[[10,1.0],[20,3.0]]")
    real = real_motion(batch)
    slow = real._replace(traj=real.traj * 0.5)
    for seen, f in ((0, 1.0), (15, 2.0), (50, 3.0)):
        m.batches_seen = seen
        logs = {}
        total = m.scene_objective(slow, batch, slow.traj.shape[0], 1, None, logs)
        assert float(logs["gen/clearance"]) > 0 and float(logs["gen/pace"]) > 0
        assert float(logs["schedule/clearance"]) == pytest.approx(f) and "schedule/pace" not in logs
        assert torch.allclose(total, f * logs["gen/clearance"] + 2 * logs["gen/pace"])


def test_the_mode_seeking_weight_follows_its_schedule(tiny_synth, tmp_path):
    """The same generator step (same latents) at factor 1 and at factor 0.25: the totals differ by
    0.75 x the mode-seeking term, whose value is unchanged."""
    m, batch = _scheduled_module(tiny_synth, tmp_path, "model.loss.diversity_weight=1",
                                 "model.weight_schedules.diversity=[[0,1.0],[100,0.25]]")
    with torch.no_grad():  # zero-initialised heads: every sample would stand still, the term 0
        m.traj_gen.out.weight.normal_(0, 0.1)
    enc = m.encoder(batch["rgb"])
    enc = enc._replace(feature=m.scene_feature(enc.feature, batch))
    cond = m._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())
    state, cpu = m.noise.get_state(), torch.get_rng_state()
    out = {}
    for seen in (0, 100):
        m.noise.set_state(state)
        torch.set_rng_state(cpu)
        m.batches_seen = seen
        logs = {}
        out[seen] = (m.generator_objective(batch, enc, cond, logs), logs)
    (t0, l0), (t1, l1) = out[0], out[100]
    assert float(l0["schedule/diversity"]) == 1.0 and float(l1["schedule/diversity"]) == 0.25
    assert torch.allclose(l0["gen/diversity"], l1["gen/diversity"]) and float(l0["gen/diversity"]) > 0
    # logs hold -term (the spread); the total holds weight * term
    assert torch.allclose(t1 - t0, 0.75 * l0["gen/diversity"], atol=1e-5)


def test_the_frame_critics_weight_follows_its_schedule(tiny_synth, tmp_path):
    """With the per-frame pose critic (weight 2) scheduled 1 -> 0 over batches 0..100: the same
    generator step (same latents) at batch 0 and at batch 50 differs by half of 2 x its term, the
    other critics' terms unchanged; at batch 100 the total is the others' alone."""
    m, batch = _scheduled_module(tiny_synth, tmp_path, "model.critic.frame=true", "model.loss.weights.frame=2",
                                 "model.loss.diversity_weight=0",
                                 "model.weight_schedules.frame=[[0,1.0],[100,0.0]]")
    enc = m.encoder(batch["rgb"])
    enc = enc._replace(feature=m.scene_feature(enc.feature, batch))
    cond = m._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())
    state, cpu = m.noise.get_state(), torch.get_rng_state()
    out = {}
    for seen in (0, 50, 100):
        m.noise.set_state(state)
        torch.set_rng_state(cpu)
        m.batches_seen = seen
        logs = {}
        out[seen] = (m.generator_objective(batch, enc, cond, logs), logs)
    (t0, l0), (t50, l50), (t100, l100) = out[0], out[50], out[100]
    assert [float(lg["schedule/frame"]) for lg in (l0, l50, l100)] == [1.0, 0.5, 0.0]
    assert torch.allclose(l0["gen/frame"], l50["gen/frame"]) and float(l0["gen/frame"].abs()) > 0
    assert torch.allclose(t0 - t50, 0.5 * 2 * l0["gen/frame"], atol=1e-5)
    assert torch.allclose(t0 - t100, 2 * l0["gen/frame"], atol=1e-5)


@pytest.mark.parametrize("name, frozen", [("lr", "generators"), ("lr_critic", "critics")])
def test_a_learning_rate_schedule_sets_the_rate_of_each_step(tiny_synth, tmp_path, name, frozen):
    """A rate scheduled to 0 after batch 2: four batches leave that optimiser's weights where two
    left them (Adam moves nothing at rate 0), while the other optimiser's keep training, and the
    rate the optimiser holds at the end is the configured one times the factor, 0."""
    from helpers import compose_cfg

    from sgm.training.train import train

    common = ["ablation=mdpc", "trainer.limit_val_batches=0", "sample_sheet=false", "model.optim.n_critic=1",
              f"model.weight_schedules.{name}=[[1,1.0],[2,0.0]]"]
    two = train(compose_cfg(tiny_synth, tmp_path / "a", *common, "max_batches=2"))
    four = train(compose_cfg(tiny_synth, tmp_path / "b", *common, "max_batches=4"))
    a = torch.load(two["checkpoint"], weights_only=False)
    b = torch.load(four["checkpoint"], weights_only=False)
    held = moved = 0
    for k, v in a["state_dict"].items():
        if k.startswith("ema.") or not v.is_floating_point() or k.endswith(("running_mean", "running_var")):
            continue
        group = "critics" if k.startswith(("critics.", "judge.")) else "generators"
        same = torch.equal(v, b["state_dict"][k])
        if group == frozen:
            assert same, k
            held += 1
        elif not same:
            moved += 1
    assert held > 0 and moved > 0
    rates = [g["lr"] for g in b["optimizer_states"][0 if name == "lr" else 1]["param_groups"]]
    assert rates == [0.0] * len(rates)
