"""sgm-eval: the paper's table from a checkpoint, the GT row, and one-line errors."""

import json
import subprocess
import sys

import pytest
import torch

from sgm.data.summary import data_fingerprint
from sgm.eval.columns import flat_metrics, markdown_table, metric_names, quality_table, wandb_rows
from sgm.eval.evaluate import evaluate
from sgm.training.train import train
from helpers import compose_cfg, eval_cfg


@pytest.fixture(scope="module")
def trained(tiny_synth, tiny_erd, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalrun")
    # random output heads (not the zero-initialised default, which starts as the standing initial
    # pose) and free joints (not FK's constant bones): an almost untrained generator that is far
    # from the real motions
    res = train(compose_cfg(tiny_synth, tmp, "ablation=mdpc", "debug=limit", "trainer.limit_val_batches=0",
                            "sample_sheet=false", "model.zero_out=false", "model.pose_param=free"))
    return res["checkpoint"], tiny_erd, tmp


def test_evaluate_writes_the_table(trained, tiny_synth, tmp_path):
    ckpt, bundle, _ = trained
    out = tmp_path / "eval"
    ecfg = eval_cfg(f"ckpt={ckpt}", f"data.root={tiny_synth}", f"erd.path={bundle}", f"out={out}",
                    "splits=[test]", "num_samples=3", "max_windows=12", "reference_windows=60",
                    "progress=false", "collision.stride=2")
    res = evaluate(ecfg)
    r = res["splits"]["test"]
    assert r["windows"] == 12
    assert res["data_fingerprint"] == data_fingerprint(tiny_synth) and len(res["data_fingerprint"]) == 16
    # the names a sweep's objective is checked against before any trial: every produced one is known
    known = metric_names(ecfg.splits, ecfg.collision.radii_mm, ecfg.references.rows, ecfg.controls.rows)
    assert set(flat_metrics(res)) <= known, set(flat_metrics(res)) - known
    gen, gt = r["generated"], r["gt"]
    for row in (gen, gt):
        assert set(row["motion_fid"]) >= {"short", "mid", "long", "ave", "per_pair", "n_real", "n_fake"}
        assert row["non_collision"]["num_motions"] in (12, 36)
    assert gen["non_collision"]["num_motions"] == 36 and gt["non_collision"]["num_motions"] == 12
    # ground truth of the synthetic benchmark never penetrates furniture: about 1 at the small radius
    assert gt["non_collision"]["per_radius"]["30"] >= 0.9
    # an almost untrained generator is far from the real motions
    assert gen["motion_fid"]["ave"] > gt["motion_fid"]["ave"]
    d = gen["diversity"]
    assert len(d["traj_std_curve_m"]) == 64 and d["apd"] > 0 and d["ade"] > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["splits"]["test"]["generated"]["motion_fid"]["ave"] == pytest.approx(gen["motion_fid"]["ave"])
    md = (out / "results.md").read_text()
    assert "| mdpc |" in md and "| GT |" in md and "FID short" in md
    assert (out / "plots.png").read_bytes()[:4] == b"\x89PNG"
    # equal-count FID: one generated sample per window, as many clips as the GT row
    c = r["counts"]
    assert (c["generated_motions"], c["generated_motions_k1"], c["gt_motions"]) == (36, 12, 12)
    assert gen["motion_fid_k1"]["n_fake"] == gt["motion_fid"]["n_fake"] != gen["motion_fid"]["n_fake"]
    assert gen["motion_fid_k1"]["n_real"] == gen["motion_fid"]["n_real"]  # the same reference
    assert c["reference_windows"] == 60 and c["reference_exceeds_feature_dim"]  # the tiny ERDs are 32-d
    # what users see: the synthetic ground truth never enters furniture, walls or the floor
    assert gt["scene_collision"]["rate"] == 0.0 and gt["scene_collision"]["num_motions"] == 12
    assert gt["quality"]["below_floor"] == 0.0 and gt["quality"]["bone_len_std"] < 1e-6
    assert 0 < gt["quality"]["skating"] < 0.5 and gt["quality"]["jitter"] > 0
    assert gen["scene_collision"]["num_motions"] == 36 and gen["quality"]["num_motions"] == 36
    # an almost untrained generator stretches bones and jitters far more than real motion
    assert gen["quality"]["bone_len_std"] > 100 * gt["quality"]["bone_len_std"]
    assert gen["quality"]["jitter"] > gt["quality"]["jitter"]
    # the real first frame walks on from the condition pose: its jerk is the data's jitter, not a jump
    assert 0 < gt["quality"]["start_jerk"] < 3 * gt["quality"]["jitter"] < gen["quality"]["start_jerk"]
    mm = gt["diversity"]["multimodal"]
    assert mm["windows"] == 12 and 0 <= mm["windows_used"] <= 12
    refs = r["references"]
    assert list(refs) == ["straight_walk", "random_yaw", "standing_still", "frozen_limbs"]
    for row in refs.values():
        assert row["motion_fid"]["n_fake"] == gt["motion_fid"]["n_fake"] and row["non_collision"]["num_motions"] == 12
    still = refs["standing_still"]["quality"]
    assert still["skating"] == 0.0 and still["bone_len_std"] < 1e-9 and still["jitter"] < 1e-9
    assert refs["standing_still"]["scene_collision"]["rate"] == 0.0  # the real start pose is clear
    # a rigid yaw keeps bone lengths and jitter of the real motion
    assert refs["random_yaw"]["quality"]["jitter"] == pytest.approx(gt["quality"]["jitter"], rel=1e-4)  # float32 GT
    assert saved["splits"]["test"]["references"]["random_yaw"]["quality"] == refs["random_yaw"]["quality"]
    for label in ("| straight walk |", "| random yaw |", "| standing still |", "exact collision", "skating",
                  "FID ave (N)"):
        assert label in md
    fm = flat_metrics(res)
    for k in ("fid_k1_ave", "skating", "below_floor", "exact_collision", "bone_spread", "jitter", "gt_skating",
              "gt_exact_collision", "gt_below_floor", "gt_bone_spread", "gt_jitter", "gt_apd_multimodal_windows",
              "walk_fid_ave", "walk_nc_ave", "walk_exact_collision", "yaw_exact_collision", "still_skating"):
        assert f"test/{k}" in fm, k
    assert fm["test/gt_exact_collision"] == 0.0 and fm["test/still_skating"] == 0.0
    assert r["seconds"]["exact_collision"] < 5 and r["seconds"]["quality"] < 5
    # frozen limbs: the real path with a rigid body (no jitter of the limbs, the real floor contact lost)
    frozen = refs["frozen_limbs"]["quality"]
    assert frozen["bone_len_std"] < 1e-9 and frozen["jitter"] < 1e-9
    # the lowest sole of real walking stays near the floor; every row reports it
    assert 0.0 <= gt["quality"]["foot_height"] < 0.05 and "test/gen_foot_height" not in fm
    assert {"test/foot_height", "test/gt_foot_height", "test/frozen_foot_height"} <= set(fm)
    # the controls: the model's own samples turned, and drawn from another view's image
    ctl = r["controls"]
    assert list(ctl) == ["turned", "other_view"]
    for row in ctl.values():
        assert row["non_collision"]["num_motions"] == 36 and row["scene_collision"]["num_motions"] == 36
    # a turn about the vertical keeps what does not depend on the scene
    assert ctl["turned"]["quality"]["jitter"] == pytest.approx(gen["quality"]["jitter"], rel=1e-4)
    assert ctl["turned"]["quality"]["foot_height"] == pytest.approx(gen["quality"]["foot_height"], abs=1e-5)
    assert {"test/turned_exact_collision", "test/other_view_box_collision", "test/turned_nc_ave"} <= set(fm)
    # a turned sample does not continue its condition pose: no start jerk; another view's sample does
    assert "start_jerk" not in ctl["turned"]["quality"] and ctl["other_view"]["quality"]["start_jerk"] > 0
    assert {"test/start_jerk", "test/gt_start_jerk", "test/other_view_start_jerk"} <= set(fm)
    assert "start jerk (m/s²)" in md
    assert "| model turned by a random yaw (control) |" in md and "another view's image (control)" in md


def test_quality_table_layout():
    r = {"generated": {"name": "m", "motion_fid": {"ave": 12.34}, "motion_fid_k1": {"ave": 15.0},
                       "non_collision": {"mean": 0.9}, "diversity": {"apd": 2.5},
                       "quality": {"skating": 0.1, "below_floor": 0.2, "bone_len_std": 0.0123, "jitter": 3.456,
                                   "start_jerk": 21.74, "foot_height": 0.0314, "starts_forward": 0.357},
                       "scene_collision": {"rate": 0.25, "box_rate": 0.125}},
         "gt": {"name": "GT", "motion_fid": {"ave": 1.0}, "non_collision": {"mean": 1.0},
                "diversity": {"multimodal": {"apd": 1.5, "windows_used": 7}},
                "quality": {"skating": None, "below_floor": None, "bone_len_std": 0.0, "jitter": 1.0},
                "scene_collision": None},
         "references": {"standing_still": {"name": "standing still", "motion_fid": None, "non_collision": None,
                                           "quality": {}, "scene_collision": None}}}
    md = quality_table(r).splitlines()
    assert md[2] == "| m | 12.3 | 15.0 | 0.900 | 0.250 | 0.125 | 0.200 | 0.031 | 0.100 | 0.36 | 12.3 | 3.46 | 21.7 | 2.500 |"
    assert md[3] == "| GT | - | 1.0 | 1.000 | - | - | - | - | - | - | 0.0 | 1.00 | - | 1.500 (multimodal GT, 7 windows) |"
    assert md[4] == "| standing still | - | - | - | - | - | - | - | - | - | - | - | - | - |"


def test_select_motions_equals_direct_features(tiny_erd):
    from sgm.metrics.erd import load_erd_bundle
    from sgm.metrics.motion_fid import MotionFID, select_motions

    m = MotionFID(load_erd_bundle(tiny_erd))
    x = torch.randn(6, 64, 19, 3, generator=torch.Generator().manual_seed(0)).cumsum(1) * 0.01
    f = select_motions(m.features(x), [0, 3, 5])
    g = m.features(x[[0, 3, 5]])
    assert f["num_motions"] == 3 and set(f) == set(g)
    for k in g:
        if isinstance(k, tuple):
            torch.testing.assert_close(f[k], g[k], rtol=1e-4, atol=1e-5)
    a, b = m.clone(), m.clone()
    a.update_features(f, real=False)
    b.update(x[[0, 3, 5]], real=False)
    for k in ("fake_n_e16_c16", "fake_sum_e16_c16"):
        torch.testing.assert_close(getattr(a, k), getattr(b, k), rtol=1e-4, atol=1e-4)


def _strip_geometry(src, dst):
    """A copy of a processed root without scene geometry (as a real dataset stores it)."""
    import shutil
    from dataclasses import replace

    from sgm.data.format import load_sequence, save_sequence
    from sgm.data.io import read_index

    dst.mkdir()
    for f in ("index.json", "stats.json"):
        shutil.copy(src / f, dst / f)
    for e in read_index(src)["sequences"]:
        seq = load_sequence(src / e["file"])
        save_sequence(replace(seq, geometry=None, camera=None), dst / e["file"])


def test_without_stored_geometry_scene_metrics_are_null(trained, tiny_synth, tmp_path):
    ckpt, bundle, _ = trained
    root = tmp_path / "nogeom"
    _strip_geometry(tiny_synth, root)
    res = evaluate(eval_cfg(f"ckpt={ckpt}", f"data.root={root}", f"erd.path={bundle}", f"out={tmp_path / 'ev'}",
                            "splits=[test]", "num_samples=2", "max_windows=6", "reference_windows=60",
                            "progress=false", "collision.stride=4", "references.fid=false"))
    r = res["splits"]["test"]
    assert r["counts"]["windows_with_geometry"] == 0
    for row in (r["generated"], r["gt"], *r["references"].values()):
        assert row["scene_collision"] is None
        assert row["quality"]["skating"] is None and row["quality"]["below_floor"] is None
        assert row["quality"]["bone_len_std"] is not None
    assert r["references"]["straight_walk"]["motion_fid"] is None  # references.fid=false
    fm = flat_metrics(res)
    assert not any(k.endswith(("exact_collision", "skating", "below_floor")) for k in fm)
    assert "test/bone_spread" in fm and "test/gt_jitter" in fm and "test/walk_nc_ave" in fm
    assert "test/walk_fid_ave" not in fm
    md = (tmp_path / "ev" / "results.md").read_text()
    assert "no stored scene geometry" in md


def test_markdown_table_layout():
    row = {"name": "x", "motion_fid": {"short": 1.0, "mid": 2.0, "long": 3.0, "ave": 2.0},
           "non_collision": {"per_radius": {"30": 0.9, "45": 0.8, "60": 0.7}, "mean": 0.8}}
    md = markdown_table([row]).splitlines()
    assert md[2] == "| x | 1.0 | 2.0 | 3.0 | 2.0 | 0.900 | 0.800 | 0.700 | 0.800 |"


@pytest.mark.parametrize("args, needle", [
    (["ckpt=/no/such.ckpt"], "ckpt=/no/such.ckpt does not exist"),
    (["task=nope"], "task='nope' is not one of eval, train_erd"),
    ([], "ckpt is required"),
])
def test_cli_errors(tmp_path, args, needle):
    p = subprocess.run([sys.executable, "-m", "sgm.cli.eval", *args], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr


def test_missing_erd_bundle_is_one_line(trained, tiny_synth, tmp_path):
    ckpt, _, _ = trained
    p = subprocess.run([sys.executable, "-m", "sgm.cli.eval", f"ckpt={ckpt}", f"data.root={tiny_synth}",
                        f"erd.path={tmp_path}/none.pt"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "task=train_erd" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_a_malicious_checkpoint_runs_no_code(tmp_path):
    """A pickle whose unpickling would create a file: load_model refuses it, and no file appears."""
    import pickle

    from sgm.eval import load_model

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "payload": Evil()}, bad)
    with pytest.raises(ValueError, match="not a loadable SGM checkpoint"):
        load_model(bad)
    assert not marker.exists()
    raw = tmp_path / "raw.ckpt"
    raw.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(ValueError, match="not a loadable SGM checkpoint"):
        load_model(raw)
    assert not marker.exists()


def test_windows_are_cut_as_the_checkpoint_was_trained(tiny_synth, tiny_erd, tmp_path):
    """A model trained with another window step and source crop is evaluated on windows cut the
    same way; a different value is used only when given on purpose (and then recorded)."""
    from sgm.data.datamodule import WindowDataset
    from sgm.data.windows import WindowSpec

    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=m", "data.window_step=16", "data.crop_px=40",
                            "max_batches=1", "trainer.limit_val_batches=0", "sample_sheet=false",
                            "quick_eval.windows=0", "checkpoint_every=null"))
    quick = ["splits=[test]", "num_samples=1", "max_windows=100000", "reference_windows=30", "progress=false",
             "collision.stride=4", "multimodal.enabled=false", "references.rows=[]", f"erd.path={tiny_erd}",
             f"data.root={tiny_synth}", f"ckpt={res['checkpoint']}"]
    n = {step: len(WindowDataset(tiny_synth, "test", WindowSpec(65, step, 40, 32))) for step in (5, 16)}
    assert n[5] > n[16]
    got = evaluate(eval_cfg(*quick, f"out={tmp_path}/e1"))
    assert got["windows"] == {"window_length": 65, "crop_size": 32, "window_step": 16, "window_step_from": "ckpt",
                              "crop_px": 40, "crop_px_from": "ckpt"}
    assert got["splits"]["test"]["windows"] == n[16]
    over = evaluate(eval_cfg(*quick, f"out={tmp_path}/e2", "data.window_step=5", "data.crop_px=null"))
    assert over["windows"]["window_step"] == 5 and over["windows"]["window_step_from"] == "override"
    assert over["windows"]["crop_px"] is None and over["windows"]["crop_px_from"] == "override"
    assert over["splits"]["test"]["windows"] == len(WindowDataset(tiny_synth, "test", WindowSpec(65, 5, None, 32)))


def test_each_evaluation_batch_draws_its_own_latents(trained, tiny_synth, tmp_path, monkeypatch):
    """Batches sampled with one seed would give window b of every batch the same GP latent
    (correlated samples across the test set): every batch's latents must differ."""
    import sgm.models.generators as G
    from sgm.training.module import SGMModule

    calls = []
    sample, draw = SGMModule.sample, G.sample_gp_latent

    def recording_sample(self, *a, **k):
        calls.append([])
        return sample(self, *a, **k)

    def recording_draw(*a, **k):
        z = draw(*a, **k)
        if calls:
            calls[-1].append(z.detach().clone())
        return z

    monkeypatch.setattr(SGMModule, "sample", recording_sample)
    monkeypatch.setattr(G, "sample_gp_latent", recording_draw)
    ckpt, bundle, _ = trained
    evaluate(eval_cfg(f"ckpt={ckpt}", f"data.root={tiny_synth}", f"erd.path={bundle}", f"out={tmp_path}/e",
                      "splits=[test]", "num_samples=2", "max_windows=6", "batch_size=2", "reference_windows=30",
                      "progress=false", "collision.stride=4", "multimodal.enabled=false", "references.rows=[]",
                      "controls.rows=[other_view]"))
    # per batch: the model's samples, then the other-view control with the very same latents
    assert len(calls) == 6 and all(calls)
    for own, other in zip(calls[0::2], calls[1::2]):
        assert all(torch.equal(a, b) for a, b in zip(own, other))
    calls = calls[0::2]
    first = [c[0] for c in calls]
    assert len({tuple(z.shape) for z in first}) == 1
    for i in range(3):
        for j in range(i + 1, 3):
            assert not torch.equal(first[i], first[j]), (i, j)


def test_configured_radii_reach_every_table(trained, tiny_synth, tmp_path):
    """collision.radii_mm is read by every table: results.md, the flat metric names, the wandb table
    and the sweep report's paper table (no table keeps the default 30/45/60)."""
    from sgm.eval.columns import paper_columns
    from sgm.sweep.report import group_rows, markdown

    ckpt, bundle, _ = trained
    ecfg = eval_cfg(f"ckpt={ckpt}", f"data.root={tiny_synth}", f"erd.path={bundle}", f"out={tmp_path / 'ev'}",
                    "splits=[test]", "num_samples=2", "max_windows=6", "reference_windows=60", "progress=false",
                    "collision.stride=4", "collision.radii_mm=[25,50]", "multimodal.enabled=false")
    res = evaluate(ecfg)
    head = (tmp_path / "ev" / "results.md").read_text().split("| run | FID short", 1)[1].splitlines()[0]
    assert "NC 25mm | NC 50mm | NC ave" in head and "30mm" not in head
    fm = flat_metrics(res)
    assert {"test/nc_25mm", "test/nc_50mm"} <= set(fm) and "test/nc_30mm" not in fm
    assert {"test/nc_25mm", "test/nc_50mm"} <= metric_names(ecfg.splits, ecfg.collision.radii_mm, [])
    cols, data = wandb_rows(res)
    assert cols[-3:] == ["nc_25mm", "nc_50mm", "nc_ave"] and data[0][-3] == pytest.approx(fm["test/nc_25mm"])
    pc = paper_columns(ecfg.collision.radii_mm)
    rows = group_rows([{"number": 0, "params": {"ablation": "mdpc"}, "metrics": fm}], ["ablation"], "test", pc)
    table = markdown(rows, pc).splitlines()
    assert "NC 25mm | NC 50mm | NC ave ↑" in table[0] and f"{fm['test/nc_50mm']:.3f}" in table[2]
