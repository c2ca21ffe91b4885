import warnings

import numpy as np
import pytest
import scipy.linalg
import torch

from sgm.metrics.frechet import (
    frechet_distance,
    frechet_from_features,
    gaussian_from_features,
    gaussian_from_sums,
    trace_sqrt_product,
)


def scipy_fid(mu1, s1, mu2, s2):
    """The public motion-evaluation formula (sqrtm of S1 S2, real part)."""
    covmean = scipy.linalg.sqrtm(s1 @ s2)
    covmean = np.real(covmean)
    d = mu1 - mu2
    return d @ d + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean)


def random_spd(rng, d):
    a = rng.normal(size=(d, 2 * d))
    return a @ a.T / (2 * d) + 0.1 * np.eye(d)


@pytest.mark.parametrize("dim", [8, 16, 32, 64])
def test_matches_scipy_sqrtm(dim):
    rng = np.random.default_rng(dim)
    mu1, mu2 = rng.normal(size=dim), rng.normal(size=dim)
    s1, s2 = random_spd(rng, dim), random_spd(rng, dim)
    ours = frechet_distance(torch.tensor(mu1), torch.tensor(s1), mu2, s2)
    assert ours.dtype == torch.float64 and ours.ndim == 0
    ref = scipy_fid(mu1, s1, mu2, s2)
    assert abs(float(ours) - ref) <= 1e-6 * abs(ref)
    # the trace term itself, against torchmetrics' eigvals formulation
    tr_eig = torch.linalg.eigvals(torch.tensor(s1 @ s2)).sqrt().real.sum()
    assert abs(float(trace_sqrt_product(s1, s2)) - float(tr_eig)) <= 1e-9 * float(tr_eig)


def test_fid_of_a_set_with_itself_is_zero():
    x = torch.randn(500, 24, generator=torch.Generator().manual_seed(0))
    st = frechet_from_features(x, x)
    assert abs(st.fid) < 1e-8
    assert (st.n1, st.n2, st.dim, st.rank_deficient) == (500, 500, 24, False)


def test_singular_covariances_stay_finite():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(10, 32)), rng.normal(size=(12, 32)) + 0.5  # n < dim
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback needed: the symmetric form is stable
        st = frechet_from_features(a, b)
    assert np.isfinite(st.fid) and st.fid > 0 and st.rank_deficient
    # rank-1 and zero covariances
    v = rng.normal(size=(16, 1))
    fid = frechet_distance(np.zeros(16), v @ v.T, np.ones(16), np.zeros((16, 16)))
    assert torch.isfinite(fid)
    np.testing.assert_allclose(float(fid), 16 + float((v * v).sum()), rtol=1e-10)


def test_fallback_adds_eps_when_not_finite(monkeypatch):
    import sgm.metrics.frechet as fr

    calls = []
    real = fr.trace_sqrt_product

    def flaky(a, b):
        calls.append(float(a[0, 0]))
        return torch.tensor(float("nan"), dtype=torch.float64) if len(calls) == 1 else real(a, b)

    monkeypatch.setattr(fr, "trace_sqrt_product", flaky)
    s = np.eye(4)
    with pytest.warns(RuntimeWarning):
        fid = fr.frechet_distance(np.zeros(4), s, np.zeros(4), s, eps=1e-3)
    assert calls == [1.0, 1.001] and abs(float(fid)) < 1e-9


def test_translation_adds_squared_shift():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(300, 16)), rng.normal(size=(400, 16)) * 1.3
    shift = rng.normal(size=16) * 2.0
    np.testing.assert_allclose(frechet_from_features(a, a + shift).fid, shift @ shift, rtol=1e-9)
    # two different sets: only the mean term changes
    base = frechet_from_features(a, b).fid
    moved = frechet_from_features(a, b + shift).fid
    d = b.mean(0) - a.mean(0)
    np.testing.assert_allclose(moved - base, (d + shift) @ (d + shift) - d @ d, rtol=1e-9)


def test_gaussian_from_sums():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 6)) + 3.0
    mu, sigma = gaussian_from_sums(torch.tensor(x.sum(0)), x.T @ x, 50)
    assert mu.dtype == sigma.dtype == torch.float64
    np.testing.assert_allclose(mu.numpy(), x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(sigma.numpy(), np.cov(x, rowvar=False), rtol=1e-9, atol=1e-12)
    mu2, s2 = gaussian_from_features(x)
    np.testing.assert_allclose(s2.numpy(), np.cov(x, rowvar=False), rtol=1e-12)
    with pytest.raises(ValueError):
        gaussian_from_sums(x[:1].sum(0), x[:1].T @ x[:1], 1)
    with pytest.raises(ValueError):
        frechet_from_features(x[:1], x)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        frechet_distance(np.zeros(3), np.eye(3), np.zeros(4), np.eye(4))
