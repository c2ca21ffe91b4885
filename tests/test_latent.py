"""GP latent: kernel, AR(1) exactness, empirical covariance, Cholesky agreement, seeding."""

import math

import pytest
import torch

from sgm.models.latent import (
    gp_filter,
    gp_kernel_matrix,
    gp_sigmas,
    sample_gp_latent,
    sample_gp_latent_cholesky,
)


def test_gp_sigmas_log_spaced_and_validated():
    s = gp_sigmas(5, 0.5, 8.0)
    assert s.shape == (5,)
    assert s[0].item() == pytest.approx(0.5) and s[-1].item() == pytest.approx(8.0)
    ratios = s[1:] / s[:-1]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios), rtol=1e-5)
    assert gp_sigmas(3, 2.0, 2.0).tolist() == pytest.approx([2.0] * 3)
    assert gp_sigmas(1, 1.0, 4.0).item() == pytest.approx(2.0)
    for bad in [(0.0, 1.0), (-1.0, 1.0), (2.0, 1.0)]:
        with pytest.raises(ValueError):
            gp_sigmas(4, *bad)


def test_kernel_matrix_values():
    K = gp_kernel_matrix(6, 1.5)
    assert K.shape == (6, 6) and K.dtype == torch.float64
    assert K[2, 5].item() == pytest.approx(math.exp(-3 / (2 * 1.5**2)))
    assert torch.equal(K, K.T) and torch.all(K.diagonal() == 1)


def test_ar_recursion_reproduces_kernel_exactly():
    # z = L e is linear in e: feeding unit impulses recovers L, and L L^T must equal K.
    T, sig = 12, torch.tensor([0.4, 1.0, 3.0, 20.0], dtype=torch.float64)
    eye = torch.eye(T, dtype=torch.float64)
    for c, s in enumerate(sig):
        noise = torch.zeros(T, len(sig), T, dtype=torch.float64)
        noise[:, c, :] = eye  # batch index j = impulse at time j
        L = gp_filter(noise, sig)[:, c, :].T  # (T, T): column j = response to impulse j
        assert torch.allclose(L @ L.T, gp_kernel_matrix(T, float(s)), atol=1e-12)


def test_empirical_covariance_matches_kernel():
    N, T = 20000, 10
    sig = gp_sigmas(3, 0.5, 3.0)
    z = sample_gp_latent(N, 3, T, sig, generator=torch.Generator().manual_seed(0)).double()
    tol = 5 * math.sqrt(2.0 / N)  # 5 standard errors of a sample covariance of unit-variance pairs
    for c in range(3):
        emp = z[:, c].T @ z[:, c] / N
        assert (emp - gp_kernel_matrix(T, float(sig[c]))).abs().max() < tol
    assert z.mean().abs() < tol


def test_agrees_with_cholesky_sampler():
    N, T = 20000, 8
    sig = gp_sigmas(2, 0.7, 2.5)
    za = sample_gp_latent(N, 2, T, sig, generator=torch.Generator().manual_seed(1)).double()
    zc = sample_gp_latent_cholesky(N, 2, T, sig, generator=torch.Generator().manual_seed(2))
    tol = 5 * math.sqrt(4.0 / N)
    for c in range(2):
        ca = za[:, c].T @ za[:, c] / N
        cc = zc[:, c].T @ zc[:, c] / N
        assert (ca - cc).abs().max() < tol


def test_seeded_generator_reproduces():
    sig = gp_sigmas(4, 0.5, 4.0)
    a = sample_gp_latent(3, 4, 6, sig, generator=torch.Generator().manual_seed(7))
    b = sample_gp_latent(3, 4, 6, sig, generator=torch.Generator().manual_seed(7))
    c = sample_gp_latent(3, 4, 6, sig, generator=torch.Generator().manual_seed(8))
    assert a.shape == (3, 4, 6) and a.dtype == torch.float32
    assert torch.equal(a, b) and not torch.equal(a, c)
    with pytest.raises(ValueError):
        sample_gp_latent(3, 4, 6, sig[:3])
