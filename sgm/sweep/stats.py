"""Intervals that can tell sweep rows apart: a two-stage bootstrap over seeds and test windows,
and the paper's claims as paired comparisons.

Every trial's evaluation stores window-bootstrap replicates of its metrics (``results.json`` ->
``splits.<split>.bootstrap``, ``sgm.metrics.bootstrap``): a replicate re-weights folds of the
test windows, and the fold deal and the draws depend only on the evaluation seed, so two trials of
one seed (the sweep evaluates with the trial's seed) see the same windows and the same draws.

A row's interval (``row_interval``): each of many draws picks S seeds with replacement among the
row's S trials and, for each, one of its window replicates at random (replicates centred on their
trial's value: resampled windows bias Motion FID upwards, ``sgm.metrics.bootstrap.centred``),
then averages them; the
percentile interval of those means covers the spread of training seeds and of test windows. With
3 seeds the seed stage can only form 10 distinct multisets and understates the seed spread by a
factor (S - 1) / S in variance: the intervals are, if anything, too narrow, so an
"inconclusive" verdict is not the method's fault.

A claim "row A is better than row B" (``paired_interval``): the per-seed differences A_s - B_s on
the same windows and the same replicate draws, resampled the same two-stage way. The verdict is
read from the interval only: ``reproduced`` when it lies entirely on the side the paper claims,
``refuted`` when entirely on the other side, ``inconclusive`` otherwise.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from sgm.eval.columns import COLUMNS, INTERVALS
from sgm.metrics.bootstrap import centred

#: Metrics with window replicates: their name in the claims, and which direction is better
#: (read from the column registry, ``sgm.eval.columns``).
METRICS: dict[str, tuple[str, str]] = {k: (COLUMNS[k].name, str(COLUMNS[k].better)) for k in INTERVALS}
#: Scene-agnostic reference rows a "scene-aware" row is set against (those that move; standing
#: still never collides and is not a motion a critic could be said to beat), and the row's own
#: controls (its samples turned, or drawn from another view's image: ``sgm.metrics.controls``).
SCENE_AGNOSTIC = ("straight_walk", "random_yaw", "turned", "other_view")
DRAWS = 4000


class Unit:
    """One trial's bootstrap data for one split: point values and window replicates."""

    def __init__(self, seed: int, windows: list[int] | None, setup: tuple, metrics: dict[str, tuple[float, np.ndarray]],
                 refs: dict[str, dict[str, tuple[float, np.ndarray]]], ref_points: dict[str, dict[str, float]]):
        self.seed, self.windows, self.setup = seed, windows, setup
        self.metrics, self.refs, self.ref_points = metrics, refs, ref_points

    def paired_with(self, other: "Unit") -> bool:
        """Same windows and the same replicate draws (so replicate r of each is the same resample)."""
        return self.setup == other.setup and self.windows == other.windows


def load_unit(run_dir: str | Path, split: str, seed: int) -> Unit | None:
    """The bootstrap data of one trial's evaluation, or None when it has none."""
    path = Path(run_dir) / "eval" / "results.json"
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    r = (res.get("splits") or {}).get(split)
    if not r or not r.get("bootstrap"):
        return None
    bs = r["bootstrap"]

    def pick(d: Mapping[str, Any]) -> dict[str, tuple[float, np.ndarray]]:
        return {k: (float(v["value"]), np.asarray(v["replicates"], dtype=float)) for k, v in d.items()
                if isinstance(v, dict) and "replicates" in v}

    refs = {name: pick(v) for name, v in (bs.get("references") or {}).items()}
    refs.update({name: pick(v) for name, v in (bs.get("controls") or {}).items()})  # the model's controls
    ref_points: dict[str, dict[str, float]] = {}
    for name, row in (r.get("references") or {}).items():
        pts = {}
        if row.get("motion_fid") and row["motion_fid"].get("ave") is not None:
            pts["fid_ave"] = float(row["motion_fid"]["ave"])
        if row.get("non_collision"):
            pts["nc_ave"] = float(row["non_collision"]["mean"])
        if row.get("scene_collision"):
            pts["exact_collision"] = float(row["scene_collision"]["rate"])
        ref_points[name] = pts
    gt = r.get("gt") or {}
    ref_points["gt"] = {"fid_ave": float(gt["motion_fid"]["ave"]) if (gt.get("motion_fid") or {}).get("ave")
                        is not None else float("nan"),
                        "nc_ave": float(gt["non_collision"]["mean"]) if gt.get("non_collision") else float("nan")}
    if gt.get("scene_collision"):
        ref_points["gt"]["exact_collision"] = float(gt["scene_collision"]["rate"])
    setup = (int(bs["replicates"]), int(bs["folds"]), int(bs["seed"]), int(r["windows"]))
    return Unit(int(seed), r.get("window_index"), setup, pick(bs), refs, ref_points)


def _two_stage(points: np.ndarray, reps: list[np.ndarray], level: float, seed: int) -> tuple[float, float, float]:
    """(mean of points, lo, hi): draws of S seeds with replacement, one window replicate each
    (each unit's replicates centred on its point, ``sgm.metrics.bootstrap.centred``)."""
    S = len(points)
    if S == 0:
        return float("nan"), float("nan"), float("nan")
    reps = [centred(r, p) for r, p in zip(reps, points)]
    rng = np.random.default_rng(seed)
    sidx = rng.integers(S, size=(DRAWS, S))
    vals = np.empty((DRAWS, S))
    for j in range(S):
        s = sidx[:, j]
        lens = np.array([len(reps[i]) for i in range(S)])
        ridx = (rng.random(DRAWS) * lens[s]).astype(int)
        vals[:, j] = [reps[si][ri] for si, ri in zip(s, ridx)]
    means = np.nanmean(vals, axis=1)
    means = means[np.isfinite(means)]
    a = (1.0 - level) / 2.0
    lo, hi = (np.quantile(means, [a, 1.0 - a]) if means.size else (np.nan, np.nan))
    return float(np.nanmean(points)), float(lo), float(hi)


def row_interval(units: Iterable[Unit], metric: str, level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """Mean over seeds and its two-stage bootstrap interval of one metric of a row."""
    us = [u for u in units if metric in u.metrics]
    return _two_stage(np.array([u.metrics[metric][0] for u in us]), [u.metrics[metric][1] for u in us], level, seed)


def paired_interval(a: Iterable[Unit], b: Iterable[Unit], metric: str, level: float = 0.95, seed: int = 0,
                    b_reference: str | None = None) -> tuple[float, float, float, int]:
    """Mean and interval of A - B over the seeds both have (same windows, same draws); B may be a
    reference row of A's own evaluations (``b_reference``). Returns (mean, lo, hi, paired seeds)."""
    bu = {u.seed: u for u in b} if b_reference is None else {}
    pts, reps = [], []
    for u in a:
        if metric not in u.metrics:
            continue
        if b_reference is not None:
            ref = u.refs.get(b_reference, {})
            if metric not in ref:
                continue
            pb, rb = ref[metric]
        else:
            v = bu.get(u.seed)
            if v is None or metric not in v.metrics or not u.paired_with(v):
                continue
            pb, rb = v.metrics[metric]
        pa, ra = u.metrics[metric]
        pts.append(pa - pb)
        reps.append(ra - rb)
    m, lo, hi = _two_stage(np.array(pts), reps, level, seed)
    return m, lo, hi, len(pts)


def verdict(lo: float, hi: float, claimed: str) -> str:
    """From a difference interval (A - B) and the claimed direction ("lower": A below B)."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "no data"
    if claimed == "lower":
        return "reproduced" if hi < 0 else "refuted" if lo > 0 else "inconclusive"
    return "reproduced" if lo > 0 else "refuted" if hi < 0 else "inconclusive"


def claimed_direction(metric: str, paper: list | None) -> str:
    """The direction the paper claims: from its two numbers when both are given, else 'better'."""
    if paper and len(paper) == 2 and paper[0] is not None and paper[1] is not None and paper[0] != paper[1]:
        return "lower" if float(paper[0]) < float(paper[1]) else "higher"
    return METRICS[metric][1]
