"""What a viewer notices in a motion: sliding feet, stretching bones, jitter, a body in the floor.

All functions take motions ``(N, T, J, 3)`` — absolute camera-frame joints in metres (the
frames 1..T of a window, in the camera of its condition frame) — as torch tensors (or numpy
arrays), the joint-set name and the frame rate, and return float64 CPU tensors with one value
per motion, NaN where a value cannot be computed (no floor known). ``summarise`` turns them into
plain floats (``None`` when no motion has a value).

Foot skating (``foot_skating``)
-------------------------------
GTA19 / PROX16 have no toe or heel joints, so the feet are the two **ankle** joints. An ankle
sits about 8 cm above the sole of a standing person (the synthetic body: ``ANKLE_HEIGHT`` =
0.08 m x scale 0.9-1.1), so "a foot within ``contact_height_m`` = 5 cm of the floor" is an ankle
whose height above the floor, minus ``ankle_offset_m`` = 0.08 m, is below 5 cm (ankle height
< 0.13 m), at both frames of a step t -> t+1. It *skates* over that step when it is also the
**supporting** foot — the lower ankle, or either when the two heights differ by less than
``support_tie_m`` = 1 cm — and its **horizontal** speed (the displacement's component in the
floor plane, times fps) exceeds ``speed_threshold_m_s`` = 0.25 m/s. The per-motion value is the
share of its ``2 (T - 1)`` (foot, step) pairs that skate; the mean over motions is the share of
all foot-steps (all motions have the same T).

Why these choices: 0.25 m/s is ~20 % of a walking speed (a planted foot moves < 0.05 m/s, a
swinging one ~2x the walking speed). Without the supporting-foot rule (``support_only=False``,
the plain "ankle within 5 cm and faster than 0.25 m/s"), the lower half of every swing counts:
the synthetic ground truth then scores ~0.28 (its swing foot leaves the floor at the body's
speed), versus ~0.09 with the rule (500 test windows of ``data/synth_default``). Either way the
GT row is not 0: compare generated values with GT, not with 0.

Below the floor (``below_floor``): 1 when any joint of the motion is more than ``tol_m`` = 2 cm
below the floor plane, else 0 (2 cm: the bound ``tests/test_synth.py`` holds the benchmark to;
the synthetic ground truth's lowest joint is ~7 cm above the floor).

Starts forwards (``starts_forward``, ``sgm.metrics.heading``): 1 when the first 16 frames' root
displacement along the floor lies within 45 degrees of the way the first pose faces, 0 when not,
NaN for a motion that moves less than 15 cm in them; its mean is the share of the moving motions
that walk the way they face (0.92 for the synthetic data's validation windows; 0.25 for paths
drawn without regard to the body).

Start jerk (``start_jerk``): the jitter of the first generated frame, which ``jitter`` (frames
1..T) leaves out: the mean over root-relative joints of |X_2 - 2 X_1 + X_0| (m/s^2), X_0 the
condition pose. A generator whose first frame jumps from the initial pose shows it here and
nowhere else (the synthetic data: ~1.2, as its other frames; round 27 of
docs/results/scene_probes.md found ~20x that). Computed where the caller gives the frame-0 pose.

Bone-length spread and jitter come from ``sgm.metrics.motion_stats.motion_statistics``
(``bone_len_std``: std over time of each bone's length (unbiased), mean over bones, metres;
``jitter``: mean |second difference| of root-relative joints, m/s^2).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torch import Tensor

from sgm.metrics.heading import horizontal, starts_forward
from sgm.metrics.motion_stats import acceleration, motion_statistics
from sgm.metrics.scene_geometry import heights_above_floor
from sgm.skeleton import get_joint_set

__all__ = [
    "ANKLE_OFFSET_M", "CONTACT_HEIGHT_M", "SKATING_SPEED_M_S", "SUPPORT_TIE_M", "BELOW_FLOOR_TOL_M", "FOOT_JOINTS",
    "foot_joints", "foot_skating", "below_floor", "foot_height", "start_jerk", "motion_quality", "summarise", "quality_metrics", "thresholds",
]

#: Height of the ankle joint above the sole (m): subtracted from ankle heights.
ANKLE_OFFSET_M = 0.08
#: A foot is in contact when its (sole) height is below this (m).
CONTACT_HEIGHT_M = 0.05
#: A foot in contact skates when it moves horizontally faster than this (m/s).
SKATING_SPEED_M_S = 0.25
#: The supporting foot: the lower ankle, or both when their heights differ by less than this (m).
SUPPORT_TIE_M = 0.01
#: A joint is below the floor when lower than -this (m).
BELOW_FLOOR_TOL_M = 0.02
FOOT_JOINTS = ("left_ankle", "right_ankle")


def _f64(x) -> Tensor:
    if isinstance(x, Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    return torch.from_numpy(np.array(x, dtype=np.float64))


def _check(motions, floor=None) -> tuple[Tensor, Tensor | None]:
    m = _f64(motions)
    if m.ndim != 4 or m.shape[-1] != 3:
        raise ValueError(f"motions must be (N, T, J, 3), got shape {tuple(m.shape)}")
    if floor is None:
        return m, None
    f = _f64(floor)
    if f.ndim == 1:
        f = f.expand(m.shape[0], 4)
    if tuple(f.shape) != (m.shape[0], 4):
        raise ValueError(f"floor must be (N, 4) planes [n, d] (or one (4,) plane), got shape {tuple(f.shape)}")
    return m, f


def foot_joints(joint_set: str) -> list[int]:
    js = get_joint_set(joint_set)
    return [js.index(n) for n in FOOT_JOINTS]


def foot_skating(motions, joint_set: str, fps: float, floor, *, contact_height_m: float = CONTACT_HEIGHT_M,
                 ankle_offset_m: float = ANKLE_OFFSET_M, speed_threshold_m_s: float = SKATING_SPEED_M_S,
                 support_only: bool = True, support_tie_m: float = SUPPORT_TIE_M) -> Tensor:
    """(N,) share of (ankle, step) pairs that skate (see the module docstring); NaN where the
    motion's floor plane (N, 4) is NaN. ``floor`` may also be one (4,) plane for all motions.
    ``support_only=False``: any foot in contact counts, not only the supporting (lower) one."""
    m, f = _check(motions, floor)
    if m.shape[1] < 2:
        raise ValueError("foot skating needs at least 2 frames")
    feet = m[:, :, foot_joints(joint_set)]  # (N, T, 2, 3)
    h = heights_above_floor(feet, f) - ankle_offset_m  # (N, T, 2)
    h = torch.maximum(h[:, 1:], h[:, :-1])  # (N, T-1, 2): in contact at both frames of the step
    contact = h < contact_height_m
    if support_only:
        contact &= h <= h.flip(-1) + support_tie_m
    v = (feet[:, 1:] - feet[:, :-1]) * fps  # (N, T-1, 2, 3)
    n = f[:, :3][:, None, None, :]
    vh = horizontal(v, n)
    fast = vh.norm(dim=-1) > speed_threshold_m_s
    share = (contact & fast).double().mean(dim=(1, 2))
    return torch.where(torch.isfinite(f).all(dim=1), share, torch.full_like(share, float("nan")))


def below_floor(motions, floor, tol_m: float = BELOW_FLOOR_TOL_M) -> Tensor:
    """(N,) 1.0 where any joint of the motion is more than ``tol_m`` below the floor, else 0.0;
    NaN where the floor is unknown."""
    m, f = _check(motions, floor)
    low = heights_above_floor(m, f).amin(dim=(1, 2))
    out = (low < -tol_m).double()
    return torch.where(torch.isfinite(f).all(dim=1), out, torch.full_like(out, float("nan")))


def foot_height(motions, joint_set: str, floor, ankle_offset_m: float = ANKLE_OFFSET_M) -> Tensor:
    """(N,) mean over frames of the lower sole's height above the floor (m): the lower ankle's
    height minus ``ankle_offset_m``. A walking body keeps it near 0 (one foot down); a floating
    motion lifts it; NaN where the floor is unknown. Compare with the data's, not with 0."""
    m, f = _check(motions, floor)
    h = heights_above_floor(m[:, :, foot_joints(joint_set)], f) - ankle_offset_m  # (N, T, 2)
    out = h.amin(dim=2).mean(dim=1)
    return torch.where(torch.isfinite(f).all(dim=1), out, torch.full_like(out, float("nan")))


def start_jerk(motions, start, joint_set: str, fps: float) -> Tensor:
    """(N,) the mean over root-relative joints of |X_2 - 2 X_1 + X_0| * fps^2 (m/s^2): ``motions``
    (N, T >= 2, J, 3) frames 1..T, ``start`` (N, J, 3) frame 0, absolute camera-frame joints."""
    m, x0 = _f64(motions), _f64(start)
    if m.ndim != 4 or m.shape[1] < 2 or tuple(x0.shape) != (m.shape[0],) + tuple(m.shape[2:]):
        raise ValueError(f"start must be (N, J, 3) for motions (N, T >= 2, J, 3), got {tuple(x0.shape)} "
                         f"and {tuple(m.shape)}")
    root = get_joint_set(joint_set).root
    x = torch.cat([x0[:, None], m[:, :2]], 1)
    return acceleration(x - x[:, :, root : root + 1], fps)[:, 0].mean(-1)


def motion_quality(motions, joint_set: str, fps: float, floor=None, *, contact_height_m: float = CONTACT_HEIGHT_M,
                   ankle_offset_m: float = ANKLE_OFFSET_M, speed_threshold_m_s: float = SKATING_SPEED_M_S,
                   support_tie_m: float = SUPPORT_TIE_M, below_floor_tol_m: float = BELOW_FLOOR_TOL_M,
                   start=None) -> dict[str, Tensor]:
    """Per-motion (N,) float64: ``skating`` (supporting foot), ``skating_any`` (any foot in
    contact), ``below_floor``, ``foot_height``, ``starts_forward`` (``sgm.metrics.heading``; NaN too
    for a motion that does not move) — NaN without a floor (``floor=None`` or NaN rows) — and
    ``bone_len_std`` (m), ``jitter`` (m/s^2) from ``motion_statistics``; with ``start`` (N, J, 3),
    the frame-0 poses, also ``start_jerk`` (m/s^2)."""
    m, f = _check(motions, floor)
    st = motion_statistics(m, joint_set, fps)
    kw = dict(contact_height_m=contact_height_m, ankle_offset_m=ankle_offset_m, speed_threshold_m_s=speed_threshold_m_s)
    if f is None:
        nan = torch.full((m.shape[0],), float("nan"), dtype=torch.float64)
        sk, ska, bf, fh, fw = nan, nan.clone(), nan.clone(), nan.clone(), nan.clone()
    else:
        sk = foot_skating(m, joint_set, fps, f, support_only=True, support_tie_m=support_tie_m, **kw)
        ska = foot_skating(m, joint_set, fps, f, support_only=False, **kw)
        bf = below_floor(m, f, below_floor_tol_m)
        fh = foot_height(m, joint_set, f, ankle_offset_m)
        fw = starts_forward(m, f[:, :3] / f[:, :3].norm(dim=-1, keepdim=True), get_joint_set(joint_set))
    out = {"skating": sk, "skating_any": ska, "below_floor": bf, "foot_height": fh, "starts_forward": fw,
           "bone_len_std": st["bone_len_std"], "jitter": st["jitter"]}
    if start is not None:
        out["start_jerk"] = start_jerk(m, start, joint_set, fps)
    return out


def summarise(per_motion: Mapping[str, Tensor]) -> dict[str, float | int | None]:
    """Means over the motions that have a value: ``{key: float or None}`` plus ``num_motions``
    and ``num_<key>`` (how many motions had a value) for keys that can be missing."""
    out: dict[str, float | int | None] = {}
    n = None
    for k, v in per_motion.items():
        v = _f64(v).reshape(-1)
        n = int(v.numel()) if n is None else n
        ok = torch.isfinite(v)
        out[k] = float(v[ok].mean()) if bool(ok.any()) else None
        if not bool(ok.all()):
            out[f"num_{k}"] = int(ok.sum())
    out["num_motions"] = 0 if n is None else n
    return out



def thresholds(settings: Mapping[str, float]) -> dict[str, float]:
    """eval.yaml's ``quality`` block (the thresholds' one home) as the keyword arguments of
    ``motion_quality`` (and ``radius_m`` of ``quality_metrics`` / ``exact_collisions``)."""
    q = settings
    return {"contact_height_m": float(q["contact_height_m"]), "ankle_offset_m": float(q["ankle_offset_m"]),
            "speed_threshold_m_s": float(q["skating_speed_m_s"]), "support_tie_m": float(q["support_tie_m"]),
            "below_floor_tol_m": float(q["below_floor_tol_m"])}


def quality_metrics(motions, joint_set: str, fps: float, geometry=None, *, radius_m: float | None = None,
                    **kwargs) -> dict[str, float]:
    """One call for a validation step: plain floats (means over the N motions) of ``skating``,
    ``skating_any``, ``below_floor``, ``bone_len_std``, ``jitter`` and, with stored geometry,
    ``exact_collision`` / ``box_collision`` / ``walls_collision``. Keys whose value needs a floor
    or geometry that the data lacks are left out (never 0).

    motions: (N, T, J, 3) camera-frame joints; geometry: a ``WindowGeometry`` with one row per
    motion (``WindowGeometry.from_dataset(val_set, batch["index"]).repeat_interleave(K)``) or
    None; kwargs: the thresholds of ``motion_quality`` and its ``start`` (the frame-0 poses, for
    ``start_jerk``); radius_m: the capsule radius
    (default ``exact_collision.BONE_RADIUS_M``).
    """
    from sgm.metrics.exact_collision import BONE_RADIUS_M, exact_collisions, summarise_collisions

    per = motion_quality(motions, joint_set, fps, None if geometry is None else geometry.floor, **kwargs)
    s = summarise(per)
    out = {k: float(v) for k, v in s.items() if k in per and v is not None}
    if geometry is not None:
        c = summarise_collisions(exact_collisions(motions, joint_set, geometry,
                                                  BONE_RADIUS_M if radius_m is None else radius_m))
        if c is not None:
            out.update(exact_collision=c["rate"], box_collision=c["box_rate"], walls_collision=c["walls_rate"])
    return out
