"""Cheap evaluation during training: the paper's metrics on a fixed set of validation windows.

:class:`QuickEval` (a Lightning callback, on by default: ``quick_eval.windows``) runs at the end
of every validation: one motion per window for Motion FID (against a fixed reference of
training windows, when the dataset's ERD bundle exists: ``sgm-eval task=train_erd``) and the
non-collision ratio, K motions per window for the trajectory spread at the last frame and APD,
and what users see (jitter, within-motion bone-length spread, foot skating, joints below the
floor and, where the scene geometry is stored, the exact collision rate; sgm.metrics.motion_quality). Values go to the
loggers as ``val/<name>`` and into ``history`` (one dict per validation, with the batch count),
which ``train()`` writes to ``result.json`` so that any point of a run can be compared and the
numbered checkpoint of the best one evaluated with ``sgm-eval``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

from sgm.data.datamodule import collate_windows
from sgm.metrics.collision import NonCollisionRatio
from sgm.metrics.diversity import apd
from sgm.metrics.controls import SCENE_INPUTS, other_view_partners, with_scene_of
from sgm.metrics.protocol import sample_seed

log = logging.getLogger(__name__)


class QuickEval(L.Callback):
    """Motion FID / non-collision / diversity / pose statistics on ``windows`` fixed val windows.

    ``bundle_path``: the ERD bundle (None or a missing file: no Motion FID, said once in the log).
    ``reference_windows`` real training windows make the FID reference (features computed once).
    """

    def __init__(self, windows: int = 128, num_samples: int = 3, reference_windows: int = 1000,
                 bundle_path: str | Path | None = None, batch_size: int = 32, seed: int = 0,
                 radii_mm: tuple[float, ...] = (30, 45, 60), thresholds: tuple[int, ...] = (40, 60, 80, 100),
                 amp: str | None = None, quality: dict[str, float] | None = None):
        self.amp = amp
        self.windows, self.K, self.reference_windows = int(windows), int(num_samples), int(reference_windows)
        self.bundle_path = None if bundle_path is None else Path(bundle_path)
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.radii_mm, self.thresholds = tuple(radii_mm), tuple(thresholds)
        self.quality = quality  # eval.yaml's quality block (None: motion_quality's defaults)
        self.history: list[dict[str, Any]] = []
        self._batches: list[dict[str, Any]] | None = None
        self._fid_ref = None
        self._gt: dict[str, float] = {}

    # ---- one-time setup -------------------------------------------------------------------------
    def _prepare(self, trainer, pl_module) -> None:
        ds = trainer.datamodule.val_set
        n = min(self.windows, len(ds))
        idx = np.linspace(0, len(ds) - 1, n).round().astype(int).tolist()  # spread over all sequences
        self._batches = []
        # the other-view control: each window's partner image (sgm.metrics.controls)
        partners = other_view_partners([ds.scene_name(i) for i in idx], [ds.sequence_name(i) for i in idx], range(n),
                                       self.seed)
        for s in range(0, n, self.batch_size):
            chunk = idx[s:s + self.batch_size]
            batch = collate_windows([ds[i] for i in chunk])
            batch["_clouds"] = [ds.scene_points(i, stride=1) for i in chunk]
            other = collate_windows([ds[idx[p]] for p in partners[s:s + self.batch_size]])
            batch["_other"] = {k: other[k] for k in SCENE_INPUTS if k in other}  # kept for the whole run: no more
            batch["_ids"] = chunk
            self._batches.append(batch)
        from sgm.metrics.scene_geometry import WindowGeometry

        self._geometry = WindowGeometry.from_dataset(ds, idx)
        # each window's frame-0 pose (absolute), for the first generated frame's jerk
        self._starts = torch.cat([b["start_root"][:, None] + b["init_pose"] for b in self._batches]).float()
        self._fid_ref = None
        if self.bundle_path is not None and self.bundle_path.is_file():
            from sgm.metrics.erd import load_erd_bundle
            from sgm.metrics.motion_fid import reference_fid

            bundle = load_erd_bundle(self.bundle_path, joint_set=pl_module.js.name)
            self._fid_ref, _ = reference_fid(bundle, self.bundle_path, ds.root, ds.spec, self.reference_windows,
                                             self.seed, amp=self.amp)
        else:
            log.info("quick eval: no ERD bundle at %s, so no val/fid_ave (sgm-eval task=train_erd builds it)",
                     self.bundle_path)
        reals = torch.cat([self._real(pl_module, b) for b in self._batches])
        self._gt = {f"gt_{k}": v for k, v in self._scores(pl_module, reals, reals[:, None], self._clouds()).items()
                    if k in ("fid_ave", "nc_ave", "jitter", "start_jerk", "bone_spread", "skating", "below_floor",
                             "foot_height", "starts_forward", "exact_collision", "box_collision")}

    def _clouds(self) -> list[np.ndarray]:
        return [c for b in self._batches for c in b["_clouds"]]

    @staticmethod
    def _real(pl_module, batch) -> torch.Tensor:
        from sgm.training.module import absolute, real_motion

        return absolute(real_motion(batch), batch["start_root"]).float()

    # ---- the metrics ------------------------------------------------------------------------------
    def _scores(self, pl_module, first: torch.Tensor, samples: torch.Tensor, clouds) -> dict[str, float]:
        """first (N, T, J, 3): one motion per window; samples (N, K, T, J, 3)."""
        out: dict[str, float] = {}
        if self._fid_ref is not None:
            fid = self._fid_ref.clone()
            fid.update(first, real=False)
            v = fid.compute()["ave"]
            out["fid_ave"] = float("nan") if v is None else float(v)
        nc = NonCollisionRatio(self.radii_mm, self.thresholds, bones=pl_module.js.name)
        nc.update(first, clouds)
        out["nc_ave"] = float(nc.compute()["mean"])
        from sgm.metrics.motion_quality import quality_metrics

        from sgm.metrics.motion_quality import thresholds

        kw = {} if self.quality is None else {**thresholds(self.quality), "radius_m": float(self.quality["bone_radius_m"])}
        q = quality_metrics(first, pl_module.js.name, pl_module.fps, self._geometry, start=self._starts, **kw)
        out["jitter"], out["bone_spread"] = q["jitter"], q["bone_len_std"]
        for k in ("start_jerk", "skating", "below_floor", "foot_height", "starts_forward", "exact_collision",
                  "box_collision"):
            if k in q:  # absent where the data has no floor / geometry
                out[k] = q[k]
        if samples.shape[1] > 1:
            root = samples[:, :, -1, pl_module.js.root]  # (N, K, 3) last-frame roots
            out["traj_std_last"] = float(root.std(dim=1, unbiased=False).norm(dim=-1).mean())
            out["apd"] = float(torch.stack([apd(s.flatten(1)) for s in samples]).mean())
        return out

    def _controls(self, pl_module, first: torch.Tensor, other: torch.Tensor) -> dict[str, float]:
        """Exact and box collision of the controls (``sgm.metrics.controls``): the first sample of
        each window turned by a random yaw about its start, and the sample drawn with the same
        latent from another view's image. Empty without stored scene geometry."""
        from sgm.metrics.controls import turned
        from sgm.metrics.exact_collision import BONE_RADIUS_M, exact_collisions, summarise_collisions

        starts = torch.cat([b["start_root"] for b in self._batches]).float()
        ids = [i for b in self._batches for i in b["_ids"]]
        radius = BONE_RADIUS_M if self.quality is None else float(self.quality["bone_radius_m"])
        rows = {"turned": turned(first, starts, pl_module.js.name, ids, self.seed, up=self._geometry.floor[:, :3]),
                "other_view": other}
        out: dict[str, float] = {}
        for name, m in rows.items():
            c = summarise_collisions(exact_collisions(m, pl_module.js.name, self._geometry, radius))
            if c is not None:
                out[f"{name}_exact_collision"], out[f"{name}_box_collision"] = c["rate"], c["box_rate"]
        return out

    @torch.no_grad()
    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        t0 = time.perf_counter()
        if self._batches is None:
            self._prepare(trainer, pl_module)
        samples, other = [], []
        for i, b in enumerate(self._batches):
            b = {k: (v.to(pl_module.device) if torch.is_tensor(v) else v) for k, v in b.items()}
            samples.append(pl_module.sample(b, self.K, seed=sample_seed(self.seed, i))["motion"].float().cpu())
            partner = {k: v.to(pl_module.device) for k, v in b["_other"].items() if torch.is_tensor(v)}
            other.append(pl_module.sample(with_scene_of(b, partner), 1, seed=sample_seed(self.seed, i)
                                          )["motion"][:, 0].float().cpu())
        samples = torch.cat(samples)
        scores = self._scores(pl_module, samples[:, 0], samples, self._clouds())
        scores.update(self._controls(pl_module, samples[:, 0], torch.cat(other)))
        scores.update(self._gt)
        scores["seconds"] = time.perf_counter() - t0
        pl_module.log_dict({f"val/{k}": v for k, v in scores.items() if k != "seconds"})
        self.history.append({"batch": int(pl_module.batches_seen), **{k: round(v, 5) for k, v in scores.items()}})
