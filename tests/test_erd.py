"""ERD feature extractors: features, clips, training, bundles (sgm.metrics.erd)."""

import contextlib
import numpy as np
import pytest
import torch

from sgm.metrics.erd import (
    CPU_WIDTHS,
    ERD,
    PAPER_WIDTHS,
    ERDBundle,
    MotionNorm,
    cut_clips,
    default_bundle_path,
    fit_erd,
    load_erd_bundle,
    load_window_motions,
    motion_frame_features,
    noise_curriculum,
    save_erd_bundle,
    train_erd,
    train_erd_bundle,
)
from sgm.skeleton import get_joint_set

TINY = {"enc": 24, "lstm": 32, "layers": 2, "dec": (24, 16)}


def walk_motions(n=48, T=64, J=19, seed=0):
    """Hand-made motions: a sinusoidal pose on a straight walk, random phase/speed/offset."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(J, 3, generator=g) * 0.3
    t = torch.arange(T, dtype=torch.float32)
    phase = torch.rand(n, 1, generator=g) * 6.28
    speed = 0.02 + 0.02 * torch.rand(n, 1, generator=g)
    swing = torch.sin(t[None] * 0.3 + phase)  # (n, T)
    poses = base[None, None] + 0.1 * swing[..., None, None] * torch.randn(J, 3, generator=g)
    root = torch.stack([speed * t, torch.zeros(n, T), 3.0 + speed * t * 0.5], dim=-1)
    x = poses + root[:, :, None] + torch.randn(n, 1, 1, 3, generator=g)
    x[:, :, 12] = root[:, :, :] + x[:, :1, 12] - root[:, :1]  # root joint (GTA19 root = 12) on the path
    return x


def test_widths_defaults():
    m = ERD(60)
    assert (m.enc_dim, m.lstm_dim, m.num_layers, m.dec_dims) == (500, 1000, 2, (500, 100))
    assert PAPER_WIDTHS["lstm"] == 1000 and CPU_WIDTHS == {"enc": 128, "lstm": 256, "layers": 2, "dec": (128, 64)}
    assert get_joint_set("GTA19").root == 12


def test_frame_features_and_clips():
    x = walk_motions(3, T=10)
    f = motion_frame_features(x, root=12)
    assert f.shape == (3, 10, 19 * 3 + 3)
    assert torch.all(f[:, 0, -3:] == 0)
    torch.testing.assert_close(f[:, 1:, -3:], x[:, 1:, 12] - x[:, :-1, 12])
    assert torch.all(f[:, :, 36:39] == 0)  # root row of the root-relative pose
    # translation invariance
    torch.testing.assert_close(motion_frame_features(x + torch.tensor([5.0, -2.0, 1.0]), 12), f,
                               atol=1e-5, rtol=0)
    # clips: aligned to the last frame, non-overlapping
    c = cut_clips(x, 4)
    assert c.shape == (3 * 2, 4, 19, 3)
    torch.testing.assert_close(c[0], x[0, 2:6])
    torch.testing.assert_close(c[1], x[0, 6:10])
    assert cut_clips(torch.zeros(2, 65, 19, 3), 64).shape == (2, 64, 19, 3)
    assert cut_clips(x, 16).shape[0] == 0


def test_features_deterministic_eval_mode():
    torch.manual_seed(0)
    m = ERD(12, enc=16, lstm=20, layers=2, dec=(8, 8), dropout=0.5)
    x = torch.randn(5, 7, 12)
    m.train()
    a = m.features(x)
    assert m.training  # the mode is restored
    assert not torch.equal(m(x), m(x))  # dropout acts in training mode...
    m.eval()
    b = m.features(x)
    m.train()
    c = m.features(x)
    assert a.shape == (5, 20)
    assert torch.equal(a, b) and torch.equal(a, c)  # ... but features always use eval mode
    # zero initial state: the last frame's state of a 2-frame clip equals a fresh run on it
    torch.testing.assert_close(m.features(x[:, :2]), m.features(x[:, :2].clone()))
    assert not a.requires_grad


def test_fit_loss_goes_down_and_deterministic():
    clips = cut_clips(walk_motions(48), 16)
    kw = dict(epochs=5, batch_size=16, lr=3e-3, seed=3, progress=False, **TINY)
    m1, n1, h1 = fit_erd(clips, 12, **kw)
    assert len(h1["loss"]) == 5 and len(h1["clean_loss"]) == 6
    assert h1["clean_loss"][-1] < 0.5 * h1["clean_loss"][0] and h1["loss"][-1] < h1["loss"][0]
    assert h1["noise"] == noise_curriculum(5) and h1["noise"][0] < h1["noise"][-1]
    m2, n2, h2 = fit_erd(clips, 12, **kw)
    assert h1["loss"] == h2["loss"]
    for (k, v), (_, w) in zip(m1.state_dict().items(), m2.state_dict().items()):
        assert torch.equal(v, w), k
    assert torch.equal(n1.mean, n2.mean) and torch.all(n1.std >= 1e-3)
    assert not any(p.requires_grad for p in m1.parameters())
    # other schedules: constant and per-epoch list (last value held)
    _, _, h3 = fit_erd(clips[:16], 12, epochs=3, noise_schedule=[0.0, 0.1], progress=False, **TINY)
    assert h3["noise"] == [0.0, 0.1, 0.1]


def test_foreach_adam_trains_the_weights_of_the_per_tensor_loop(monkeypatch):
    """fit_erd's Adam runs foreach (faster); the claim is that it changes no bit of the weights."""
    clips = cut_clips(walk_motions(48), 16)
    kw = dict(epochs=2, batch_size=16, seed=1, progress=False, **TINY)
    fast, _, h_fast = fit_erd(clips, 12, **kw)
    adam = torch.optim.Adam
    monkeypatch.setattr(torch.optim, "Adam", lambda params, **a: adam(params, **{**a, "foreach": False}))
    slow, _, h_slow = fit_erd(clips, 12, **kw)
    assert h_fast["loss"] == h_slow["loss"] and h_fast["clean_loss"][-1] < h_fast["clean_loss"][0]
    for (k, a), b in zip(fast.state_dict().items(), slow.state_dict().values()):
        assert torch.equal(a, b), k


def test_train_erd_on_tiny_synth(tiny_synth):
    motions, info = load_window_motions(tiny_synth, "train")
    assert motions.shape[1:] == (64, 19, 3) and info["joint_set"] == "GTA19" and info["fps"] == 30.0
    m, norm, h = train_erd(tiny_synth, 32, epochs=2, batch_size=64, max_clips=200, progress=False, **TINY)
    assert h["num_clips"] == 200 and h["clip_len"] == 32
    assert h["clean_loss"][-1] < h["clean_loss"][0]
    assert h["data"]["index_hash"] == info["index_hash"]
    with pytest.raises(ValueError):
        train_erd(tiny_synth, 65, epochs=1, progress=False)


@pytest.fixture(scope="module")
def small_bundle(tiny_synth):
    """A bundle saved at its default place inside the session's shared tiny benchmark, removed
    again afterwards so that no other test sees it."""
    bundle, path = train_erd_bundle(tiny_synth, lengths=(16, 32), epochs=1, max_clips=64, save=True,
                                    progress=False, **TINY)
    yield bundle, path
    path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # only if nothing else was put there
        path.parent.rmdir()


def test_bundle_metadata(small_bundle, tiny_synth):
    bundle, path = small_bundle
    assert path == default_bundle_path(tiny_synth) and path.is_file()
    assert bundle.lengths == (16, 32) and bundle.joint_set == "GTA19" and bundle.fps == 30.0
    assert bundle.meta["widths"]["lstm"] == 32 and bundle.meta["data"]["index_hash"]
    assert bundle.meta["lengths"] == [16, 32] and bundle.num_joints == 19 and bundle.root == 12


def test_bundle_round_trip(small_bundle, tmp_path):
    bundle, path = small_bundle
    x = walk_motions(6)
    loaded = load_erd_bundle(path, joint_set="GTA19")
    for L in (16, 32):
        for c in (2, 8, None):
            a, b = bundle.features(x, L, c), loaded.features(x, L, c)
            assert torch.equal(a, b)
    assert loaded.meta == load_erd_bundle(save_erd_bundle(loaded, tmp_path / "b.pt")).meta
    assert all(not m.training for m in loaded.models.values())


def test_bundle_errors(small_bundle, tmp_path):
    bundle, path = small_bundle
    with pytest.raises(ValueError) as e:
        load_erd_bundle(path, joint_set="PROX16")
    assert "GTA19" in str(e.value) and "PROX16" in str(e.value) and "\n" not in str(e.value)
    bad = tmp_path / "corrupt.pt"
    data = path.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError) as e:
        load_erd_bundle(bad)
    assert "not a readable ERD bundle" in str(e.value) and "\n" not in str(e.value)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not an ERD bundle"):
        load_erd_bundle(other)
    with pytest.raises(FileNotFoundError):
        load_erd_bundle(tmp_path / "missing.pt")
    with pytest.raises(ValueError):
        ERDBundle({16: ERD(60, **TINY)}, {})


def test_norm_round_trip():
    f = torch.randn(10, 5, 4, dtype=torch.float64) * 3 + 1
    n = MotionNorm.fit(f)
    z = n(f.float())
    assert abs(float(z.mean())) < 1e-5 and abs(float(z.std(correction=0)) - 1) < 1e-4
    n2 = MotionNorm.from_dict(n.to_dict())
    assert torch.equal(n2.mean, n.mean) and torch.equal(n2.std, n.std)
    assert np.isfinite(MotionNorm.fit(torch.zeros(3, 2)).std.numpy()).all()


def test_bundle_trained_on_several_threads_has_the_weights_of_one(tiny_synth, tmp_path):
    kw = dict(lengths=(8, 16, 32), epochs=1, max_clips=64, save=False, progress=False, amp=False, **TINY)
    one, _ = train_erd_bundle(tiny_synth, workers=1, **kw)
    for workers in (2, 3):  # 2: three extractors taking turns on two threads; 3: one thread each
        many, _ = train_erd_bundle(tiny_synth, workers=workers, **kw)
        for L in (8, 16, 32):
            for (k, a), b in zip(one.models[L].state_dict().items(), many.models[L].state_dict().values()):
                assert torch.equal(a, b), (workers, L, k)
    assert torch.get_num_threads() >= 1
    assert not torch.equal(one.models[8].lstm.weight_hh_l0, one.models[16].lstm.weight_hh_l0)  # own seeds
