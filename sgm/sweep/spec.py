"""Sweep files (``sweeps/<name>.yaml``): what they hold, how they are checked, how overrides apply.

A sweep file is plain YAML (not a Hydra config) with these keys::

    name: ablation_table1            # study name, wandb group, default folder runs/sweeps/<name>
    base: [experiment=cpu_budget]    # train.yaml overrides shared by every trial
    protocol: cpu                    # which entry of ``protocols`` to use
    protocols:
      cpu: {train: [max_batches=250], eval: {max_windows: 300}, trial_budget_s: 1200}
      long: {train: [...], grid: {ablation: [csgn, mdpc]}}   # a protocol may replace grid entries
    # a protocol other than the file's own runs as its own study: name <name>-<protocol> (folder,
    # wandb group) and report files <out>_<protocol>.md, so its points never pass for the default's
    grid: {ablation: [csgn, mdpc], seed: [0, 1]}          # either a grid ...
    space:                                               # ... or a search space
      model.alpha: {type: float, low: 0.03, high: 0.12, log: true}
      model.context.crop_size: {type: categorical, choices: [8, 16, 32]}
    objective: {metric: test/fid_ave, direction: minimize,
                constraints: [{metric: test/nc_ave, min: 0.8}]}
    trials: 20                       # search spaces only; a grid runs each point once
    sampler: {name: tpe, seed: 0}    # tpe | random | grid
    pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 100,   # or none
             monitor: val/fid_ave}   # the quick validation's metric it reads (lower is better)
    storage: null                    # default sqlite:///<dir>/study.db; any Optuna storage URL
    dir: null                        # default runs/sweeps/<name>
    trial_budget_s: 1800             # a trial (training + evaluation) running longer fails
    heartbeat: {interval: 60, grace_period: 300}   # (the defaults) a RUNNING trial whose worker
                                     # wrote no heartbeat for grace_period s is failed, its grid
                                     # point queued again; null: off. SQLite / PostgreSQL only
    report: {group_by: [ablation], out: docs/results/x.md, notes: docs/results/x_notes.md}

Metric names are the flat keys of :func:`sgm.eval.evaluate.flat_metrics` (``<split>/fid_ave``,
``<split>/nc_ave``, ...).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

KNOWN_KEYS = {"name", "description", "base", "protocol", "protocols", "grid", "space", "objective", "trials",
              "sampler", "pruner", "storage", "dir", "trial_budget_s", "report", "eval", "train", "max_failures",
              "heartbeat"}
#: Optuna heartbeat of a running trial (seconds); a sweep file's ``heartbeat`` keys replace these
HEARTBEAT = {"interval": 60, "grace_period": 300}
SPACE_TYPES = {"float", "int", "categorical"}


class SweepError(ValueError):
    """A sweep file or a sweep override is invalid; the message names the file and key."""


@dataclass
class Sweep:
    name: str
    path: Path
    train: list[str]                     # Hydra overrides of train.yaml shared by all trials
    eval: dict[str, Any]                 # eval.yaml overrides (max_windows, num_samples, splits ...)
    grid: dict[str, list] | None
    space: dict[str, dict] | None
    metric: str
    direction: str
    constraints: list[dict]
    trials: int
    sampler: dict[str, Any]
    pruner: dict[str, Any]
    storage: str
    dir: Path
    trial_budget_s: float | None
    report: dict[str, Any]
    protocol: str | None
    max_failures: int
    heartbeat: dict[str, int] | None = None  # {"interval": s, "grace_period": s}; None: off
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def is_grid(self) -> bool:
        return self.grid is not None

    def grid_points(self) -> list[dict[str, Any]]:
        """Every combination of the grid, in file order (first key slowest)."""
        keys = list(self.grid or {})
        return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]


def _override_value(v: Any) -> str:
    """A Python value as a Hydra override value."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_override_value(x) for x in v) + "]"
    return str(v)


def trial_overrides(params: dict[str, Any]) -> list[str]:
    """Trial parameters -> Hydra overrides (``ablation=mdpc``, ``model.alpha=0.05``)."""
    return [f"{k}={_override_value(v)}" for k, v in params.items()]


def _as_override_list(where: str, value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, dict):
        return [f"{k}={_override_value(v)}" for k, v in value.items()]
    if isinstance(value, list) and all(isinstance(x, str) and "=" in x for x in value):
        return list(value)
    raise SweepError(f"{where} must be a list of key=value overrides or a mapping, got {value!r}")


def _check_space(path: Path, space: Any) -> dict[str, dict]:
    if not isinstance(space, dict) or not space:
        raise SweepError(f"{path}: space must be a non-empty mapping of config key -> distribution")
    for key, d in space.items():
        where = f"{path}: space.{key}"
        if not isinstance(d, dict) or d.get("type") not in SPACE_TYPES:
            raise SweepError(f"{where}.type must be one of {', '.join(sorted(SPACE_TYPES))}")
        if d["type"] == "categorical":
            if not isinstance(d.get("choices"), list) or not d["choices"]:
                raise SweepError(f"{where}.choices must be a non-empty list")
            continue
        for b in ("low", "high"):
            if not isinstance(d.get(b), (int, float)) or isinstance(d.get(b), bool):
                raise SweepError(f"{where}.{b} must be a number, got {d.get(b)!r}")
        if not d["low"] < d["high"]:
            raise SweepError(f"{where}: low={d['low']} must be below high={d['high']}")
        if d.get("log") and d["low"] <= 0:
            raise SweepError(f"{where}: log=true needs low > 0, got {d['low']}")
        if d["type"] == "int" and not (float(d["low"]).is_integer() and float(d["high"]).is_integer()):
            raise SweepError(f"{where}: an int range needs integer bounds")
    return space


def _set_dotted(d: dict, dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    if keys[0] in ("space", "grid") and isinstance(d.get(keys[0]), dict) and len(keys) > 1:
        # their keys are dotted config keys themselves: space.model.alpha.low -> space["model.alpha"]["low"]
        rest = ".".join(keys[1:])
        for k in sorted(d[keys[0]], key=len, reverse=True):
            if rest == k or rest.startswith(k + "."):
                keys = [keys[0], k] + (rest[len(k) + 1:].split(".") if rest != k else [])
                break
    for k in keys[:-1]:
        if not isinstance(d.get(k), dict):
            d[k] = {}
        d = d[k]
    d[keys[-1]] = value


def load_sweep(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Sweep:
    """Read and check a sweep file. ``overrides`` are ``key=value`` strings: keys of the sweep file
    (``trials=4``, ``protocol=gpu``, ``sampler.seed=1``, ``eval.max_windows=50``) change the sweep;
    any other key (``data.root=...``) is appended to every trial's train overrides."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {path} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()[0]
        raise SweepError(f"{path}: not valid YAML ({first})") from None
    if not isinstance(raw, dict):
        raise SweepError(f"{path}: a sweep file is a mapping (name, base, grid or space, objective, ...)")
    extra_train: list[str] = []
    file_protocol = raw.get("protocol")
    keys_given = {ov.split("=", 1)[0] for ov in overrides}
    given = {k.split(".")[0] for k in keys_given}
    for ov in overrides:
        if "=" not in ov:
            raise SweepError(f"override {ov!r} is not key=value")
        key, value = ov.split("=", 1)
        if key.split(".")[0] in KNOWN_KEYS:
            _set_dotted(raw, key, yaml.safe_load(value) if value != "" else None)
        else:
            extra_train.append(ov)
    from sgm.errors import ConfigError
    from sgm.training.checks import check_finite

    try:
        check_finite(raw)  # NaN / inf anywhere in the sweep file (bounds, constraints, budgets ...)
    except ConfigError as e:
        raise SweepError(f"{path}: {e}") from None
    unknown = sorted(set(raw) - KNOWN_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(KNOWN_KEYS))})")
    name = raw.get("name")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise SweepError(f"{path}: name must be a non-empty string without spaces or slashes, got {name!r}")

    protocol = raw.get("protocol")
    proto: dict[str, Any] = {}
    if protocol is not None:
        protocols = raw.get("protocols") or {}
        if protocol not in protocols:
            raise SweepError(f"{path}: protocol={protocol!r} is not one of {', '.join(protocols) or '(none defined)'}")
        proto = protocols[protocol] or {}
        bad = sorted(set(proto) - {"train", "eval", "trial_budget_s", "trials", "description", "grid"})
        if bad:
            raise SweepError(f"{path}: protocols.{protocol}.{bad[0]} is not a protocol key "
                             "(train, eval, trial_budget_s, trials, grid)")
        if proto.get("grid") is not None:
            if not isinstance(raw.get("grid"), dict) or not isinstance(proto["grid"], dict):
                raise SweepError(f"{path}: protocols.{protocol}.grid replaces entries of the grid, which this file has not")
            unknown_keys = sorted(set(proto["grid"]) - set(raw["grid"]))
            if unknown_keys:
                raise SweepError(f"{path}: protocols.{protocol}.grid.{unknown_keys[0]} is not a key of grid")
            raw = {**raw, "grid": {**raw["grid"], **proto["grid"]}}
        if protocol != file_protocol:  # its own study, folder and report files
            if "name" not in given:
                name = raw["name"] = f"{name}-{protocol}"
            rep = dict(raw.get("report") or {})
            for k in ("out", "notes"):
                if rep.get(k) and f"report.{k}" not in keys_given:
                    rep[k] = str(Path(rep[k]).with_name(f"{Path(rep[k]).stem}_{protocol}{Path(rep[k]).suffix}"))
            raw = {**raw, "report": rep}
    train = (_as_override_list(f"{path}: base", raw.get("base"))
             + _as_override_list(f"{path}: protocols.{protocol}.train", proto.get("train"))
             + _as_override_list(f"{path}: train", raw.get("train")) + extra_train)
    ev = dict(proto.get("eval") or {})
    ev.update(raw.get("eval") or {})

    grid, space = raw.get("grid"), raw.get("space")
    if (grid is None) == (space is None):
        raise SweepError(f"{path}: give exactly one of grid (points to run) or space (a search space)")
    if grid is not None:
        if not isinstance(grid, dict) or not grid or not all(isinstance(v, list) and v for v in grid.values()):
            raise SweepError(f"{path}: grid must map config keys to non-empty lists of values")
    else:
        space = _check_space(path, space)

    obj = raw.get("objective") or {}
    metric = obj.get("metric")
    if not isinstance(metric, str) or "/" not in metric:
        raise SweepError(f"{path}: objective.metric must name an evaluation metric such as test/fid_ave, got {metric!r}")
    direction = obj.get("direction", "minimize")
    if direction not in ("minimize", "maximize"):
        raise SweepError(f"{path}: objective.direction must be minimize or maximize, got {direction!r}")
    constraints = obj.get("constraints") or []
    for i, c in enumerate(constraints):
        if not isinstance(c, dict) or "metric" not in c or not ({"min", "max"} & set(c)):
            raise SweepError(f"{path}: objective.constraints[{i}] needs metric and min or max")

    trials = proto.get("trials", raw.get("trials"))
    if grid is not None:
        n_points = math.prod(len(v) for v in grid.values())
        trials = n_points if trials is None else int(trials)
        if trials != n_points:
            raise SweepError(f"{path}: trials={trials} but the grid has {n_points} points (leave trials unset for a grid)")
    elif not isinstance(trials, int) or trials < 1:
        raise SweepError(f"{path}: trials must be a positive integer for a search space, got {trials!r}")

    sampler = dict(raw.get("sampler") or {"name": "grid" if grid is not None else "tpe"})
    sname = sampler.get("name")
    if grid is not None and sname != "grid":
        raise SweepError(f"{path}: a grid sweep uses sampler.name=grid, got {sname!r}")
    if grid is None and sname not in ("tpe", "random"):
        raise SweepError(f"{path}: sampler.name must be tpe or random for a search space, got {sname!r}")
    pruner = dict(raw.get("pruner") or {"name": "none"})
    if pruner.get("name") not in ("none", "median"):
        raise SweepError(f"{path}: pruner.name must be none or median, got {pruner.get('name')!r}")
    if pruner["name"] == "median":
        mon = pruner.get("monitor")
        if not (isinstance(mon, str) and mon.startswith("val/")):
            raise SweepError(f"{path}: pruner.monitor must name a quick-validation metric such as val/fid_ave "
                             f"(the pruner reads the validation split only), got {mon!r}")
        if direction != "minimize":  # Optuna's pruner compares the reports in the study's direction
            raise SweepError(f"{path}: pruner.name=median compares {mon} in the objective's direction, which is "
                             f"{direction}: the monitor must be lower-is-better, so use pruner.name=none")

    sweep_dir = Path(raw.get("dir") or f"runs/sweeps/{name}")
    storage = raw.get("storage") or f"sqlite:///{sweep_dir / 'study.db'}"
    budget = proto.get("trial_budget_s", raw.get("trial_budget_s"))
    if budget is not None and not float(budget) > 0:
        raise SweepError(f"{path}: trial_budget_s must be > 0 seconds, got {budget!r}")
    heartbeat = _check_heartbeat(path, raw.get("heartbeat", HEARTBEAT))
    return Sweep(name=name, path=path, train=train, eval=ev, grid=grid, space=space, metric=metric,
                 direction=direction, constraints=constraints, trials=int(trials), sampler=sampler, pruner=pruner,
                 storage=str(storage), dir=sweep_dir, trial_budget_s=None if budget is None else float(budget),
                 report=dict(raw.get("report") or {}), protocol=protocol,
                 max_failures=int(raw.get("max_failures", 5)), heartbeat=heartbeat, raw=raw)


def _check_heartbeat(path: Path, hb: Any) -> dict[str, int] | None:
    if hb is None:
        return None
    if not isinstance(hb, dict) or set(hb) - set(HEARTBEAT):
        raise SweepError(f"{path}: heartbeat must be null or a mapping with keys interval, grace_period, got {hb!r}")
    out = dict(HEARTBEAT, **hb)
    for k, v in out.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise SweepError(f"{path}: heartbeat.{k} must be a positive integer (seconds), got {v!r}")
    if out["grace_period"] <= out["interval"]:
        raise SweepError(f"{path}: heartbeat.grace_period={out['grace_period']} must exceed "
                         f"heartbeat.interval={out['interval']}")
    return out
