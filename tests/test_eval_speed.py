"""The fast evaluation paths give the values of the plain ones: bf16 ERD features, the cached
reference, the feature thread, and the window bootstrap (whose all-ones replicate is the point
estimate)."""

import numpy as np
import pytest
import torch

from sgm.data.windows import WindowSpec
from sgm.eval.evaluate import evaluate
from sgm.metrics.bootstrap import (FoldedFeatureSums, bootstrap_weights, centred, fid_replicates, fold_assignment,
                                   fold_sums, percentile_interval, ratio_replicates, summary)
from sgm.metrics.erd import load_erd_bundle, load_window_motions
from sgm.metrics.motion_fid import MotionFID, reference_cache_path, reference_fid
from helpers import eval_cfg
from test_eval import trained  # noqa: F401  (module fixture)


@pytest.fixture(scope="module")
def motions(tiny_synth):
    m, _ = load_window_motions(tiny_synth, "train", max_windows=160, seed=0)
    return torch.from_numpy(m)


def test_bf16_features_keep_motion_fid_within_one_percent(tiny_erd, motions):
    bundle = load_erd_bundle(tiny_erd)
    fake = motions[80:] + 0.02 * torch.randn(motions[80:].shape, generator=torch.Generator().manual_seed(0))
    vals = {}
    for amp in (None, "bf16"):
        fid = MotionFID(bundle, amp=amp)
        fid.update(motions[:80], real=True)
        fid.update(fake, real=False)
        vals[amp] = fid.compute()
    assert float(vals["bf16"]["ave"]) == pytest.approx(float(vals[None]["ave"]), rel=0.01)
    for k, v in vals[None]["fid"].items():
        assert float(vals["bf16"]["fid"][k]) == pytest.approx(float(v), rel=0.02, abs=1e-3), k
    with pytest.raises(ValueError, match="amp must be one of"):
        MotionFID(bundle, amp="fp8")
    # two threads over halves of the batch: the same features, in the same (motion-major) order
    one, two = MotionFID(bundle).features(fake[:24]), MotionFID(bundle, workers=2).features(fake[:24])
    for k, v in one.items():
        assert torch.equal(v, two[k]) if isinstance(v, torch.Tensor) else v == two[k], k


@pytest.mark.parametrize("fast", [True, False])
def test_auto_amp_takes_bf16_only_where_the_cpu_runs_it_natively(tiny_synth, tiny_erd, monkeypatch, fast):
    """On an AVX2-only CPU bf16 autocast is a scalar fallback (11x slower for the ERD features):
    "auto", the configs' default, must then run float32, and its cache files say which it ran."""
    from sgm.metrics import erd
    from sgm.metrics.motion_fid import reference_cache_path

    monkeypatch.setattr(erd.torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: fast)
    assert erd.bf16_is_fast() is fast
    assert MotionFID(load_erd_bundle(tiny_erd), amp="auto").amp == ("bf16" if fast else None)
    auto = reference_cache_path(tiny_erd, tiny_synth, WindowSpec(), 50, 3, amp="auto")  # a path; nothing written
    assert auto == reference_cache_path(tiny_erd, tiny_synth, WindowSpec(), 50, 3, amp="bf16" if fast else None)
    assert auto.name.endswith("_bf16.pt" if fast else "_fp32.pt")


def test_shipped_configs_default_to_auto_amp():
    from sgm.config import compose

    assert compose("eval").erd.amp == "auto" and compose("train").quick_eval.amp == "auto"


def test_reference_cache_returns_the_fresh_sums(tiny_synth, tiny_erd, tmp_path):
    import shutil

    bp = tmp_path / "erd_bundle.pt"
    shutil.copy(tiny_erd, bp)  # the cache lands beside this copy, not beside the shared fixture
    bundle = load_erd_bundle(bp)
    spec = WindowSpec()
    fresh, info = reference_fid(bundle, bp, tiny_synth, spec, 50, seed=3)
    assert not info["cached"] and info["windows"] == 50
    path = reference_cache_path(bp, tiny_synth, spec, 50, 3)
    assert path.is_file() and path.parent == tmp_path
    again, info2 = reference_fid(bundle, bp, tiny_synth, spec, 50, seed=3)
    assert info2["cached"] and info2["windows"] == 50
    for k in fresh._defaults:
        assert torch.equal(getattr(fresh, k), getattr(again, k)), k
    # another seed, count or precision is another file
    assert reference_cache_path(bp, tiny_synth, spec, 50, 4) != path
    assert reference_cache_path(bp, tiny_synth, spec, 51, 3) != path
    assert reference_cache_path(bp, tiny_synth, spec, 50, 3, amp="bf16") != path
    # a corrupted cache is rebuilt, never trusted
    path.write_bytes(b"not a torch file")
    rebuilt, info3 = reference_fid(bundle, bp, tiny_synth, spec, 50, seed=3)
    assert not info3["cached"]
    for k in fresh._defaults:
        assert torch.equal(getattr(fresh, k), getattr(rebuilt, k)), k


def test_fold_sums_and_the_all_ones_replicate_reproduce_compute(tiny_erd, motions):
    bundle = load_erd_bundle(tiny_erd)
    ref = MotionFID(bundle)
    ref.update(motions[:80], real=True)
    direct = ref.clone()
    fake = motions[80:] + 0.05 * torch.randn(motions[80:].shape, generator=torch.Generator().manual_seed(1))
    direct.update(fake, real=False)
    folds = fold_assignment(80, 8, seed=0)
    assert sorted(torch.bincount(folds).tolist()) == [10] * 8  # equal folds
    folded = FoldedFeatureSums(ref, 8)
    for s in range(0, 80, 16):  # in batches, as evaluate feeds it
        folded.update(ref.features(fake[s:s + 16]), folds[s:s + 16])
    merged = folded.into(ref.clone())
    assert float(merged.compute()["ave"]) == pytest.approx(float(direct.compute()["ave"]), rel=1e-9)
    w = torch.cat([torch.ones(1, 8, dtype=torch.float64), bootstrap_weights(8, 30, seed=0)])
    reps = fid_replicates(ref, folded, w)
    assert reps["ave"][0] == pytest.approx(float(direct.compute()["ave"]), rel=1e-6)
    for g in ("short", "mid", "long"):
        assert reps[g][0] == pytest.approx(float(direct.compute()[g]), rel=1e-6)
    assert np.std(reps["ave"][1:]) > 0  # resampling moves the value
    # a replicate that draws one fold twice equals the metric of that multiset of windows
    w2 = torch.ones(1, 8, dtype=torch.float64)
    w2[0, 0], w2[0, 1] = 2.0, 0.0
    keep = torch.cat([(folds == 0).nonzero().flatten(), (folds == 0).nonzero().flatten(),
                      *[(folds == k).nonzero().flatten() for k in range(2, 8)]])
    manual = ref.clone()
    manual.update(fake[keep], real=False)
    assert fid_replicates(ref, folded, w2)["ave"][0] == pytest.approx(float(manual.compute()["ave"]), rel=1e-6)


def test_bootstrap_helpers():
    w = bootstrap_weights(5, 100, seed=2)
    assert w.shape == (100, 5) and torch.all(w.sum(1) == 5)
    assert torch.equal(w, bootstrap_weights(5, 100, seed=2)) and not torch.equal(w, bootstrap_weights(5, 100, 3))
    v = torch.tensor([1.0, 0.0, 1.0, float("nan"), 1.0, 0.0])
    f = torch.tensor([0, 0, 1, 1, 2, 2])
    num, den = fold_sums(v, f, 3)
    assert num.tolist() == [1.0, 1.0, 1.0] and den.tolist() == [2.0, 1.0, 2.0]
    r = ratio_replicates(num, den, torch.tensor([[1.0, 1.0, 1.0], [0.0, 3.0, 0.0]]))
    assert r[0] == pytest.approx(3 / 5) and r[1] == pytest.approx(1.0)
    lo, hi = percentile_interval(np.arange(101.0), 0.9)
    assert (lo, hi) == (pytest.approx(5.0), pytest.approx(95.0))
    with pytest.raises(ValueError, match="exceeds"):
        fold_assignment(3, 5, 0)
    # replicates biased above the point (fewer distinct windows): the interval is centred on it
    s = summary(np.array([11.0, 12.0, 13.0, 12.0]), 10.0, level=0.5)
    assert s["lo"] < 10.0 < s["hi"] and s["hi"] - s["lo"] == pytest.approx(np.quantile([11, 12, 13, 12], 0.75)
                                                                           - np.quantile([11, 12, 13, 12], 0.25))
    assert centred([1.0, 3.0, float("nan")], 0.0)[:2].tolist() == [-1.0, 1.0]


def test_evaluate_fast_paths_agree_and_the_interval_holds_the_point(trained, tiny_synth, tmp_path):  # noqa: F811
    ckpt, bundle, _ = trained
    common = [f"ckpt={ckpt}", f"data.root={tiny_synth}", f"erd.path={bundle}", "splits=[test]", "num_samples=2",
              "max_windows=16", "reference_windows=60", "progress=false", "collision.stride=2",
              "multimodal.enabled=false"]
    plain = evaluate(eval_cfg(*common, f"out={tmp_path / 'a'}", "feature_thread=false", "erd.amp=null",
                              "cache_reference=false"))
    fast = evaluate(eval_cfg(*common, f"out={tmp_path / 'b'}", "erd.amp=null", "bootstrap.replicates=40",
                             "bootstrap.folds=4"))
    a, b = plain["splits"]["test"], fast["splits"]["test"]
    for row in ("generated", "gt"):
        assert b[row]["motion_fid"]["ave"] == pytest.approx(a[row]["motion_fid"]["ave"], rel=1e-6)
        assert b[row]["non_collision"]["table"] == a[row]["non_collision"]["table"]
    assert b["generated"]["motion_fid_k1"]["ave"] == pytest.approx(a["generated"]["motion_fid_k1"]["ave"], rel=1e-6)
    for r in a["references"]:
        assert b["references"][r]["motion_fid"]["ave"] == pytest.approx(a["references"][r]["motion_fid"]["ave"],
                                                                         rel=1e-6)
    assert a["bootstrap"] is None
    bs = b["bootstrap"]
    # whole test sequences in the folds: as many folds as asked for, or the number of sequences when fewer
    assert bs["replicates"] == 40 and bs["unit"] == "sequence" and bs["folds"] == min(4, bs["sequences"]) >= 2
    for key, point in (("fid_ave", a["generated"]["motion_fid"]["ave"]),
                       ("nc_ave", a["generated"]["non_collision"]["mean"]),
                       ("exact_collision", a["generated"]["scene_collision"]["rate"])):
        s = bs[key]
        assert s["value"] == pytest.approx(point, rel=1e-6), key
        assert len(s["replicates"]) == 40 and s["lo"] <= s["hi"]
    assert bs["fid_ave"]["lo"] < bs["fid_ave"]["hi"]  # windows differ, so the interval has width
    for r, row in bs["references"].items():  # reference rows: same draws, so differences are paired
        assert row["nc_ave"]["value"] == pytest.approx(a["references"][r]["non_collision"]["mean"], rel=1e-9), r
        assert len(row["nc_ave"]["replicates"]) == 40
    assert bs["references"]["standing_still"]["exact_collision"]["replicates"] == [0.0] * 40
    # the same seed deals the same folds and draws: a second run gives the same interval
    again = evaluate(eval_cfg(*common, f"out={tmp_path / 'c'}", "erd.amp=null", "bootstrap.replicates=40",
                              "bootstrap.folds=4"))
    assert again["splits"]["test"]["bootstrap"]["fid_ave"]["replicates"] == pytest.approx(bs["fid_ave"]["replicates"])
    assert again["reference_cached"]  # the second run read the reference sums from the cache
