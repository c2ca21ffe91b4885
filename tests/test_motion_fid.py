"""Motion FID (sgm.metrics.motion_fid): agreement with a direct computation, DDP-style merging,
and the sanity anchors of shared/reference/metrics.md on the tiny synthetic benchmark."""

import math
import warnings

import pytest
import torch

from sgm.metrics.erd import ERD, ERDBundle, MotionNorm, load_window_motions, motion_frame_features, train_erd_bundle
from sgm.metrics.frechet import frechet_distance, gaussian_from_features
from sgm.metrics.motion_fid import (
    CLIP_LENGTHS,
    MotionFID,
    extract_clip_features,
    flatten_motion_fid,
    motion_fid,
    motion_fid_from_features,
    pair_key,
)

TINY = {"enc": 24, "lstm": 24, "layers": 2, "dec": (24, 16)}


def walk_motions(n, T=64, J=19, seed=0, amp=0.1):
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T, dtype=torch.float32)
    base = torch.randn(J, 3, generator=torch.Generator().manual_seed(123)) * 0.3
    phase = torch.rand(n, 1, generator=g) * 6.28
    swing = torch.sin(t[None] * 0.3 + phase)[..., None, None]
    poses = base + amp * swing * torch.randn(n, 1, J, 3, generator=g)
    root = torch.stack([0.03 * t.expand(n, T), torch.zeros(n, T), 3.0 + 0.01 * t.expand(n, T)], dim=-1)
    return poses + root[:, :, None] + 0.5 * torch.randn(n, 1, 1, 3, generator=g)


@pytest.fixture(scope="module")
def rand_bundle():
    """Untrained ERDs (seeded) with a norm fitted on hand-made motions: enough for the algebra."""
    frames = motion_frame_features(walk_motions(32), 12)
    models, norms = {}, {}
    for i, L in enumerate((16, 32, 64)):
        torch.manual_seed(i)
        models[L] = ERD(frames.shape[-1], **TINY)
        norms[L] = MotionNorm.fit(frames)
    return ERDBundle(models, norms, {"joint_set": "GTA19", "root": 12, "num_joints": 19, "fps": 30.0})


def direct(bundle, real, fake, clip_lengths=CLIP_LENGTHS):
    """Per-key FID straight from feature sets (gaussian_from_features + frechet_distance)."""
    fr, ff = extract_clip_features(bundle, real, clip_lengths), extract_clip_features(bundle, fake, clip_lengths)
    out = {}
    for (e, c), a in fr.items():
        mu1, s1 = gaussian_from_features(a)
        mu2, s2 = gaussian_from_features(ff[(e, c)])
        out[pair_key(e, c)] = float(frechet_distance(mu1, s1, mu2, s2))
    return out, fr


def test_metric_equals_direct_computation(rand_bundle):
    real, fake = walk_motions(40, seed=1), walk_motions(20, seed=2, amp=0.2)
    metric = MotionFID(rand_bundle)
    for chunk in real.split(16):
        metric.update(chunk, real=True)
    for chunk in fake.split(7):
        metric.update(chunk, real=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(RuntimeWarning, match="rank-deficient"):  # clip64: 20 generated clips, 24 dims
            metric.compute()
        warnings.simplefilter("ignore", RuntimeWarning)
        res = metric.compute()
    ref, fr = direct(rand_bundle, real, fake)
    assert set(res["fid"]) == set(ref) and len(ref) == 18
    for k, v in ref.items():
        assert math.isclose(float(res["fid"][k]), v, rel_tol=1e-6, abs_tol=1e-8), k
    for (e, c), a in fr.items():
        assert res["n_real"][pair_key(e, c)] == 40 * (64 // c) == a.shape[0]
        assert res["n_fake"][pair_key(e, c)] == 20 * (64 // c)
        assert res["rank_deficient"][pair_key(e, c)] == (c == 64)
    mean = lambda ks: sum(ref[k] for k in ks) / len(ks)
    keys = lambda lens: [pair_key(e, c) for e in (16, 32, 64) for c in lens]
    assert math.isclose(float(res["short"]), mean(keys((2, 4))), rel_tol=1e-6)
    assert math.isclose(float(res["mid"]), mean(keys((8, 16))), rel_tol=1e-6)
    assert math.isclose(float(res["long"]), mean(keys((32, 64))), rel_tol=1e-6)
    assert math.isclose(float(res["ave"]), mean(list(ref)), rel_tol=1e-6)
    for c in CLIP_LENGTHS:
        assert math.isclose(float(res["per_clip_len"][f"clip{c}"]), mean(keys((c,))), rel_tol=1e-6)
    assert res["any_rank_deficient"] and res["feature_dim"] == {"erd16": 24, "erd32": 24, "erd64": 24}
    # the one-shot helpers agree too
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        one = motion_fid(rand_bundle, real, fake)
    assert math.isclose(float(one["ave"]), float(res["ave"]), rel_tol=1e-6)
    flat = flatten_motion_fid(res)
    assert flat["motion_fid/ave"] == float(res["ave"]) and "motion_fid/erd16/clip8" in flat
    assert "motion_fid/clip2" in flat


@pytest.mark.parametrize("T", [64, 65, 40])
def test_shared_runs_equal_per_clip_features(rand_bundle, T):
    x = walk_motions(5, T=T, seed=7)
    feats = extract_clip_features(rand_bundle, x, (2, 4, 6, 8, 16, 32, 64))
    assert {c for _, c in feats} == {c for c in (2, 4, 6, 8, 16, 32, 64) if c <= T}
    for (e, c), f in feats.items():
        torch.testing.assert_close(f, rand_bundle.features(x, e, c), atol=2e-6, rtol=1e-5)


def test_merge_states_equals_single_instance(rand_bundle):
    real, fake = walk_motions(24, seed=3), walk_motions(20, seed=4, amp=0.3)
    full, a, b = MotionFID(rand_bundle), MotionFID(rand_bundle), MotionFID(rand_bundle)
    full.update(real, real=True)
    full.update(fake, real=False)
    a.update(real[:10], real=True)
    a.update(fake[:5], real=False)
    b.update(real[10:], real=True)
    b.update(fake[5:], real=False)
    # simulate the DDP reduction by hand: sum every state
    summed = MotionFID(rand_bundle)
    for name in summed._defaults:
        setattr(summed, name, getattr(a, name) + getattr(b, name))
    a.merge_state(b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r_full, r_merged, r_summed = full.compute(), a.compute(), summed.compute()  # summed: no update()
    for k, v in r_full["fid"].items():
        assert math.isclose(float(r_merged["fid"][k]), float(v), rel_tol=1e-6, abs_tol=1e-9), k
        assert math.isclose(float(r_summed["fid"][k]), float(v), rel_tol=1e-6, abs_tol=1e-9), k
    assert r_merged["n_real"] == r_full["n_real"] and r_merged["n_fake"] == r_full["n_fake"]


def test_metric_housekeeping(rand_bundle):
    metric = MotionFID(rand_bundle, clip_lengths=(2, 4, 32, 64))
    assert not any(k.startswith("_bundle") or "lstm" in k for k in metric.state_dict())
    metric.train()
    assert all(not m.training for m in metric.bundle.models.values())
    assert all(not p.requires_grad for m in metric.bundle.models.values() for p in m.parameters())
    assert metric.bundle.models[16] is not rand_bundle.models[16]  # the metric owns a copy
    for name in metric._defaults:
        st = getattr(metric, name)
        assert st.dtype == (torch.long if "_n_" in name or name.startswith("skipped") else torch.float64)
    # clip lengths longer than the motions are skipped with a note
    metric.update(walk_motions(20, T=16, seed=5), real=True)
    metric.update(walk_motions(20, T=16, seed=6), real=False)
    res = metric.compute()
    assert set(res["fid"]) == {pair_key(e, c) for e in (16, 32, 64) for c in (2, 4)}
    assert any("clip32" in n and "40 motion" in n for n in res["notes"])
    assert any(n.startswith("erd16/clip64: no value") for n in res["notes"])
    assert math.isnan(float(res["long"])) and math.isfinite(float(res["ave"]))
    assert res["n_real"]["erd16/clip64"] == 0
    with pytest.raises(ValueError, match="joints"):
        metric.update(torch.zeros(2, 64, 21, 3), real=True)
    with pytest.raises(ValueError):
        MotionFID(rand_bundle, clip_lengths=(1, 2))
    with pytest.raises(ValueError):
        MotionFID(rand_bundle, extractor_lengths=(8,))
    metric.reset()
    assert int(metric.real_n_e16_c2) == 0 and int(metric.skipped_c32) == 0


def test_direct_from_features_handles_missing_pairs():
    g = torch.Generator().manual_seed(0)
    real = {(16, 2): torch.randn(50, 4, generator=g), (16, 4): torch.randn(1, 4, generator=g)}
    fake = {(16, 2): torch.randn(60, 4, generator=g) + 1, (16, 4): torch.randn(9, 4, generator=g)}
    res = motion_fid_from_features(real, fake)
    assert set(res["fid"]) == {"erd16/clip2"} and any("erd16/clip4" in n for n in res["notes"])
    assert math.isclose(float(res["short"]), float(res["fid"]["erd16/clip2"]))
    assert not res["any_rank_deficient"]


# ---------------------------------------------------------------------------- sanity anchors
@pytest.fixture(scope="module")
def trained(tiny_synth):
    """Two small ERDs (16 and 32 frames) trained for a few seconds on the tiny benchmark.

    The held-out real set is the val split: same scenes as train (tiny's test split is a single
    unseen scene, a genuine distribution shift for ERDs trained on two scenes)."""
    bundle, _ = train_erd_bundle(tiny_synth, lengths=(16, 32), epochs=8, max_clips=None, batch_size=32, lr=3e-3,
                                 save=False, progress=False, enc=48, lstm=64, layers=1, dec=(48, 24))
    train, _ = load_window_motions(tiny_synth, "train")
    val, _ = load_window_motions(tiny_synth, "val")
    return bundle, torch.from_numpy(train), torch.from_numpy(val)


def _fid(reference, fake):
    m = reference.clone()  # the real statistics are computed once
    m.update(fake, real=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return m.compute()


def test_sanity_anchors(trained):
    bundle, train, held_out = trained
    assert held_out.shape[0] > 64  # more clips than feature dimensions at every clip length
    ref_held_out, ref_train = MotionFID(bundle), MotionFID(bundle)
    ref_held_out.update(held_out, real=True)
    ref_train.update(train, real=True)
    itself = _fid(ref_held_out, held_out)
    assert all(abs(float(v)) < 1e-6 for v in itself["fid"].values())
    real_real = float(_fid(ref_train, held_out)["ave"])
    g = torch.Generator().manual_seed(0)
    perm = torch.randperm(19, generator=g)
    shuffled = float(_fid(ref_train, held_out[:, :, perm])["ave"])
    noisy = [float(_fid(ref_train, held_out + s * torch.randn(held_out.shape, generator=g))["ave"])
             for s in (0.1, 0.2, 0.4)]
    assert shuffled > 5 * real_real, (real_real, shuffled)
    assert 1.3 * real_real < noisy[0] < noisy[1] < noisy[2], (real_real, noisy)
    assert noisy[2] > 2 * real_real, (real_real, noisy)
