"""Confidence intervals over test windows: per-fold sums and weighted bootstrap replicates.

A metric of an evaluation is a function of sums over its test windows (Motion FID of the
generated side's ERD feature sums, the non-collision ratio of counts, the exact collision rate of
per-motion flags), so resampling windows only re-weights sums. The windows of a split are dealt
at random into ``folds`` equal folds (``fold_assignment``: seeded, so two runs evaluated with the
same seed on the same windows get the same folds); a bootstrap replicate draws ``folds`` folds
with replacement (``bootstrap_weights``: multinomial counts, the same draws for every run of one
seed) and recomputes the metric from the fold sums weighted by the counts. Drawing folds rather
than single windows keeps the memory of the D x D feature sums bounded (20 folds x 18 pairs x
256^2 float64 = 190 MB) and treats the K samples and neighbouring clips of a window as one unit.

The reference (real) side of Motion FID is held fixed: it is the same for every row of a table,
so it cancels from paired comparisons; an interval for one row therefore states the uncertainty
of the generated side given that reference.

``fid_replicates`` reuses the reference's covariance square root across replicates, so one
replicate costs one symmetric eigenvalue problem per (extractor, clip length) pair. Intervals are
read from replicates centred on the point estimate (``centred``): a replicate holds fewer
distinct windows, and Motion FID, biased upwards by a finite sample, is larger on it.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch

from sgm.metrics.frechet import _psd_sqrt, _sym, gaussian_from_sums
from sgm.metrics.motion_fid import GROUPS, MotionFID

__all__ = ["fold_assignment", "bootstrap_weights", "FoldedFeatureSums", "fid_replicates", "ratio_replicates",
           "percentile_interval", "centred", "fold_sums", "summary", "group_fold_assignment"]


def fold_assignment(n: int, folds: int, seed: int) -> torch.Tensor:
    """(n,) fold of each of n windows: a seeded random deal into ``folds`` (near-)equal folds."""
    if folds < 2:
        raise ValueError(f"bootstrap.folds must be >= 2, got {folds}")
    if n < folds:
        raise ValueError(f"bootstrap.folds={folds} exceeds the {n} evaluated windows")
    g = torch.Generator().manual_seed(int(seed) + 104_729)
    return torch.randperm(n, generator=g) % int(folds)


def group_fold_assignment(groups: Sequence[str], folds: int, seed: int) -> tuple[torch.Tensor, int]:
    """(n,) fold of each of n windows with whole groups (the windows' sequences) dealt at random
    into ``min(folds, number of groups)`` folds, and that number. Windows of one sequence overlap
    (60 of 65 frames at step 5): resampling them one by one would make intervals too narrow."""
    names = sorted(set(groups))
    F = min(int(folds), len(names))
    if F < 2:
        raise ValueError(f"a sequence-level bootstrap needs >= 2 sequences, the windows come from {len(names)}")
    g = torch.Generator().manual_seed(int(seed) + 104_729)
    code = dict(zip(names, (torch.randperm(len(names), generator=g) % F).tolist()))
    return torch.tensor([code[x] for x in groups], dtype=torch.long), F


def bootstrap_weights(folds: int, replicates: int, seed: int) -> torch.Tensor:
    """(R, F) float64 multinomial counts (each row sums to F): how often each fold is drawn."""
    g = torch.Generator().manual_seed(int(seed) + 7_919)
    draws = torch.randint(int(folds), (int(replicates), int(folds)), generator=g)
    w = torch.zeros(int(replicates), int(folds), dtype=torch.float64)
    w.scatter_add_(1, draws, torch.ones_like(draws, dtype=torch.float64))
    return w


class FoldedFeatureSums:
    """The generated side of a ``MotionFID`` kept per fold: ``sum x``, ``sum x x^T``, ``n`` for
    every (extractor, clip length) pair and fold (float64)."""

    def __init__(self, metric: MotionFID, folds: int) -> None:
        self.folds = int(folds)
        self.pairs = [(e, c) for e in metric.extractor_lengths for c in metric.clip_lengths]
        self.dims = {e: metric._dims[e] for e in metric.extractor_lengths}
        self.sum = {p: torch.zeros(self.folds, self.dims[p[0]], dtype=torch.float64) for p in self.pairs}
        self.sumsq = {p: torch.zeros(self.folds, self.dims[p[0]], self.dims[p[0]], dtype=torch.float64)
                      for p in self.pairs}
        self.n = {p: torch.zeros(self.folds, dtype=torch.float64) for p in self.pairs}

    @torch.no_grad()
    def update(self, feats: Mapping, fold_of_motion: torch.Tensor) -> None:
        """Add ``MotionFID.features`` output of B motions; ``fold_of_motion`` (B,) their folds."""
        B = int(feats["num_motions"])
        fold_of_motion = torch.as_tensor(fold_of_motion, dtype=torch.long).reshape(-1)
        if fold_of_motion.numel() != B:
            raise ValueError(f"{fold_of_motion.numel()} folds for {B} motions")
        present = torch.unique(fold_of_motion).tolist()
        for p, f in ((k, v) for k, v in feats.items() if isinstance(k, tuple)):
            if p not in self.sum:
                continue
            f = f.detach().to("cpu", torch.float64)
            f = f.reshape(B, -1, f.shape[-1])
            for k in present:
                rows = f[fold_of_motion == k].reshape(-1, f.shape[-1])
                self.sum[p][k] += rows.sum(0)
                self.sumsq[p][k] += rows.T @ rows
                self.n[p][k] += rows.shape[0]

    def into(self, metric: MotionFID) -> MotionFID:
        """Set ``metric``'s generated side to the sums over all folds (the point estimate)."""
        for e, c in self.pairs:
            setattr(metric, MotionFID._state("fake", "sum", e, c), self.sum[(e, c)].sum(0).to(metric.device))
            setattr(metric, MotionFID._state("fake", "sumsq", e, c), self.sumsq[(e, c)].sum(0).to(metric.device))
            setattr(metric, MotionFID._state("fake", "n", e, c),
                    torch.tensor(int(self.n[(e, c)].sum()), dtype=torch.long, device=metric.device))
        metric._update_count += 1  # states set directly: tell torchmetrics that compute() has data
        return metric


@torch.no_grad()
def fid_replicates(reference: MotionFID, folded: FoldedFeatureSums, weights: torch.Tensor) -> dict[str, np.ndarray]:
    """Motion FID summaries (``short``, ``mid``, ``long``, ``ave``) of each weighted replicate.

    ``reference``: a ``MotionFID`` whose real side is filled; ``weights`` (R, F). A pair enters a
    replicate's group means when both sides have >= 2 clips (as ``MotionFID.compute``). Returns
    ``{group: (R,) float64}``; a row of ones reproduces ``compute()`` on all windows.
    """
    w = torch.as_tensor(weights, dtype=torch.float64)
    R = w.shape[0]
    per_pair: dict[tuple[int, int], torch.Tensor] = {}
    for e, c in folded.pairs:
        nr = int(getattr(reference, MotionFID._state("real", "n", e, c)))
        if nr < 2:
            continue
        mu_r, s_r = gaussian_from_sums(getattr(reference, MotionFID._state("real", "sum", e, c)),
                                       getattr(reference, MotionFID._state("real", "sumsq", e, c)), nr)
        root = _psd_sqrt(s_r)
        n = w @ folded.n[(e, c)]  # (R,)
        ok = n >= 2
        fid = torch.full((R,), float("nan"), dtype=torch.float64)
        if not bool(ok.any()):
            per_pair[(e, c)] = fid
            continue
        wk, nk = w[ok], n[ok]
        mu = (wk @ folded.sum[(e, c)]) / nk[:, None]  # (r, D)
        sxx = torch.einsum("rf,fij->rij", wk, folded.sumsq[(e, c)])
        s_g = _sym((sxx - nk[:, None, None] * mu[:, :, None] * mu[:, None, :]) / (nk[:, None, None] - 1))
        m = _sym(root @ s_g @ root)
        tr_sqrt = torch.linalg.eigvalsh(m).clamp_min(0.0).sqrt().sum(-1)
        diff = mu - mu_r
        fid[ok] = (diff * diff).sum(-1) + torch.trace(s_r) + s_g.diagonal(dim1=-2, dim2=-1).sum(-1) - 2.0 * tr_sqrt
        per_pair[(e, c)] = fid
    out: dict[str, np.ndarray] = {}
    for g, lens in (*GROUPS.items(), ("ave", tuple(sorted({c for _, c in folded.pairs})))):
        vals = [v for (e, c), v in per_pair.items() if c in lens]
        out[g] = torch.stack(vals).nanmean(0).numpy() if vals else np.full(R, np.nan)
    return out


def ratio_replicates(numerators: torch.Tensor, denominators: torch.Tensor, weights: torch.Tensor) -> np.ndarray:
    """(R,) replicates of ``sum numerator / sum denominator`` from per-fold sums (F,) each."""
    w = torch.as_tensor(weights, dtype=torch.float64)
    num = w @ torch.as_tensor(numerators, dtype=torch.float64)
    den = w @ torch.as_tensor(denominators, dtype=torch.float64)
    return torch.where(den > 0, num / den.clamp_min(1e-300), torch.full_like(num, float("nan"))).numpy()


def percentile_interval(values: Sequence[float] | np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap values (NaNs dropped)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    a = (1.0 - float(level)) / 2.0
    lo, hi = np.quantile(v, [a, 1.0 - a])
    return float(lo), float(hi)


def fold_sums(values: torch.Tensor, folds: torch.Tensor, num_folds: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-fold (sum of finite values, count of finite values) of per-item values (N,) whose
    folds are ``folds`` (N,): the inputs of ``ratio_replicates`` for a mean over items."""
    v = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
    f = torch.as_tensor(folds, dtype=torch.long).reshape(-1)
    ok = torch.isfinite(v)
    num = torch.zeros(num_folds, dtype=torch.float64).index_add_(0, f[ok], v[ok])
    den = torch.zeros(num_folds, dtype=torch.float64).index_add_(0, f[ok], torch.ones_like(v[ok]))
    return num, den


def centred(values: Sequence[float] | np.ndarray, point: float) -> np.ndarray:
    """Replicates shifted so that their mean is the point estimate.

    Resampling windows with replacement leaves fewer distinct windows in a replicate, and Motion
    FID grows as the sample shrinks (its estimate is biased upwards by the finite sample), so raw
    replicates sit above the full-sample value (by about 1-2 FID on 200 windows). Centring keeps
    their spread and removes that shift; ratios are unaffected to first order."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    return v - (v[ok].mean() if ok.any() else 0.0) + float(point)


def summary(values: np.ndarray, point: float, level: float = 0.95) -> dict[str, Any]:
    """``{"value", "lo", "hi", "replicates"}`` for results.json: the interval of the centred
    replicates (``centred``); the raw replicates are kept."""
    lo, hi = percentile_interval(centred(values, point), level)
    return {"value": float(point), "lo": lo, "hi": hi, "replicates": [float(x) for x in np.asarray(values)]}
