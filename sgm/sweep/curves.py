"""Learning curves of a sweep's rows, and whether a claim's sign held while its rows trained.

Every trial's ``result.json`` keeps ``val_history``: the quick validation's scores at every
validation (``sgm.training.quick_eval``; ``batch`` = the generator steps so far). A row's curve
is, per metric, the mean over its trials (seeds) at each batch count that all of them reached,
with the band min..max over the seeds.

A claim "A is better than B on metric m" is read from the test evaluation at the end of
training. Its rows' curves say whether that reading depends on when training stopped: the sign
of mean(A) - mean(B) on the validation metric at each of the last :data:`LAST` common
checkpoints is compared with the sign of the test difference. A verdict of ``reproduced`` /
``refuted`` whose sign does not hold over all of them is printed as ``budget-limited``: the rows
were still overtaking each other when training stopped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np

#: The quick validation's metrics drawn per row (its names without ``val/``), with their labels.
CURVE_METRICS: dict[str, str] = {
    "fid_ave": "Motion FID (ave)",
    "nc_ave": "non-collision (ave)",
    "exact_collision": "exact collision",
    "below_floor": "below the floor",
    "apd": "APD (diversity)",
}
#: Checkpoints over which a claim's sign must hold.
LAST = 3

Curve = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]  # batches, mean, lo, hi, seeds


def load_history(run_dir: str | Path | None) -> list[dict[str, Any]]:
    """A trial's ``val_history`` (empty when the trial has none)."""
    if not run_dir:
        return []
    path = Path(run_dir) / "result.json"
    try:
        return list(json.loads(path.read_text()).get("val_history") or [])
    except (OSError, ValueError):
        return []


def _points(history: list[dict[str, Any]], metric: str) -> dict[int, float]:
    out = {}
    for h in history:
        v = h.get(metric)
        if isinstance(v, (int, float)) and math.isfinite(v) and "batch" in h:
            out[int(h["batch"])] = float(v)  # a resumed run's repeated batch: the later value
    return out


def row_curves(records: Iterable[dict[str, Any]], group_by: list[str],
               metrics: Iterable[str] = CURVE_METRICS) -> dict[str, dict[str, Curve]]:
    """``{row key: {metric: (batches, mean, lo, hi, seeds)}}`` from the trials' histories; a
    metric appears where every trial of the row has it at two or more common batch counts."""
    histories: dict[str, list[list[dict[str, Any]]]] = {}
    for r in records:
        h = load_history(r.get("run_dir"))
        if h:
            key = ",".join(str(r["params"].get(k)) for k in group_by)
            histories.setdefault(key, []).append(h)
    out: dict[str, dict[str, Curve]] = {}
    for key, hs in histories.items():
        for m in metrics:
            pts = [_points(h, m) for h in hs]
            common = sorted(set.intersection(*(set(p) for p in pts))) if pts else []
            if len(common) < 2:
                continue
            vals = np.array([[p[b] for b in common] for p in pts])
            out.setdefault(key, {})[m] = (np.array(common), vals.mean(0), vals.min(0), vals.max(0), len(pts))
    return out


def sign_held(curves: dict[str, dict[str, Curve]], a: str, b: str, metric: str, final: float,
              last: int = LAST) -> bool | None:
    """Whether sign(mean A - mean B) of the validation ``metric`` equals sign(``final``) at each
    of the last ``last`` batch counts both rows reached; None when that cannot be read (no
    history, fewer checkpoints, a zero or non-finite final difference)."""
    ca, cb = curves.get(a, {}).get(metric), curves.get(b, {}).get(metric)
    if ca is None or cb is None or not math.isfinite(final) or final == 0:
        return None
    common = sorted(set(ca[0].tolist()) & set(cb[0].tolist()))[-last:]
    if len(common) < last:
        return None
    ia, ib = {int(x): i for i, x in enumerate(ca[0])}, {int(x): i for i, x in enumerate(cb[0])}
    diffs = [ca[1][ia[x]] - cb[1][ib[x]] for x in common]
    return all(np.sign(d) == np.sign(final) for d in diffs)


def claim_verdict(verdict: str, held: bool | None) -> str:
    """``budget-limited`` for a decided verdict whose sign did not hold over the last checkpoints."""
    if held is False and verdict.startswith(("reproduced", "refuted")):
        return "budget-limited"
    return verdict


def plot_curves(curves: dict[str, dict[str, Curve]], path: str | Path, labels: dict[str, str] | None = None,
                title: str = "") -> Path | None:
    """One panel per metric, one line per row (mean over seeds, band min..max); None without curves."""
    metrics = [m for m in CURVE_METRICS if any(m in c for c in curves.values())]
    if not metrics:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sgm.atomic import save_figure

    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.2), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        for key, c in curves.items():
            if m not in c:
                continue
            x, mean, lo, hi, n = c[m]
            line, = ax.plot(x, mean, marker=".", label=f"{(labels or {}).get(key, key)} ({n})")
            if n > 1:
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_title(CURVE_METRICS[m], fontsize=9)
        ax.set_xlabel("batches", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7, title="row (seeds)", title_fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = save_figure(fig, path)
    plt.close(fig)
    return Path(out)
