"""The metric families of one evaluated split, each an accumulator with ``update()`` (one batch of
windows) and ``summary()`` (the ``results.json`` entries): Motion FID, the non-collision ratio,
what a viewer sees (quality + exact collisions) and diversity. ``sgm.eval.evaluate`` only wires
them; :func:`bootstrap` turns the families' per-fold state into window-bootstrap intervals.

Rows: "gen" (the model's N·K samples), "gt" (the real test motions), and the scene-agnostic
reference rows by name (``sgm.metrics.reference_rows``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from sgm.metrics.bootstrap import FoldedFeatureSums, bootstrap_weights, fid_replicates, fold_sums, ratio_replicates
from sgm.metrics.bootstrap import summary as bs_summary
from sgm.metrics.collision import NonCollisionRatio
from sgm.metrics.diversity import ade_fde, apd, mean_speed_error, trajectory_std_over_time
from sgm.metrics.exact_collision import exact_collisions, summarise_collisions
from sgm.metrics.motion_fid import MotionFID, select_motions
from sgm.metrics.motion_quality import motion_quality, summarise, thresholds
from sgm.metrics.scene_geometry import WindowGeometry


class Timer:
    """Seconds spent per named stage (``with timer("fid"): ...``), summed over calls."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def __call__(self, key: str) -> "_Stage":
        return _Stage(self, key)

    def add(self, key: str, seconds: float) -> None:
        self.s[key] = self.s.get(key, 0.0) + seconds

    def rounded(self) -> dict[str, float]:
        return {k: round(v, 3) for k, v in self.s.items()}


class _Stage:
    def __init__(self, timer: Timer, key: str) -> None:
        self.timer, self.key = timer, key

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc) -> None:
        self.timer.add(self.key, time.perf_counter() - self.t0)


def plain_fid(res: dict[str, Any]) -> dict[str, Any]:
    """A ``MotionFID.compute()`` result as JSON values (a rank-deficient group is None)."""
    out = {k: (float(res[k]) if res[k] is not None and np.isfinite(float(res[k])) else None)
           for k in ("short", "mid", "long", "ave")}
    out["per_pair"] = {k: float(v) for k, v in res["fid"].items()}
    out["n_real"], out["n_fake"] = res["n_real"], res["n_fake"]
    out["any_rank_deficient"] = bool(res["any_rank_deficient"])
    return out


def plain_nc(res: dict[str, Any]) -> dict[str, Any]:
    """A ``NonCollisionRatio.compute()`` result as JSON values."""
    return {"table": res["table"].tolist(), "per_radius": {str(k): float(v) for k, v in res["per_radius"].items()},
            "mean": float(res["mean"]), "num_motions": int(res["num_motions"])}


class FidFamily:
    """Motion FID of the generated N·K motions (per fold when bootstrapping), of the first sample
    of each window (N, the GT row's count), of the real motions and of the reference rows, all
    against the same reference statistics ``base`` (computed once for every split)."""

    def __init__(self, base: MotionFID, K: int, rows: list[str], folds: int | None) -> None:
        self.base, self.K = base, K
        self.fake, self.gt, self.k1 = base.clone(), base.clone(), base.clone()
        self.refs = {r: base.clone() for r in rows}
        self.folded = FoldedFeatureSums(self.fake, folds) if folds else None
        self.seconds = 0.0  # spent in update (the feature thread's time)

    def update(self, fake_flat: torch.Tensor, real: torch.Tensor, refs: dict[str, torch.Tensor],
               motion_folds: torch.Tensor, B: int) -> None:
        t0 = time.perf_counter()
        feats = self.fake.features(fake_flat)
        if self.folded is not None:
            self.folded.update(feats, motion_folds)
        else:
            self.fake.update_features(feats, real=False)
        self.k1.update_features(select_motions(feats, range(0, B * self.K, self.K)), real=False)
        self.gt.update(real, real=False)
        for r, m in refs.items():
            if r in self.refs:
                self.refs[r].update(m.float(), real=False)
        self.seconds += time.perf_counter() - t0

    def compute(self) -> dict[str, Any]:
        """Raw results per row: "gen", "k1", "gt" and each reference row."""
        if self.folded is not None:
            self.folded.into(self.fake)
        out = {"gen": self.fake.compute(), "k1": self.k1.compute(), "gt": self.gt.compute()}
        out.update({r: m.compute() for r, m in self.refs.items()})
        return out


class CollisionFamily:
    """The non-collision ratio against each window's scene point cloud: generated and reference
    rows counted per bootstrap fold (one fold without bootstrap), the real motions once."""

    def __init__(self, radii: tuple, thresholds: tuple, js: str, rows: list[str], folds: int,
                 controls: list[str] = (), workers: int = 1) -> None:
        def make() -> NonCollisionRatio:
            return NonCollisionRatio(radii, thresholds, bones=js, workers=workers)

        self.gen = [make() for _ in range(folds)]
        self.gt = make()
        self.refs = {r: [make() for _ in range(folds)] for r in rows}
        self.controls = {r: [make() for _ in range(folds)] for r in controls}

    @staticmethod
    def _by_fold(parts: list[NonCollisionRatio], motions: torch.Tensor, clouds: list, folds: torch.Tensor) -> None:
        # counted once for the whole batch (motions of one cloud share its search), then dealt out
        counts = parts[0].per_frame_counts(motions, clouds)
        for k in torch.unique(folds).tolist():
            parts[k].update_counts(counts[:, (folds == k).nonzero().flatten().numpy()])

    def update_model(self, fake_flat: torch.Tensor, real: torch.Tensor, clouds: list, K: int,
                     motion_folds: torch.Tensor) -> None:
        self._by_fold(self.gen, fake_flat, [c for c in clouds for _ in range(K)], motion_folds)
        self.gt.update(real, clouds)

    def update_reference(self, row: str, motions: torch.Tensor, clouds: list, window_folds: torch.Tensor) -> None:
        if row in self.refs:
            self._by_fold(self.refs[row], motions, clouds, window_folds)

    def update_control(self, row: str, motions: torch.Tensor, clouds: list, K: int, motion_folds: torch.Tensor) -> None:
        """A control row: K motions per window of ``clouds``, grouped per window as the model's."""
        self._by_fold(self.controls[row], motions, [c for c in clouds for _ in range(K)], motion_folds)

    def parts(self, row: str) -> list[NonCollisionRatio]:
        return self.gen if row == "gen" else self.controls[row] if row in self.controls else self.refs[row]

    def merged(self, row: str) -> NonCollisionRatio:
        return merge_nc(self.parts(row))


def merge_nc(parts: list[NonCollisionRatio]) -> NonCollisionRatio:
    """One ``NonCollisionRatio`` holding the counts of all per-fold ones (a new object)."""
    out = parts[0].clone()
    for other in parts[1:]:
        out.collision_free = out.collision_free + other.collision_free
        out.total = out.total + other.total
    return out


class QualityFamily:
    """What a viewer sees, per row: per-motion skating, below floor, bone spread, jitter, start jerk
    (``motion_quality`` with eval.yaml's thresholds) and exact collisions with the stored boxes
    and walls (``exact_collisions``)."""

    def __init__(self, js: str, fps: float, settings: dict[str, float], timer: Timer) -> None:
        self.js, self.fps, self.q, self.timer = js, fps, settings, timer
        self.per: dict[str, list[dict[str, torch.Tensor]]] = {}
        self.col: dict[str, list[dict[str, torch.Tensor]]] = {}

    def update(self, row: str, motions: torch.Tensor, geom: WindowGeometry, start: torch.Tensor | None = None) -> None:
        """``start`` (N, J, 3): the motions' frame-0 poses, for ``start_jerk`` (None: a row whose
        first frame does not continue the condition pose, e.g. a turned one)."""
        with self.timer("quality"):
            per = motion_quality(motions, self.js, self.fps, geom.floor, start=start, **thresholds(self.q))
        with self.timer("exact_collision"):
            col = exact_collisions(motions, self.js, geom, radius_m=float(self.q["bone_radius_m"]))
        self.per.setdefault(row, []).append(per)
        self.col.setdefault(row, []).append(col)

    def collisions(self, row: str) -> dict[str, torch.Tensor]:
        return _cat(self.col.get(row, []))

    def summary(self, row: str) -> dict[str, Any]:
        if not self.per.get(row):
            return {"quality": None, "scene_collision": None}
        return {"quality": summarise(_cat(self.per[row])), "scene_collision": summarise_collisions(self.collisions(row))}


def _cat(parts: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]} if parts else {}


class DiversityFamily:
    """The paper's Fig. 7 trajectory std over time of the K samples, APD, ADE / FDE (min over K)
    and the mean-speed error against each window's ground truth."""

    def __init__(self, K: int, root: int, fps: float) -> None:
        self.K, self.root, self.fps = K, root, fps
        self.std_curves: list[torch.Tensor] = []
        self.apds: list[float] = []
        self.ades: list[float] = []
        self.fdes: list[float] = []
        self.speed_err: list[float] = []

    def update(self, traj: torch.Tensor, fake: torch.Tensor, real: torch.Tensor) -> None:
        """traj (B, K, T, 3), fake (B, K, T, J, 3), real (B, T, J, 3)."""
        for b in range(fake.shape[0]):
            if self.K > 1:
                self.std_curves.append(trajectory_std_over_time(traj[b]))
                self.apds.append(float(apd(fake[b].flatten(1))))
            a, f = ade_fde(fake[b], real[b])
            self.ades.append(float(a))
            self.fdes.append(float(f))
            self.speed_err.append(float(mean_speed_error(fake[b][:, :, self.root], real[b][:, self.root], self.fps)))

    def summary(self) -> dict[str, Any]:
        curve = torch.stack(self.std_curves).mean(0).tolist() if self.std_curves else []
        return {"traj_std_mean_m": float(np.mean(curve)) if curve else 0.0, "traj_std_curve_m": curve,
                "apd": float(np.mean(self.apds)) if self.apds else 0.0, "ade": float(np.mean(self.ades)),
                "fde": float(np.mean(self.fdes)), "speed_error_m_s": float(np.mean(self.speed_err))}


def _nc_replicates(folds: list[NonCollisionRatio], w: torch.Tensor, level: float) -> dict[str, Any]:
    """Bootstrap summary of the mean non-collision ratio from per-fold counts (weights ``w``)."""
    cf = torch.stack([m.collision_free.double() for m in folds])  # (F, radii, thresholds)
    tot = torch.stack([m.total.double() for m in folds])  # (F,)
    ratio = (w @ cf.flatten(1)) / (w @ tot).clamp_min(1)[:, None]  # (R, radii * thresholds)
    return bs_summary(ratio.mean(1).numpy(), float(merge_nc(folds).compute()["mean"]), level)


def _collision_replicates(col: dict[str, torch.Tensor], folds: torch.Tensor, F: int, w: torch.Tensor,
                          level: float, key: str = "any") -> dict[str, Any] | None:
    """Replicates of the share of motions colliding (``key``: any, box or walls)."""
    if not col or not bool(torch.isfinite(col["any"]).any()):
        return None
    num, den = fold_sums(col[key], folds, F)
    return bs_summary(ratio_replicates(num, den, w), float(num.sum() / den.sum()), level)


def _model_rows_replicates(row: str, nc: CollisionFamily, quality: QualityFamily, folds: torch.Tensor, K: int,
                           F: int, w: torch.Tensor, level: float) -> dict[str, Any]:
    """Non-collision, exact and box collision replicates of a row of K model motions per window."""
    out: dict[str, Any] = {"nc_ave": _nc_replicates(nc.parts(row), w, level)}
    col = quality.collisions(row)
    for name, key in (("exact_collision", "any"), ("box_collision", "box")):
        rep = _collision_replicates(col, folds.repeat_interleave(K), F, w, level, key)
        if rep is not None:
            out[name] = rep
    return out


def bootstrap(fid: FidFamily, fid_results: dict[str, Any], nc: CollisionFamily, quality: QualityFamily,
              folds: torch.Tensor, F: int, K: int, settings: dict[str, Any], seed: int) -> dict[str, Any]:
    """Sequence-bootstrap replicates (``sgm.metrics.bootstrap``: ``F`` folds of whole
    sequences of the split) of the generated row's Motion FID (short / mid / long / ave), mean non-collision
    ratio, exact and box collision rates, and of the control rows' under the same draws (paired
    differences)."""
    R, level = int(settings["replicates"]), float(settings["level"])
    w = bootstrap_weights(F, R, seed)
    reps = fid_replicates(fid.base, fid.folded, w)
    out: dict[str, Any] = {"replicates": R, "folds": F, "seed": seed, "level": level, "unit": "sequence",
                           "method": "fold bootstrap over the split's sequences (every window of a sequence in one fold; "
                                     "reference side fixed)"}
    for g in ("short", "mid", "long", "ave"):
        point = fid_results["gen"][g]
        out[f"fid_{g}"] = bs_summary(reps[g], float("nan") if point is None else float(point), level)
    out.update(_model_rows_replicates("gen", nc, quality, folds, K, F, w, level))
    if nc.controls:
        out["controls"] = {r: _model_rows_replicates(r, nc, quality, folds, K, F, w, level) for r in nc.controls}
    return out


def reference_bootstrap(rows: list[str], nc: CollisionFamily, quality: QualityFamily, folds: torch.Tensor, F: int,
                        settings: dict[str, Any], seed: int) -> dict[str, Any]:
    """The reference rows' replicates under the generated row's draws (``bootstrap``)."""
    level = float(settings["level"])
    w = bootstrap_weights(F, int(settings["replicates"]), seed)
    out: dict[str, Any] = {}
    for r in rows:
        ref_bs: dict[str, Any] = {}
        if r in nc.refs:
            ref_bs["nc_ave"] = _nc_replicates(nc.refs[r], w, level)
        col = _collision_replicates(quality.collisions(r), folds, F, w, level)
        if col is not None:
            ref_bs["exact_collision"] = col
        out[r] = ref_bs
    return out
