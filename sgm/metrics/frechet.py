"""Fréchet distance between Gaussians (the "FID" formula), in float64 torch.

    FID = |mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr( sqrt(S1 S2) )

How ``tr sqrt(S1 S2)`` is computed (and why)
-------------------------------------------
``S1 S2`` is not symmetric, so public code either takes ``scipy.linalg.sqrtm`` of it (and keeps
the real part) or sums the square roots of ``torch.linalg.eigvals(S1 @ S2)`` (torchmetrics).
Both work with complex arithmetic on a non-symmetric matrix and can produce spurious imaginary
parts or negative real eigenvalues from round-off when a covariance is singular.

We use the identity ``eig(A B) = eig(B A)`` (same non-zero spectrum, for any square A, B): with
``R = sqrt(S1)`` (symmetric PSD square root from ``eigh``), ``S1 S2 = R (R S2)`` has the same
eigenvalues as ``R S2 R``, which is symmetric positive semi-definite. Hence

    tr sqrt(S1 S2) = sum_i sqrt( lambda_i(R S2 R) ),

computed with two symmetric ``eigh`` calls (backward-stable, real), eigenvalues clamped at 0.
This holds for singular S1 too, so the value stays finite on rank-deficient covariances
(fewer samples than feature dimensions). If the result is still not finite (e.g. ``eigh`` failed
to converge) we mirror the public code's fallback: add ``eps * I`` to both covariances and retry.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "frechet_distance",
    "trace_sqrt_product",
    "gaussian_from_sums",
    "gaussian_from_features",
    "frechet_from_features",
    "FrechetStats",
]


def _as_f64(x) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def _sym(a: torch.Tensor) -> torch.Tensor:
    return 0.5 * (a + a.transpose(-1, -2))


def _psd_sqrt(a: torch.Tensor) -> torch.Tensor:
    w, v = torch.linalg.eigh(_sym(a))
    return (v * w.clamp_min(0.0).sqrt().unsqueeze(-2)) @ v.transpose(-1, -2)


def trace_sqrt_product(sigma1, sigma2) -> torch.Tensor:
    """``tr sqrt(S1 S2)`` for PSD S1, S2 (D, D) as ``sum sqrt(eig(sqrt(S1) S2 sqrt(S1)))``."""
    s1, s2 = _as_f64(sigma1), _as_f64(sigma2)
    r = _psd_sqrt(s1)
    m = _sym(r @ _sym(s2) @ r)
    ev = torch.linalg.eigvalsh(m)
    return ev.clamp_min(0.0).sqrt().sum()


def frechet_distance(mu1, sigma1, mu2, sigma2, eps: float = 1e-6) -> torch.Tensor:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2); a float64 0-d tensor.

    Args:
        mu1, mu2: (D,) means (torch or numpy).
        sigma1, sigma2: (D, D) covariances.
        eps: diagonal offset added to both covariances only if the first result is not finite.
    """
    m1, m2 = _as_f64(mu1).reshape(-1), _as_f64(mu2).reshape(-1)
    s1, s2 = _as_f64(sigma1), _as_f64(sigma2)
    d = m1.numel()
    if m2.numel() != d or s1.shape != (d, d) or s2.shape != (d, d):
        raise ValueError(
            f"shape mismatch: mu1 {tuple(m1.shape)}, mu2 {tuple(m2.shape)}, "
            f"sigma1 {tuple(s1.shape)}, sigma2 {tuple(s2.shape)}"
        )
    diff = m1 - m2
    mean_term = diff @ diff

    def _value(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        try:
            tr_covmean = trace_sqrt_product(a, b)
        except torch.linalg.LinAlgError:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return mean_term + torch.trace(a) + torch.trace(b) - 2.0 * tr_covmean

    fid = _value(s1, s2)
    if not torch.isfinite(fid):
        warnings.warn(
            f"Fréchet distance not finite; adding {eps:g} to the covariance diagonals",
            RuntimeWarning,
            stacklevel=2,
        )
        off = eps * torch.eye(d, dtype=torch.float64)
        fid = _value(s1 + off, s2 + off)
    return fid


def gaussian_from_sums(sum_x, sum_xxT, n) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased covariance (float64) from running sums.

    Args:
        sum_x: (D,) sum of the feature vectors.
        sum_xxT: (D, D) sum of their outer products ``x x^T``.
        n: number of samples (>= 2).
    Returns:
        ``(mu, sigma)`` with ``sigma = (sum_xxT - n mu mu^T) / (n - 1)``.
    """
    n = int(n.item()) if isinstance(n, torch.Tensor) else int(n)
    if n < 2:
        raise ValueError(f"a covariance needs at least 2 samples, got n={n}")
    sx, sxx = _as_f64(sum_x).reshape(-1), _as_f64(sum_xxT)
    mu = sx / n
    sigma = (sxx - n * torch.outer(mu, mu)) / (n - 1)
    return mu, _sym(sigma)


def gaussian_from_features(feats) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased covariance (float64) of features (N, D), N >= 2 (centred two-pass)."""
    x = _as_f64(feats)
    if x.ndim != 2:
        raise ValueError(f"features must be (N, D), got shape {tuple(x.shape)}")
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"a covariance needs at least 2 samples, got n={n}")
    mu = x.mean(dim=0)
    xc = x - mu
    return mu, _sym(xc.T @ xc / (n - 1))


@dataclass(frozen=True)
class FrechetStats:
    """A Fréchet distance with the sample counts it was estimated from.

    ``rank_deficient`` is True when either side has fewer samples than feature dimensions
    (``n <= dim`` gives a singular covariance estimate: the value is finite but biased and noisy).
    """

    fid: float
    n1: int
    n2: int
    dim: int

    @property
    def rank_deficient(self) -> bool:
        return min(self.n1, self.n2) <= self.dim

    def as_dict(self) -> dict:
        return {
            "fid": self.fid, "n1": self.n1, "n2": self.n2, "dim": self.dim,
            "rank_deficient": self.rank_deficient,
        }


def frechet_from_features(feats1, feats2, eps: float = 1e-6) -> FrechetStats:
    """Fréchet distance between the Gaussians fitted to two feature sets (N1, D) and (N2, D)."""
    x1, x2 = _as_f64(feats1), _as_f64(feats2)
    if x1.ndim != 2 or x2.ndim != 2 or x1.shape[1] != x2.shape[1]:
        raise ValueError(f"features must be (N1, D) and (N2, D), got {tuple(x1.shape)}, {tuple(x2.shape)}")
    mu1, s1 = gaussian_from_features(x1)
    mu2, s2 = gaussian_from_features(x2)
    fid = frechet_distance(mu1, s1, mu2, s2, eps=eps)
    return FrechetStats(fid=float(fid), n1=int(x1.shape[0]), n2=int(x2.shape[0]), dim=int(x1.shape[1]))
