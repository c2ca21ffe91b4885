"""Gaussian-process latent sequences (paper Sec. 3.2.1).

Channel c of the latent Z (B, C, T0) is an independent draw of GP(0, k_c) on the integer grid
t = 0..T0-1 with k_c(t1, t2) = exp(-|t1 - t2| / (2 sigma_c^2)). On a uniform grid this kernel
is an Ornstein-Uhlenbeck / AR(1) process with rho_c = exp(-1 / (2 sigma_c^2)):

    z_0 = e_0,   z_t = rho z_{t-1} + sqrt(1 - rho^2) e_t,   e_t ~ N(0, 1) i.i.d.

which reproduces the covariance exactly (Cov(z_s, z_t) = rho^|s-t|) in O(T) per channel.
:func:`sample_gp_latent_cholesky` is the O(T^3) reference used by the tests.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def gp_sigmas(channels: int, sigma_min: float, sigma_max: float) -> Tensor:
    """``channels`` length scales log-spaced from sigma_min to sigma_max (float32, (C,))."""
    if channels < 1:
        raise ValueError(f"channels must be >= 1, got {channels}")
    if not (0.0 < sigma_min <= sigma_max) or not math.isfinite(sigma_max):
        raise ValueError(f"need 0 < sigma_min <= sigma_max < inf, got {sigma_min}, {sigma_max}")
    if channels == 1:
        return torch.tensor([math.sqrt(sigma_min * sigma_max)], dtype=torch.float32)
    return torch.logspace(math.log10(sigma_min), math.log10(sigma_max), channels, dtype=torch.float64).float()


def _as_sigmas(sigmas: Tensor | float | list, channels: int) -> Tensor:
    s = torch.as_tensor(sigmas, dtype=torch.float64).reshape(-1)
    if s.numel() == 1:
        s = s.expand(channels)
    if s.numel() != channels:
        raise ValueError(f"got {s.numel()} sigmas for {channels} channels")
    if not bool((s > 0).all()):
        raise ValueError("sigmas must be > 0")
    return s


def gp_kernel_matrix(length: int, sigma: float) -> Tensor:
    """(T, T) float64 kernel k(t1, t2) = exp(-|t1 - t2| / (2 sigma^2)) on t = 0..T-1."""
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    t = torch.arange(length, dtype=torch.float64)
    return torch.exp(-(t[:, None] - t[None, :]).abs() / (2.0 * sigma * sigma))


def sample_gp_latent(
    batch: int,
    channels: int,
    length: int,
    sigmas: Tensor | float,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Exact GP latent samples (B, C, T) by the AR(1) recursion (see module docstring).

    The white noise is drawn on ``generator``'s device (CPU by default) with one
    ``torch.randn((B, C, T))`` call, so a seeded generator reproduces the sample exactly.
    """
    s = _as_sigmas(sigmas, channels)
    gen_device = generator.device if generator is not None else torch.device("cpu")
    e = torch.randn((batch, channels, length), generator=generator, device=gen_device, dtype=torch.float64)
    z = gp_filter(e, s)
    return z.to(device=device if device is not None else e.device, dtype=dtype)


def gp_filter(noise: Tensor, sigmas: Tensor | float) -> Tensor:
    """Apply the AR(1) recursion to white noise (B, C, T) (computed in float64).

    z_0 = e_0, z_t = rho_c z_{t-1} + sqrt(1 - rho_c^2) e_t, rho_c = exp(-1 / (2 sigma_c^2)).
    """
    s = _as_sigmas(sigmas, noise.shape[1]).to(noise.device)
    e = noise.to(torch.float64)
    inv = 1.0 / (2.0 * s * s)
    rho = torch.exp(-inv)
    innov = torch.sqrt(-torch.expm1(-2.0 * inv))  # sqrt(1 - rho^2), stable for rho -> 1
    if e.shape[-1] == 0:
        return e
    steps = [e[:, :, 0]]
    for t in range(1, e.shape[-1]):
        steps.append(rho * steps[-1] + innov * e[:, :, t])
    return torch.stack(steps, dim=-1)


def sample_gp_latent_cholesky(
    batch: int,
    channels: int,
    length: int,
    sigmas: Tensor | float,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Reference sampler z = L e with L = chol(K_c) (+1e-10 jitter), float64, (B, C, T)."""
    s = _as_sigmas(sigmas, channels)
    chol = torch.stack([
        torch.linalg.cholesky(gp_kernel_matrix(length, float(sc)) + 1e-10 * torch.eye(length, dtype=torch.float64))
        for sc in s
    ])  # (C, T, T)
    e = torch.randn((batch, channels, length), generator=generator, dtype=torch.float64)
    return torch.einsum("cij,bcj->bci", chol, e)
