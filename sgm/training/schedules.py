"""Loss weights and learning rates that change with training (``model.weight_schedules``, beyond
the paper).

A schedule scales one weight of the generator's objective by a factor that is piecewise linear in
the batches seen, held at its first and last values outside the points::

    sgm-train ... model.weight_schedules.clearance=[[800,1.0],[1000,3.0]]

keeps the clearance hinge at its configured weight (``model.scene_terms.clearance_weight``) for
800 batches, then raises it to three times that weight by batch 1,000. A factor, not a value:
the configured weight still says whether the term is on at all (which data the windows carry,
which joints the skating term reads), and a schedule cannot switch on a term the config leaves
off. The factor is read from ``SGMModule.batches_seen``, which checkpoints keep, so a resumed run
follows the same schedule.

Why: round 10 of docs/results/scene_probes.md (the scene use fades between batches 800 and 1,600
while the walk is learned) asks for terms whose weight grows or decays with training; the issue
names a mode-seeking term that decays after a few hundred batches. The learning rates (``lr`` for
the generators and the scene encoder, ``lr_critic`` for the critics) follow the same rule, for runs
that train on past the end of the weights' schedules (round 19: both decayed to 0 after batch 1,600
calm the live weights, but the EMA copy's Motion FID rises all the same).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from typing import Any

from sgm.errors import ConfigError

#: What each schedule of ``model.weight_schedules`` scales (keys under ``model``): the weights the
#: generator step reads at every batch (the judge and the scene critics' negatives change what is
#: built, so not them; of the critics' weights the per-frame pose critic's, beyond the paper), the
#: count of first frames whose clearance hinge moves the body (rounded to a whole frame), and the
#: two optimisers' learning rates (set before each step).
SCALES = {"diversity": "loss.diversity_weight", "path_diversity": "loss.path_diversity_weight",
          "frame": "loss.weights.frame",
          "clearance": "scene_terms.clearance_weight", "floor": "scene_terms.floor_weight",
          "skate": "scene_terms.skate_weight", "pace": "scene_terms.pace_weight", "reach": "scene_terms.reach_weight",
          "jitter": "scene_terms.jitter_weight",
          "clearance_body": "scene_terms.clearance_body_frames",
          "lr": "optim.lr", "lr_critic": "optim.lr_critic"}

#: A rate left null that stands for another (the critics' rate is the generators' unless set).
FALLBACK = {"optim.lr_critic": "optim.lr"}

#: Schedules of a term that another switch builds: (the switch under ``model``, what it builds).
NEEDS = {"frame": ("critic.frame", "the per-frame pose critic")}

Points = tuple[tuple[int, float], ...]


def _lookup(model: Mapping[str, Any], path: str) -> Any:
    """``model.<path>`` for a dotted path, None where any part is missing."""
    node: Any = model
    for part in path.split("."):
        node = (node or {}).get(part)
    return node


def base_value(model: Mapping[str, Any], path: str) -> float:
    """The configured value a schedule scales: ``model.<path>`` (its FALLBACK where null), 0 if unset."""
    node = _lookup(model, path)
    if node is None and path in FALLBACK:
        return base_value(model, FALLBACK[path])
    return float(node or 0.0)


def check_schedules(model: Mapping[str, Any]) -> dict[str, Points]:
    """The model config's ``weight_schedules`` as ``{name: ((batch, factor), ...)}`` for the
    schedules that are set (null ones left out); ConfigError in one line naming the key for an
    unknown name, a point that is not ``[batch, factor]``, batches not rising strictly from >= 0, a
    negative factor, or a schedule of a weight the config leaves at 0 (it would do nothing)."""
    out: dict[str, Points] = {}
    for key, points in (model.get("weight_schedules") or {}).items():
        name = f"model.weight_schedules.{key}"
        if key not in SCALES:
            raise ConfigError(f"{name} is not a schedule (one of {', '.join(SCALES)})")
        if points is None:
            continue
        if key in NEEDS and not _lookup(model, NEEDS[key][0]):
            raise ConfigError(f"{name} scales {NEEDS[key][1]}, which model.{NEEDS[key][0]}=false leaves out")
        if base_value(model, SCALES[key]) <= 0:
            raise ConfigError(f"{name} scales model.{SCALES[key]}, which is 0: a schedule scales a weight, "
                              "it does not switch a term on")
        if not isinstance(points, Sequence) or isinstance(points, str) or not points:
            raise ConfigError(f"{name}: expected a list of [batch, factor] points, got {points!r}")
        parsed: list[tuple[int, float]] = []
        for i, pt in enumerate(points):
            if not _is_point(pt):
                raise ConfigError(f"{name}[{i}]: expected [batch, factor] (an integer and a number), got {pt!r}")
            b, f = int(pt[0]), float(pt[1])
            if not (math.isfinite(f) and f >= 0):
                raise ConfigError(f"{name}[{i}]: the factor must be a finite number >= 0, got {f}")
            if b < 0 or (parsed and b <= parsed[-1][0]):
                after = f" after {parsed[-1][0]}" if parsed else ""
                raise ConfigError(f"{name}[{i}]: the batches must rise strictly from >= 0, got {b}{after}")
            parsed.append((b, f))
        out[str(key)] = tuple(parsed)
    return out


def _is_point(pt: Any) -> bool:
    if isinstance(pt, str) or not isinstance(pt, Sequence) or len(pt) != 2:
        return False
    b, f = pt
    return isinstance(b, int) and isinstance(f, (int, float)) and not isinstance(b, bool) and not isinstance(f, bool)


def factor_at(points: Points, batch: int) -> float:
    """The schedule's factor after ``batch`` batches: linear between its points, its first factor
    before the first point, its last after the last."""
    batches = [b for b, _ in points]
    i = bisect.bisect_right(batches, batch)
    if i == 0:
        return points[0][1]
    if i == len(points):
        return points[-1][1]
    (b0, f0), (b1, f1) = points[i - 1], points[i]
    return f0 + (f1 - f0) * (batch - b0) / (b1 - b0)
