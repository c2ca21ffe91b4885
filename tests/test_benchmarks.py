"""The measuring scripts under benchmarks/ measure what they say (issue 25): FLOP counts that
add up, and counting threads that change no count."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import SMALL

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))


def test_the_flop_counter_counts_matmuls_forward_and_backward():
    from train_flops import CountFlops

    lin = torch.nn.Linear(64, 32)
    x = torch.randn(8, 64, requires_grad=True)
    with CountFlops() as c:
        y = lin(x)
    assert c.total == 2 * 8 * 64 * 32
    with CountFlops() as c:
        y.sum().backward()
    assert c.total == 2 * (2 * 8 * 64 * 32), "grad of the input and of the weight"
    with CountFlops() as c:
        torch.relu(torch.randn(100)) + 1  # element-wise: not counted
    assert c.total == 0


def test_train_flops_parts_add_up_to_a_real_step(tiny_synth, tmp_path):
    """The parts of the benchmark's step have the FLOPs of one real critic_objective +
    generator_objective (+ backward); the table and JSON are written."""
    small = [s for s in SMALL if not s.startswith("logger=")]
    md = tmp_path / "flops.md"
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "train_flops.py"), "--root", str(tiny_synth),
                        "--reps", "1", "--warmup", "0", "--md", str(md), "ablation=mdpc", *small],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(md.with_suffix(".json").read_text())
    assert res["check"]["parts_gflop"] == pytest.approx(res["check"]["whole_step_gflop"], rel=1e-6)
    assert res["check"]["whole_step_gflop"] > 0
    parts = {p["part"]: p for p in res["parts"]}
    for name in ("traj", "pose", "proj", "context"):
        assert parts[f"critic {name}: penalty double backward"]["gflop"] > 0
    assert parts["EMA update"]["gflop"] == 0 and parts["EMA update"]["seconds"] > 0
    total = sum(p["share_of_step_time"] for p in res["parts"] if " / " not in p["part"])
    assert total == pytest.approx(1.0, abs=0.01), "the whole parts share the step's time"
    assert "| **step**" in md.read_text()


def test_erd_flops_counts_the_lstm_it_times(tiny_erd, tmp_path):
    """benchmarks/erd_flops.py: the unrolled LSTM it counts is the extractor's own function, a
    forward counts the matmuls of every frame and layer (gates: 2 (in + hidden) 4 hidden), a step
    three times that less what the backward skips, and the bundle's total and its lower bound
    follow from the rows."""
    from erd_flops import UnrolledLSTM, step_flops

    from sgm.metrics.erd import ERD

    m = ERD(12, enc=8, lstm=16, layers=2, dec=(8, 4))
    x = torch.randn(3, 5, 8)
    torch.testing.assert_close(UnrolledLSTM(m.lstm)(x)[0], m.lstm(x)[0])
    widths = {"enc": 128, "lstm": 256, "layers": 2, "dec": [128, 64]}
    per_frame = 2 * (60 * 128 + 128 * 128 + (128 + 256) * 1024 + (256 + 256) * 1024 + 256 * 128 + 128 * 64 + 64 * 60)
    assert step_flops(widths, 60, 4, 9, backward=False) == 4 * 8 * per_frame
    # backward: twice the forward, less the input's gradient (60 -> 128 a frame) and the zero
    # initial state's (256 -> 1024 a layer and clip); the count is exact to within a few flops
    skipped = 2 * 60 * 128 * 4 * 8 + 2 * (2 * 256 * 1024) * 4
    assert step_flops(widths, 60, 4, 9) == pytest.approx(3 * 4 * 8 * per_frame - skipped, rel=1e-4)
    out = tmp_path / "erd_flops.json"
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "erd_flops.py"), "--bundle", str(tiny_erd),
                        "--steps", "1", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert [e["clip_len"] for e in res["extractors"]] == [16, 32]
    assert res["bundle_gflop"] == pytest.approx(sum(e["gflop"] for e in res["extractors"]), abs=0.2)
    assert res["lower_bound_s_at_2thread_peak"] == pytest.approx(
        res["bundle_gflop"] / res["peak_fp32_2threads_gflop_per_s"], rel=0.05, abs=0.1)


def test_collision_speed_compares_with_an_old_revision_on_the_same_motions():
    """benchmarks/collision_speed.py --old: the old revision's metric runs on the same inputs and
    the counts are compared (HEAD's: the same counts by construction, so any mismatch is the
    benchmark's own)."""
    import collision_speed

    out = collision_speed.main(["--motions", "6", "--frames", "8", "--batch", "4", "--dense-motions", "1",
                                "--threads", "1", "--old", "HEAD"])
    assert out["counts_identical_to_old"] and out["subset_counts_identical"] and out["old_revision"] == "HEAD"
    assert out["old_total_s"] >= 0 and out["speedup_vs_old"] > 0  # times of ~ms: rounded, the old one may read 0.0


def test_non_collision_counts_do_not_depend_on_the_workers():
    from collision_speed import room_depth, walkers

    from sgm.metrics.collision import NonCollisionRatio, cylinder_point_counts, scene_points_from_depth

    depth, K = room_depth(height=90, width=160)
    pts = scene_points_from_depth(depth, K)
    motions = walkers(24, 16, seed=1)
    shared = [pts[:] for _ in range(3)]
    clouds = [shared[i % 3] for i in range(len(motions))]
    one = NonCollisionRatio(workers=1).per_frame_counts(motions, clouds)
    two = NonCollisionRatio(workers=2).per_frame_counts(motions, clouds)
    assert one.sum() > 0 and np.array_equal(one, two)
    radii = np.array([0.03, 0.06])
    assert np.array_equal(cylinder_point_counts(motions, pts, "GTA19", radii, max_samples=2000),
                          cylinder_point_counts(motions, pts, "GTA19", radii, max_samples=2000, workers=2))
    with pytest.raises(ValueError, match="workers"):
        NonCollisionRatio(workers=0)



def test_a_widened_projection_critic_scores_as_before_until_it_learns_the_cue():
    """benchmarks/widen_proj_critic.py: the depth cue's input channels enter with zero weights,
    so the widened critic with the cue scores exactly what the original scored without it."""
    from widen_proj_critic import widen

    from sgm.models.critics import ProjectionCritic
    from sgm.skeleton import GTA19

    torch.manual_seed(0)
    plain = ProjectionCritic(GTA19, 8, image_size=16, hidden=16)
    cue = ProjectionCritic(GTA19, 8, image_size=16, hidden=16, depth_cue=True)
    state = widen({"state_dict": {f"critics.proj.{k}": v.clone() for k, v in plain.state_dict().items()},
                   "hyper_parameters": {"model": {"critic": {"proj_depth": False}}}})
    cue.load_state_dict({k.removeprefix("critics.proj."): v for k, v in state["state_dict"].items()})
    assert state["hyper_parameters"]["model"]["critic"]["proj_depth"] is True
    K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]).expand(2, 3, 3)
    poses, traj = torch.randn(2, 16, 19, 3) * 0.3, torch.randn(2, 16, 3).cumsum(1) * 0.05
    start, scene = torch.tensor([[0.0, 0.2, 3.0], [0.3, 0.1, 4.0]]), torch.randn(2, 8)
    depth = 1.0 + 4 * torch.rand(2, 1, 16, 16)
    assert torch.allclose(cue(poses, traj, start, K, scene, poses[:, 0], depth=depth),
                          plain(poses, traj, start, K, scene, poses[:, 0]), atol=1e-6)


def test_critic_only_training_moves_the_scene_critics_alone_and_widens_their_gap(tiny_ckpts, tiny_synth):
    """benchmarks/critic_capacity.py: the projection and context critics learn to score real
    windows above their turned copies (the gap they are trained on grows), and nothing else of
    the model changes."""
    from critic_capacity import train_scene_critics

    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.windows import WindowSpec
    from sgm.eval import load_model

    model = load_model(tiny_ckpts["FullModelMG"])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    hp = model.hparams
    ds = WindowDataset(tiny_synth, "train", WindowSpec(int(hp.window_length), int(hp.data["window_step"]),
                                                       hp.data["crop_px"], int(hp.crop_size)))
    batch = [collate_windows([ds[i] for i in range(8)])]  # one batch, seen every step
    gaps = train_scene_critics(model, batch, ["proj", "context"], 40, lr=2e-3)
    after = model.state_dict()
    changed = {k.split(".")[1] if k.startswith("critics.") else k.split(".")[0]
               for k in before if not torch.equal(before[k], after[k])}
    assert changed == {"proj", "context"}, changed
    for n in ("proj", "context"):
        first, last = np.mean([g[n] for g in gaps[:5]]), np.mean([g[n] for g in gaps[-5:]])
        assert last > first + 1e-3, (n, first, last)


def test_critic_capacity_saves_a_checkpoint_with_the_trained_critics(tiny_ckpts, tiny_synth, tmp_path):
    """--save: the scene critics' trained weights in the written checkpoint, every other tensor
    the original's, and the file loads as a model again."""
    from critic_capacity import save_with_critics, train_scene_critics

    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.windows import WindowSpec
    from sgm.eval import load_model

    src = tiny_ckpts["FullModelMG"]
    model = load_model(src)
    hp = model.hparams
    ds = WindowDataset(tiny_synth, "train", WindowSpec(int(hp.window_length), int(hp.data["window_step"]),
                                                       hp.data["crop_px"], int(hp.crop_size)))
    train_scene_critics(model, [collate_windows([ds[i] for i in range(4)])], ["proj"], 3, lr=2e-3)
    saved = load_model(save_with_critics(model, src, ["proj"], tmp_path / "critics.ckpt")).state_dict()
    orig, trained = load_model(src).state_dict(), model.state_dict()
    moved = {k for k in orig if not torch.equal(orig[k], saved[k])}
    assert moved and all(k.startswith("critics.proj.") for k in moved)
    for k in saved:
        torch.testing.assert_close(saved[k], trained[k] if k.startswith("critics.proj.") else orig[k], rtol=0, atol=0)


def _results(path: Path, fid: list[float], nc: list[float], seed: int = 0) -> Path:
    """A results.json with only what scene_probes_table reads for its paired table."""
    def metric(reps):
        return {"value": float(np.mean(reps)), "lo": min(reps), "hi": max(reps), "replicates": reps}

    boot = {"replicates": len(fid), "folds": 20, "seed": seed, "sequences": ["a", "b"], "level": 0.9,
            "fid_ave": metric(fid), "nc_ave": metric(nc), "exact_collision": metric([0.4] * len(fid))}
    path.write_text(json.dumps({"splits": {"test": {"bootstrap": boot}}}))
    return path


def test_paired_table_differences_replicates_only_of_evaluations_that_drew_the_same_bootstrap(tmp_path):
    from scene_probes_table import paired_rows

    base = _results(tmp_path / "a.json", [10.0, 11.0, 12.0, 13.0], [0.8, 0.8, 0.8, 0.8])
    better = _results(tmp_path / "b.json", [7.0, 8.0, 9.0, 10.0], [0.9, 0.85, 0.9, 0.95])  # 3 below on every draw
    other = _results(tmp_path / "c.json", [7.0, 8.0, 9.0, 10.0], [0.9, 0.85, 0.9, 0.95], seed=1)
    rows = paired_rows([("A", base), ("B", better), ("C", other)], "A", "test")
    assert [r["row"] for r in rows] == ["B - A", "C - A"]
    assert rows[0]["FID ave [95 %]"] == "-3.000 [-3.000, -3.000] *"  # paired: the common spread cancels
    assert rows[0]["NC ave [95 %]"].startswith("+0.100 [")
    assert rows[0]["exact coll. [95 %]"] == "+0.000 [+0.000, +0.000]"
    assert set(rows[1].values()) == {"C - A", "-"}, "another seed's draws do not pair"
    with pytest.raises(SystemExit, match="--base Z"):
        paired_rows([("A", base)], "Z", "test")


def test_the_field_check_counts_collisions_the_obstacle_field_sees(tiny_synth, tmp_path):
    """benchmarks/field_sees_collisions.py on the tiny benchmark: every turned window is counted
    once, colliding or free; a margin that no distance reaches flags nothing and one that every
    distance is below flags everything (the flags come from the field, not a constant)."""
    from field_sees_collisions import main

    base = ["--data-root", str(tiny_synth), "--split", "train", "--windows", "12"]
    res = main(base + ["--out", str(tmp_path / "field")])
    assert res["colliding"] + res["free"] == res["windows"] == 12
    assert json.loads((tmp_path / "field.json").read_text())["margin"] == 0.1
    none, every = main(base + ["--margin", "-100"]), main(base + ["--margin", "100"])
    for key in ("flagged_given_colliding", "flagged_given_free"):
        if res[key] == res[key]:  # not NaN: the split has such windows
            assert none[key] == 0.0 and every[key] == 1.0 and 0.0 <= res[key] <= 1.0
    assert res["free"] > 0


def test_fid_parts_puts_each_body_on_the_other_path_and_scores_gt_closest(tiny_ckpts, tiny_synth, tiny_erd, tmp_path):
    """benchmarks/fid_parts.py: the hybrid rows are the generated poses on the real root path
    and the real poses on the generated one (checked joint by joint on one batch), and on an
    untrained model the real motions score a lower Motion FID than its samples."""
    from fid_parts import hybrids, main, table

    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.windows import WindowSpec
    from sgm.eval import load_model
    from sgm.training.module import real_motion

    model = load_model(tiny_ckpts["FullModelMG"])
    ds = WindowDataset(tiny_synth, "val", WindowSpec(65, 5, None, int(model.hparams.crop_size)))
    batch = collate_windows([ds[i] for i in range(3)])
    out = model.sample(batch, 2, seed=0, depth=False)
    rows, real = hybrids(out, batch, 2), real_motion(batch)
    root = model.js.root
    start = batch["start_root"].repeat_interleave(2, 0)[:, None]
    assert torch.allclose(rows["gen_body_real_path"][:, :, root] - start, real.traj.repeat_interleave(2, 0), atol=1e-5)
    assert torch.allclose(rows["gen_body_real_path"] - rows["gen_body_real_path"][:, :, root:root + 1],
                          out["poses"].flatten(0, 1) - out["poses"].flatten(0, 1)[:, :, root:root + 1], atol=1e-5)
    assert torch.allclose(rows["real_body_gen_path"][:, :, root] - start, out["traj"].flatten(0, 1), atol=1e-5)
    assert torch.allclose(rows["gen"], out["motion"].flatten(0, 1))
    res = main(["--ckpt", tiny_ckpts["FullModelMG"], "--data-root", str(tiny_synth), "--windows", "12",
                "--reference-windows", "40", "--erd", str(tiny_erd), "--out", str(tmp_path / "parts")])
    fid = {k: r["fid_ave"] for k, r in res["rows"].items()}
    assert all(v == v for v in fid.values()) and fid["gt"] < fid["gen"], fid
    saved = json.loads((tmp_path / "parts.json").read_text())
    assert saved["windows"] == 12 and "--windows 12 --reference-windows 40" in saved["command"]
    row = table([f"tiny={tmp_path / 'parts.json'}"]).splitlines()[2].split(" | ")
    assert row[0] == "| tiny" and float(row[1]) == round(fid["gen"], 1) and float(row[4]) == round(fid["gt"], 1)
    with pytest.raises(SystemExit, match="NAME=PATH"):
        table([str(tmp_path / "parts.json")])
    with pytest.raises(SystemExit, match="not a fid_parts result"):
        table([f"x={tmp_path / 'missing.json'}"])
    assert "jitter wrists" in table([f"tiny={tmp_path / 'parts.json'}"]).splitlines()[0]
    assert all(saved["rows"][k]["jitter_hands"] > 0 for k in ("gen", "gt"))
    assert 0 <= saved["rows"]["gt"]["start_forward"] <= 1 and "starts forwards" in table([f"tiny={tmp_path / 'parts.json'}"])
    live = main(["--ckpt", tiny_ckpts["FullModelMG"], "--data-root", str(tiny_synth), "--windows", "12",
                 "--reference-windows", "40", "--erd", str(tiny_erd), "--weights", "live"])
    assert live["weights"] == "live" and saved["weights"] == "ema"
    assert live["rows"]["gt"]["fid_ave"] == fid["gt"] and live["rows"]["gen"]["fid_ave"] != fid["gen"]


def test_fid_parts_puts_the_jitter_where_it_is():
    """fid_parts._stats: a root path of constant acceleration a reads a as its root jitter and
    leaves the body's at 0; ankles flickering by +-d every frame read 4 d fps^2, the hands still."""
    from fid_parts import _stats

    T, J, fps, a, d = 20, 5, 30.0, 2.0, 0.001
    t = torch.arange(T, dtype=torch.float64) / fps
    X = torch.zeros(1, T, J, 3, dtype=torch.float64)
    X[0, :, :, 0] = 0.5 * a * t[:, None] ** 2  # every joint rides the root
    X[0, :, 1:3, 1] += 1.0  # the hands, held 1 m off the root
    X[0, :, 3:, 2] += d * (-1.0) ** torch.arange(T, dtype=torch.float64)[:, None]  # the ankles flicker
    floor = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)
    st = _stats(X, floor, 0, [1, 2], [3, 4], fps)
    assert abs(st["jitter_root"] - a) < 1e-6 and st["jitter_hands"] < 1e-9, st
    assert abs(st["jitter_ankles"] - 4 * d * fps ** 2) < 1e-6 and abs(st["hand_root_m"] - 1.0) < 1e-9, st


def test_where_collisions_counts_by_frame_and_reads_the_field(tiny_ckpts, tiny_synth, tmp_path):
    """benchmarks/where_collisions.py: a prefix's box hits never exceed a longer prefix's and the
    whole window's are the exact test's; the margin flags come from the field (none below every
    distance, all above); and a run on a checkpoint samples K motions per window."""
    import yaml
    from where_collisions import FIELDS, REPO, main, profile, summary

    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.ground import BevSpec
    from sgm.metrics.controls import turned
    from sgm.metrics.exact_collision import exact_collisions
    from sgm.metrics.scene_geometry import WindowGeometry
    from sgm.skeleton import get_joint_set
    from sgm.training.module import absolute, real_motion
    from sgm.training.scene_terms import field_distance

    spec = BevSpec.from_config(yaml.safe_load((REPO / "configs/model/sgm.yaml").read_text())["scene_terms"]["bev"])
    ds = WindowDataset(tiny_synth, "train", bev=spec)
    js = get_joint_set(ds.joint_set)
    idx = list(range(0, len(ds), max(1, len(ds) // 16)))[:16]
    batch = collate_windows([ds[i] for i in idx])
    g = WindowGeometry.from_dataset(ds, idx)
    X = absolute(real_motion(batch), batch["start_root"])
    X = turned(X, batch["start_root"], js.name, idx, 0, up=g.floor[:, :3]).float()  # some enter a box
    p = profile(X, {k: batch[k] for k in FIELDS}, g, js.name, spec, 0.05, (8, 32))
    assert p["box_by"].shape == (3, len(idx)) and (np.diff(p["box_by"], axis=0) >= 0).all()
    assert np.array_equal(p["box_by"][-1], exact_collisions(X, js.name, g)["box"].numpy())
    assert np.array_equal(p["box_by"][0], exact_collisions(X[:, :8], js.name, g)["box"].numpy())
    d = field_distance(X, batch["floor"], batch["ground"], batch["bev"], batch["bev_origin"], spec, 0.05)
    assert np.allclose(p["d"], d.numpy())
    res = summary(p, (8, 32), 0.1, js.names)
    assert res["samples"] == len(idx) and res["box"] == pytest.approx(float((p["box"] == 1).mean()))
    assert list(res["box_by_frame"]) == ["8", "32", str(X.shape[1])]
    assert res["box"] > 0, "the turned windows should give the checks below a colliding motion"
    assert summary(p, (8, 32), -100.0, js.names)["within_margin_given_box"] == 0.0
    assert summary(p, (8, 32), 100.0, js.names)["within_margin_given_box"] == 1.0
    assert max(res["joint_inside_given_box"].values()) <= res["inside_given_box"] <= 1.0
    run = main(["--ckpt", str(tiny_ckpts["FullModelMG"]), "--data-root", str(tiny_synth), "--windows", "4",
                "--samples", "2", "--out", str(tmp_path / "where")])
    assert run["samples"] == 8 and json.loads((tmp_path / "where.json").read_text())["samples_per_window"] == 2
