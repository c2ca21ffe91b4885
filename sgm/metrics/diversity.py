"""Diversity and accuracy of K motions sampled for one condition (one start / end / scene).

All functions accept torch tensors or numpy arrays, compute in float64 torch and return
float64 torch tensors (0-d for scalars). Shapes:

* a trajectory set: ``(K, T, 3)`` (root positions) or ``(K, T, J, 3)`` (all joints);
* the ground truth: the same shape without the leading K.

Units follow the inputs (metres for the suite's motions).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["trajectory_std_over_time", "apd", "ade_fde", "mean_speed_error"]


def _f64(x) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def _check_samples(samples, min_ndim: int = 2) -> torch.Tensor:
    x = _f64(samples)
    if x.ndim < min_ndim or x.shape[0] < 1:
        raise ValueError(f"expected (K, T, ...) samples with K >= 1, got shape {tuple(x.shape)}")
    return x


def trajectory_std_over_time(trajs, unbiased: bool = False) -> torch.Tensor:
    """Spread of K sampled trajectories at each time step (paper Fig. 7).

    Args:
        trajs: (K, T, D) — typically D = 3 root positions — or (K, T, *F), where the trailing
            dimensions of a time step are flattened into one point.
        unbiased: divide by K - 1 instead of K.
    Returns:
        (T,) ``std_t = sqrt( 1/K * sum_k |x_{k,t} - mean_k x_{k,t}|^2 )``: the root-mean-square
        Euclidean distance of the samples to their mean position at step t (the square root of
        the total variance, i.e. of the sum of the per-coordinate variances). A deterministic
        method (all K samples equal) scores 0.
    """
    x = _check_samples(trajs)
    K, T = x.shape[:2]
    x = x.reshape(K, T, -1)
    x = x - x[:1]  # shift-invariant; makes identical samples score exactly 0
    denom = K - 1 if unbiased else K
    if denom < 1:
        raise ValueError("unbiased std needs K >= 2")
    sq = ((x - x.mean(dim=0, keepdim=True)) ** 2).sum(dim=-1)  # (K, T)
    return (sq.sum(dim=0) / denom).sqrt()


def apd(samples) -> torch.Tensor:
    """Average pairwise distance (DLow): mean L2 distance over the K(K-1)/2 pairs.

    Args:
        samples: (K, ...) — each sample is flattened to one vector.
    Returns:
        0-d tensor; 0 for K == 1 (no pairs) and for identical samples.
    """
    x = _f64(samples)
    if x.ndim < 1 or x.shape[0] < 1:
        raise ValueError(f"expected (K, ...) samples with K >= 1, got shape {tuple(x.shape)}")
    K = x.shape[0]
    if K == 1:
        return torch.zeros((), dtype=torch.float64)
    flat = x.reshape(K, -1)
    i, j = torch.triu_indices(K, K, offset=1)
    return (flat[i] - flat[j]).norm(dim=1).mean()


def _frame_errors(samples, gt, joint_reduction: str) -> torch.Tensor:
    x, g = _check_samples(samples, 3), _f64(gt)
    if tuple(g.shape) != tuple(x.shape[1:]):
        raise ValueError(f"gt shape {tuple(g.shape)} must equal the sample shape {tuple(x.shape[1:])}")
    diff = x - g.unsqueeze(0)
    if x.ndim == 3:  # (K, T, D)
        return diff.norm(dim=-1)
    if x.ndim == 4:  # (K, T, J, D)
        if joint_reduction == "mean":
            return diff.norm(dim=-1).mean(dim=-1)
        if joint_reduction == "flat":
            return diff.flatten(2).norm(dim=-1)
        raise ValueError(f"joint_reduction must be 'mean' or 'flat', got {joint_reduction!r}")
    raise ValueError(f"samples must be (K, T, 3) or (K, T, J, 3), got shape {tuple(x.shape)}")


def ade_fde(samples, gt, joint_reduction: str = "mean") -> tuple[torch.Tensor, torch.Tensor]:
    """Best-of-K average and final displacement errors.

    Args:
        samples: (K, T, 3) root trajectories or (K, T, J, 3) joint positions.
        gt: (T, 3) or (T, J, 3).
        joint_reduction: per-frame error for joints — ``"mean"``: mean over joints of the
            per-joint Euclidean distance (MPJPE-like, default); ``"flat"``: Euclidean norm of the
            flattened J*3 pose difference (DLow's convention).
    Returns:
        ``(ade, fde)``: ``min_k mean_t e_{k,t}`` and ``min_k e_{k,T-1}`` (the minima are taken
        independently, so the two may come from different samples).
    """
    e = _frame_errors(samples, gt, joint_reduction)  # (K, T)
    return e.mean(dim=1).min(), e[:, -1].min()


def mean_speed_error(samples, gt, fps: float) -> torch.Tensor:
    """Mean absolute speed error (units per second) between samples and the ground truth.

    Speeds are finite differences ``v_t = |x_{t+1} - x_t| * fps`` (per joint for (K, T, J, 3)
    inputs); the error is ``mean_{k, t, (j)} |v^k_t - v^gt_t|`` — averaged (not minimised) over
    the K samples, T - 1 steps and joints. Needs T >= 2.
    """
    x, g = _check_samples(samples, 3), _f64(gt)
    if tuple(g.shape) != tuple(x.shape[1:]):
        raise ValueError(f"gt shape {tuple(g.shape)} must equal the sample shape {tuple(x.shape[1:])}")
    if x.shape[1] < 2:
        raise ValueError("speed needs at least 2 frames")
    if not fps > 0:
        raise ValueError("fps must be > 0")
    vs = (x[:, 1:] - x[:, :-1]).norm(dim=-1) * fps
    vg = (g[1:] - g[:-1]).norm(dim=-1) * fps
    return (vs - vg.unsqueeze(0)).abs().mean()
