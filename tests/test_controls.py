"""The scene-awareness controls (sgm.metrics.controls): turned samples, another view's image, and
the sequence-level bootstrap folds."""

import math

import numpy as np
import pytest
import torch

from sgm.metrics.bootstrap import group_fold_assignment
from sgm.metrics.controls import other_view_partners, turned
from sgm.metrics.exact_collision import exact_collisions
from sgm.metrics.motion_quality import foot_height
from sgm.metrics.scene_geometry import WindowGeometry, heights_above_floor
from sgm.skeleton import GTA19
from helpers import W2C, standing, to_cam

ROOM = np.array([6.0, 5.0, 3.0])


def _geom(n, boxes):
    return WindowGeometry.from_arrays(np.broadcast_to(W2C, (n, 4, 4)), np.tile(ROOM, (n, 1)), [boxes] * n)


def _walk_through_a_table():
    """A body walking 1 m along +x from (2.0, 2.5) and a table 0.4 m ahead across its path."""
    T = 21
    w = standing(T, xy=(2.0, 2.5))
    w = w + np.stack([np.linspace(0.0, 1.0, T), np.zeros(T), np.zeros(T)], 1)[:, None, :]
    box = np.array([2.4, 2.0, 0.0, 2.7, 3.0, 0.75])
    m = to_cam(w)[None]  # frame 0 is the condition frame: its root is the start root
    return m[:, 1:], m[:, 0, GTA19.root], _geom(1, box[None])


def test_a_path_through_a_box_collides_and_its_half_turn_does_not():
    m, start, g = _walk_through_a_table()
    assert exact_collisions(m, "GTA19", g)["box"].item() == 1.0
    back = turned(m, start, "GTA19", [0], seed=0, up=g.floor[:, :3], angles=torch.tensor([math.pi]))
    assert exact_collisions(back, "GTA19", g)["box"].item() == 0.0  # it walks away from the table
    # a turn about the vertical through the start: heights above the floor and the start unchanged
    torch.testing.assert_close(heights_above_floor(back, g.floor), heights_above_floor(m.double(), g.floor))
    np.testing.assert_allclose(foot_height(back, "GTA19", g.floor), foot_height(m, "GTA19", g.floor), atol=1e-9)
    root_end = back[0, -1, GTA19.root] - start[0].double()
    torch.testing.assert_close(root_end, -(m[0, -1, GTA19.root] - start[0]).double(), atol=1e-6, rtol=0)
    # without a floor normal the vertical is estimated from the body: the same half turn
    est = turned(m, start, "GTA19", [0], seed=0, angles=torch.tensor([math.pi]))
    assert exact_collisions(est, "GTA19", g)["box"].item() == 0.0


def test_turn_draws_depend_on_seed_window_and_sample_only():
    m, start, g = _walk_through_a_table()
    m2 = m.repeat(2, 1, 1, 1)
    s2 = start.repeat(2, 1)
    a = turned(m2, s2, "GTA19", [5], seed=3, per_window=2)
    b = turned(m2, s2, "GTA19", [5], seed=3, per_window=2)
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a[0], a[1])  # the two samples of a window turn differently
    assert not torch.allclose(a, turned(m2, s2, "GTA19", [6], seed=3, per_window=2))
    with pytest.raises(ValueError, match="window ids"):
        turned(m2, s2, "GTA19", [5], seed=3)


def test_other_view_partners_come_from_another_scene_or_sequence():
    scenes, seqs = ["a", "a", "a", "b", "b"], ["a0", "a0", "a1", "b0", "b0"]
    p = other_view_partners(scenes, seqs, range(5), seed=0)
    assert all(scenes[j] != scenes[i] for i, j in enumerate(p))
    assert p == other_view_partners(scenes, seqs, range(5), seed=0)
    one_scene = other_view_partners(["a"] * 3, ["s0", "s0", "s1"], range(3), seed=0)
    assert one_scene == [2, 2, 0] or all(["s0", "s0", "s1"][j] != ["s0", "s0", "s1"][i] for i, j in enumerate(one_scene))
    assert other_view_partners(["a"] * 2, ["s0"] * 2, range(2), seed=0) == [0, 1]  # no other view: itself


def test_shuffled_conditioning_reuses_the_latents(tiny_ckpts, tiny_synth):
    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.windows import WindowSpec
    from sgm.eval import load_model

    model = load_model(tiny_ckpts["FullModelMG"])
    ds = WindowDataset(tiny_synth, "test", WindowSpec(int(model.hparams.window_length), 5, None,
                                                      int(model.hparams.crop_size)))
    batch = collate_windows([ds[i] for i in range(3)])
    other = collate_windows([ds[i] for i in range(len(ds) - 3, len(ds))])["rgb"]
    states = []
    real_generate = model.generate

    def spy(feature, init_pose, num_samples=1, generator=None, use_ema=False, ground=None):
        states.append((generator.get_state().clone(), init_pose.clone(), ground.clone()))
        return real_generate(feature, init_pose, num_samples, generator=generator, use_ema=use_ema, ground=ground)

    model.generate = spy
    a = model.sample(batch, 2, seed=11, depth=False)
    b = model.sample(dict(batch, rgb=other), 2, seed=11, depth=False)
    assert all(torch.equal(x, y) for x, y in zip(states[0], states[1]))  # latents, poses, ground frames
    assert not torch.allclose(a["motion"], b["motion"])  # the image changed the samples, nothing else did


def test_sequence_folds_keep_each_sequence_whole():
    groups = ["s0"] * 5 + ["s1"] * 3 + ["s2"] * 4 + ["s3"] * 2
    folds, F = group_fold_assignment(groups, 20, seed=0)
    assert F == 4 and len(folds) == len(groups)
    for g in set(groups):
        assert len({int(folds[i]) for i, x in enumerate(groups) if x == g}) == 1
    folds2, F2 = group_fold_assignment(groups, 2, seed=0)
    assert F2 == 2 and set(folds2.tolist()) == {0, 1}
    with pytest.raises(ValueError, match=">= 2 sequences"):
        group_fold_assignment(["s0"] * 4, 3, seed=0)


def test_critic_check_pairs_each_real_window_with_its_turned_copy(tiny_ckpts, tiny_synth, tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "check"
    repo = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(repo / "benchmarks" / "critic_sees_collisions.py"), "--ckpt",
                        tiny_ckpts["FullModelMG"], "--data-root", str(tiny_synth), "--windows", "12", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["windows"] == 12 and res["turned_colliding"] + res["turned_free"] == 12
    assert set(res["critics"]) == {"traj", "pose", "proj", "context"}
    for c in res["critics"].values():
        assert 0.0 <= c["real_higher"] <= 1.0
    assert "| proj |" in out.with_suffix(".md").read_text()
    # the provenance of the number: the script's own command line, a revision, a duration
    assert res["command"].endswith(f"--windows 12 --out {out}") and "critic_sees_collisions.py" in res["command"]
    assert res["revision"] and res["seconds"] >= 0


def test_absolute_joints_back_to_the_generator_convention(tiny_synth):
    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.eval.critic_check import motion_from_absolute
    from sgm.training.module import absolute, real_motion

    ds = WindowDataset(tiny_synth, "train")
    batch = collate_windows([ds[i] for i in range(4)])
    real = real_motion(batch)
    back = motion_from_absolute(absolute(real, batch["start_root"]), batch["start_root"], GTA19.root)
    for a, b in zip(real, back):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
