"""Krippendorff's alpha for ratings with missing values (Krippendorff, *Computing Krippendorff's
Alpha-Reliability*, 2011): alpha = 1 - D_o / D_e from the coincidence matrix of pairable values.

``data`` is (units, coders) with NaN where a coder did not rate a unit. A unit with fewer than
two values is not pairable and is left out. With o_ck the coincidences (each ordered pair of
values c, k from different coders within unit u counts 1 / (m_u - 1)), n_c = sum_k o_ck and
n = sum_c n_c:

    D_o = sum_{c,k} o_ck delta2(c, k) / n,   D_e = sum_{c,k} n_c n_k delta2(c, k) / (n (n - 1)).

delta2: nominal [c != k]; interval (c - k)^2; ordinal (sum_{g between c and k} n_g - (n_c + n_k) / 2)^2.
"""

from __future__ import annotations

import numpy as np

LEVELS = ("nominal", "ordinal", "interval")


def coincidences(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, o): the sorted distinct values of the pairable units and their coincidence matrix."""
    data = np.asarray(data, dtype=float)
    if data.ndim != 2:
        raise ValueError(f"ratings must be a (units, coders) matrix, got shape {data.shape}")
    units = [row[~np.isnan(row)] for row in data]
    units = [u for u in units if len(u) >= 2]
    values = np.unique(np.concatenate(units)) if units else np.zeros(0)
    pos = {v: i for i, v in enumerate(values)}
    o = np.zeros((len(values), len(values)))
    for u in units:
        m = len(u)
        codes = np.array([pos[v] for v in u])
        counts = np.bincount(codes, minlength=len(values)).astype(float)
        # ordered pairs of different coders: n_c n_k for c != k, n_c (n_c - 1) on the diagonal
        pairs = np.outer(counts, counts) - np.diag(counts)
        o += pairs / (m - 1)
    return values, o


def delta2(values: np.ndarray, n_c: np.ndarray, level: str) -> np.ndarray:
    """The squared difference function of ``level`` between every two of ``values``."""
    if level == "nominal":
        return 1.0 - np.eye(len(values))
    if level == "interval":
        return (values[:, None] - values[None, :]) ** 2
    if level == "ordinal":
        cum = np.concatenate([[0.0], np.cumsum(n_c)])  # cum[i] = sum of n_g for g < i
        i, k = np.meshgrid(np.arange(len(values)), np.arange(len(values)), indexing="ij")
        lo, hi = np.minimum(i, k), np.maximum(i, k)
        between = cum[hi + 1] - cum[lo]  # sum of n_g for g from lo to hi, both included
        return (between - (n_c[i] + n_c[k]) / 2.0) ** 2
    raise ValueError(f"level={level!r} is not one of {', '.join(LEVELS)}")


def krippendorff_alpha(data: np.ndarray, level: str = "ordinal") -> float | None:
    """Alpha of a (units, coders) matrix (NaN = missing); None when undefined (fewer than two
    pairable values, or all pairable values equal so that no disagreement is expected)."""
    if level not in LEVELS:
        raise ValueError(f"level={level!r} is not one of {', '.join(LEVELS)}")
    values, o = coincidences(data)
    n_c = o.sum(1)
    n = n_c.sum()
    if n < 2 or len(values) < 2:
        return None
    d = delta2(values, n_c, level)
    d_o = (o * d).sum() / n
    d_e = (np.outer(n_c, n_c) * d).sum() / (n * (n - 1))
    return None if d_e == 0 else float(1.0 - d_o / d_e)
