"""The sweep driver: Optuna 5 studies over the same ``train(cfg)`` and ``evaluate(cfg)`` the CLIs use.

One process is one worker. Workers cooperate through the study's storage only (SQLite for one
machine, a JournalStorage file on shared disk or a PostgreSQL URL for many): a grid's points are
enqueued once, by the worker that creates the study (creation is atomic in the storage), and each
worker pops waiting points (also atomic), so no point runs twice. A search space is sampled by the
study's sampler until ``trials`` trials are finished or running.

Each trial: compose ``train.yaml`` with the sweep's overrides and the trial's values, train (its
validation's ``pruner.monitor`` is reported to Optuna for pruning), evaluate the final checkpoint,
log the evaluation into the trial's wandb run (group = sweep name) and finish it, and tell the
study the objective. Failures (exceptions, divergence, the time budget) are recorded as FAIL with
``fail_reason``; Ctrl-C (or SIGTERM, via the CLI) fails the running trial as "interrupted" and puts a grid point back in the
queue, so re-running the same command resumes the sweep.
"""

from __future__ import annotations

import difflib
import json
import logging
import math
import os
import socket
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import lightning as L
import optuna
from omegaconf import DictConfig

from sgm.errors import first_line, user_message
from sgm.provenance import git_revision
from sgm.sweep.spec import Sweep, SweepError, trial_overrides
from sgm.training.checks import compose_checked

log = logging.getLogger("sgm.sweep")

GRID_READY = "sgm_grid_size"
#: study user attribute: how each grid key is recorded ("int": a growing integer range, "choice")
GRID_KINDS = "sgm_grid_kinds"


def grid_kind(values: list[Any]) -> str:
    """"int" for a grid key of integers (seeds: the grid may grow), else "choice"."""
    return "int" if values and all(isinstance(v, int) and not isinstance(v, bool) for v in values) else "choice"


class TrialBudgetExceeded(RuntimeError):
    pass



def make_sampler(sweep: Sweep) -> optuna.samplers.BaseSampler:
    s = sweep.sampler
    seed = s.get("seed")
    if s["name"] == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if s["name"] == "tpe":
        # constraints reach TPE through each trial's set_constraint (run_trial), Optuna 5's way:
        # its constraints_func argument is deprecated
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=int(s.get("n_startup_trials", 5)))
    # grid points arrive through the queue; the sampler only ever sees enqueued (fixed) params
    return optuna.samplers.RandomSampler(seed=seed)


def seed_for_trial(sampler: optuna.samplers.BaseSampler, seed: int | None, number: int) -> None:
    """Re-seed the sampler's random state from (seed, trial number) before a trial's values are
    drawn. A seeded sampler in each of N workers would otherwise draw the same values N times;
    this way a single worker is reproducible and parallel workers never repeat each other's
    random draws. (Optuna keeps these states private; samplers without one are left alone.)"""
    if seed is None:
        return
    value = (int(seed) * 1_000_003 + int(number)) % 2**32
    for s in (sampler, getattr(sampler, "_random_sampler", None)):
        state = getattr(s, "_rng", None)
        if state is not None and hasattr(state, "rng"):
            state.rng.seed(value)


def make_pruner(sweep: Sweep) -> optuna.pruners.BasePruner:
    p = sweep.pruner
    if p["name"] == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=int(p.get("n_startup_trials", 4)),
                                           n_warmup_steps=int(p.get("n_warmup_steps", 0)))
    return optuna.pruners.NopPruner()


def _resume_attrs(run_dir: str | None) -> dict[str, str]:
    """What a queued grid point needs to go on from a stopped trial's ``last.ckpt`` (the one a
    SIGTERM / SIGINT saved, or the last periodic one of a killed worker): nothing when it has none."""
    if run_dir and (Path(run_dir) / "checkpoints" / "last.ckpt").is_file():
        return {"resume_from": str(run_dir)}
    return {}


def requeue_stale(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Optuna's callback for a trial failed for a stale heartbeat (its worker was killed): a grid
    point goes back to the queue; a search space samples a new trial anyway."""
    point = trial.params or trial.system_attrs.get("fixed_params")
    if trial.user_attrs.get("grid_point") and point:
        study.enqueue_trial(point, user_attrs={"grid_point": True, "retry_of": trial.number,
                                               **_resume_attrs(trial.user_attrs.get("run_dir"))})
        log.warning("trial %d had no heartbeat (worker killed?): failed, and its grid point %s queued again",
                    trial.number, point)
    else:
        log.warning("trial %d had no heartbeat (worker killed?): failed", trial.number)


class Heartbeat:
    """While a trial runs, record its heartbeat in the storage every ``interval`` seconds (a
    daemon thread), so that other workers can tell a live trial from one whose worker died."""

    def __init__(self, study: optuna.Study, trial: optuna.Trial):
        self.storage, self.trial_id = study._storage, trial._trial_id
        interval = getattr(self.storage, "get_heartbeat_interval", lambda: None)()
        self.interval = None if interval is None else float(interval)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while True:
            try:
                self.storage.record_heartbeat(self.trial_id)
            except Exception as e:  # a database hiccup must not kill the trial; the next beat retries
                log.warning("heartbeat of trial %s not recorded: %s", self.trial_id, e)
            if self._stop.wait(self.interval):
                return

    def __enter__(self) -> "Heartbeat":
        if self.interval is not None:
            self._thread = threading.Thread(target=self._run, name="sgm-heartbeat", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


def make_storage(url: str, heartbeat: dict[str, int] | None = None) -> optuna.storages.BaseStorage:
    """An Optuna storage from a URL. ``sqlite:///...`` waits up to 60 s for a lock held by another
    worker (sqlite3's default 5 s fails under load) and retries the first schema creation, which
    two workers starting at once can race on; ``journal:///<file>`` is a JournalStorage file (for
    shared disks without a database server; no heartbeat); anything else (``postgresql://...``)
    is handed to SQLAlchemy as it is. ``heartbeat`` ({"interval", "grace_period"} seconds) turns
    on Optuna's heartbeat: a running trial without one for grace_period is failed by the next
    worker that looks (``requeue_stale`` queues a grid point again)."""
    if url.startswith("journal://"):
        from optuna.storages.journal import JournalFileBackend

        path = Path(url[len("journal://"):])
        path.parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    kw: dict[str, Any] = {}
    if heartbeat is not None:
        kw.update(heartbeat_interval=int(heartbeat["interval"]), grace_period=int(heartbeat["grace_period"]),
                  heartbeat_stale_trial_callback=requeue_stale)
    if url.startswith("sqlite:"):
        kw["engine_kwargs"] = {"connect_args": {"timeout": 60}}
        db = url[len("sqlite:///"):]
        if db and not Path(db).parent.is_dir():
            raise SweepError(f"storage={url}: the folder {Path(db).parent} does not exist")
    for attempt in range(5):
        try:
            with warnings.catch_warnings():  # the heartbeat options are "experimental" since Optuna 2.9
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return optuna.storages.RDBStorage(url, **kw)
        except Exception as e:  # sqlalchemy's OperationalError ("table ... already exists", "locked")
            # two workers creating one schema at once race (a table that "already exists", a UNIQUE /
            # duplicate-key violation on alembic_version, a locked SQLite file): retry those
            race = ("locked", "already exists", "UNIQUE constraint", "duplicate key", "IntegrityError")
            if attempt == 4 or not any(r in f"{type(e).__name__}: {e}" for r in race):
                # a URL SQLAlchemy cannot parse, a missing driver, a server that does not answer
                raise SweepError(f"storage={url} is not a usable Optuna storage URL "
                                 f"({type(e).__name__}: {first_line(e)[:200]})") from None
            log.debug("storage %s not ready (%s); retrying", url, e)
            time.sleep(0.5 + attempt)
    raise AssertionError("unreachable")


def open_study(sweep: Sweep) -> optuna.Study:
    """Create or load the study; the creating worker enqueues the grid, the others wait for it."""
    made, p = [], sweep.dir
    while not p.exists() and p != p.parent:
        made.append(p)
        p = p.parent
    sweep.dir.mkdir(parents=True, exist_ok=True)
    if sweep.heartbeat is not None and sweep.storage.startswith("journal://"):
        log.warning("heartbeat: a JournalStorage has none; a killed worker's trial stays RUNNING (use SQLite or "
                    "PostgreSQL, or fail it by hand)")
    try:
        storage = make_storage(sweep.storage, sweep.heartbeat)
    except SweepError:
        for d in made:  # nothing half-written: remove the (still empty) folders made for this storage
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        raise
    kw = dict(storage=storage, study_name=sweep.name, sampler=make_sampler(sweep), pruner=make_pruner(sweep))
    try:
        study = optuna.create_study(direction=sweep.direction, load_if_exists=False, **kw)
        created = True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(**kw)
        created = False
    if sweep.is_grid:
        if created:
            study.set_user_attr(GRID_KINDS, {k: grid_kind(v) for k, v in sweep.grid.items()})
            for p in sweep.grid_points():
                study.enqueue_trial(p, user_attrs={"grid_point": True})
            study.set_user_attr(GRID_READY, len(sweep.grid_points()))
        else:
            for _ in range(300):  # the creator enqueues within milliseconds; wait at most 30 s
                if GRID_READY in study.user_attrs:
                    break
                time.sleep(0.1)
            else:
                raise SweepError(f"study {sweep.name!r} in {sweep.storage} has no grid queue (was it created "
                                 f"by another sweep file?)")
            if study.user_attrs[GRID_READY] != len(sweep.grid_points()):
                grow_grid(study, sweep)
    had = study.user_attrs.get("protocol", sweep.protocol)
    if had != sweep.protocol:  # a grid's finished points would pass for this protocol's
        raise SweepError(f"study {sweep.name!r} in {sweep.storage} was run with protocol={had}, this command asks "
                         f"for protocol={sweep.protocol}: give it its own name=... (or dir=...)")
    study.set_user_attr("protocol", sweep.protocol)
    study.set_user_attr("sweep", json.loads(json.dumps(sweep.raw, default=str)))
    return study


def grow_grid(study: optuna.Study, sweep: Sweep) -> int:
    """The sweep file's grid has points the study lacks: queue only those (finished trials are
    kept). Refused in one line when a point of the study is no longer in the file, or when a key
    whose values changed is a list of choices in this study (only integer keys such as seeds can
    grow). Grow from one worker, then start the others. Returns the number of points queued."""
    kinds = study.user_attrs.get(GRID_KINDS, {})
    have = [t.params or t.system_attrs.get("fixed_params", {}) for t in study.get_trials(deepcopy=False)
            if t.user_attrs.get("grid_point")]
    keys = list(sweep.grid)
    for k in keys:
        old = sorted({str(p.get(k)) for p in have})
        new = sorted(str(v) for v in sweep.grid[k])
        if set(old) - set(new):
            raise SweepError(f"{sweep.path}: grid.{k} dropped {sorted(set(old) - set(new))}, which study "
                             f"{sweep.name!r} has run or queued: a grid may only grow (use another name or dir)")
        if set(new) != set(old) and kinds.get(k) != "int":
            raise SweepError(f"{sweep.path}: grid.{k} changed, but study {sweep.name!r} records it as a list of "
                             f"choices, which cannot grow (only integer keys such as seeds can): use another name or dir")
    seen = {tuple(str(p.get(k)) for k in keys) for p in have}
    new_points = [p for p in sweep.grid_points() if tuple(str(p[k]) for k in keys) not in seen]
    for p in new_points:
        study.enqueue_trial(p, user_attrs={"grid_point": True})
    study.set_user_attr(GRID_READY, len(sweep.grid_points()))
    log.info("grid of study %r grown by %d points (finished trials kept)", sweep.name, len(new_points))
    return len(new_points)


def _same_point(a: dict, b: dict) -> bool:
    return all(str(a.get(k)) == str(b.get(k)) for k in set(a) | set(b))


def requeue_failed(study: optuna.Study, sweep: Sweep) -> int:
    """Enqueue again every grid point whose trials all failed (run this from one worker)."""
    trials = study.get_trials(deepcopy=False)
    n = 0
    for p in sweep.grid_points():
        mine = [t for t in trials if t.user_attrs.get("grid_point") and _same_point(t.params or t.system_attrs.get(
            "fixed_params", {}), p)]
        if mine and all(t.state == optuna.trial.TrialState.FAIL for t in mine):
            study.enqueue_trial(p, user_attrs={"grid_point": True})
            n += 1
    return n


def suggest(trial: optuna.Trial, sweep: Sweep) -> dict[str, Any]:
    """The trial's values for every swept key (grid points come fixed from the queue)."""
    params: dict[str, Any] = {}
    if sweep.is_grid:
        kinds = trial.study.user_attrs.get(GRID_KINDS) or {}  # a study from before: every key a choice
        for k, values in sweep.grid.items():
            if kinds.get(k) == "int":
                # an integer range, not a list of choices: Optuna refuses a categorical whose choices
                # change within a study, so a grid of seeds could not grow
                params[k] = trial.suggest_int(k, min(values), max(values))
            else:
                params[k] = trial.suggest_categorical(k, values)
        return params
    for k, d in sweep.space.items():
        if d["type"] == "float":
            params[k] = trial.suggest_float(k, float(d["low"]), float(d["high"]), log=bool(d.get("log")),
                                            step=d.get("step"))
        elif d["type"] == "int":
            params[k] = trial.suggest_int(k, int(d["low"]), int(d["high"]), log=bool(d.get("log")),
                                          step=int(d.get("step", 1)))
        else:
            params[k] = trial.suggest_categorical(k, d["choices"])
    return params


def trial_label(number: int, params: dict[str, Any], row: str | None = None) -> str:
    """A folder and wandb run name: ``t003-mdpc-seed1`` (no characters Hydra would parse). ``row``:
    the composed ``ablation.name`` (the flags' row), which names the run when it differs from the
    swept ``ablation`` option (a base override toggled a flag)."""
    if row is not None and "ablation" in params:
        params = {**params, "ablation": row}
    parts = []
    for k, v in params.items():
        v = f"{v:.4g}" if isinstance(v, float) else str(v)
        parts.append(v if k == "ablation" else f"{k.split('.')[-1]}{v}")
    label = f"t{number:03d}-" + "-".join(parts)
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)[:80]


def train_config(sweep: Sweep, params: dict[str, Any], run_dir: Path, label: str, resume: bool = False) -> DictConfig:
    """The trial's ``train.yaml``; ``resume``: go on from ``<run_dir>/checkpoints/last.ckpt``."""
    cfg = compose_checked("train", sweep.train + trial_overrides(params)
                          + [f"run_dir={run_dir}", f"group={sweep.name}", f"name={label}"]
                          + (["ckpt_path=last"] if resume else []))
    if cfg.logger.kind == "wandb":
        cfg.logger.job_type = "sweep-trial"
    return cfg


def eval_config(sweep: Sweep, cfg: DictConfig, ckpt: Path, out: Path) -> DictConfig:
    ev = [f"{k}={json.dumps(v) if isinstance(v, list) else v}" for k, v in sweep.eval.items()]
    return compose_checked("eval", [f"ckpt={ckpt}", f"data.root={cfg.data.root}", f"out={out}",
                                                    f"seed={cfg.seed}",
                            "progress=false"] + ev)


def check_compose(sweep: Sweep) -> None:
    """Compose the first trial's configs before any work so that a bad key fails in one line."""
    from sgm.eval.columns import metric_names
    from sgm.eval.evaluate import validate_eval_config
    from sgm.training.train import validate_config

    if sweep.is_grid:
        samples = [sweep.grid_points()[0]]
    else:
        samples = [{k: (d["choices"][0] if d["type"] == "categorical" else d["low"]) for k, d in sweep.space.items()}]
    for p in samples:
        try:
            cfg = train_config(sweep, p, sweep.dir / "trials" / "check", trial_label(0, p))
            validate_config(cfg)
        except SweepError:
            raise
        except Exception as e:  # hydra's errors are multi-line; keep the first
            first = user_message(e) or first_line(e)
            raise SweepError(f"{sweep.path}: trial overrides {trial_overrides(p)} do not compose: {first}") from None
        try:
            ecfg = eval_config(sweep, cfg, Path("x.ckpt"), Path("x"))
            validate_eval_config(ecfg, files=False)
        except Exception as e:
            first = user_message(e) or first_line(e)
            raise SweepError(f"{sweep.path}: eval.{first}") from None
        known = metric_names(ecfg.splits, ecfg.collision.radii_mm, ecfg.references.rows, ecfg.controls.rows)
        for where, m in [("objective.metric", sweep.metric)] + [
                (f"objective.constraints[{i}].metric", c["metric"]) for i, c in enumerate(sweep.constraints)]:
            if m not in known:
                near = difflib.get_close_matches(m, sorted(known), n=1)
                raise SweepError(f"{sweep.path}: {where}={m!r} is not a metric this evaluation produces"
                                 f"{f' (did you mean {near[0]}?)' if near else ''}; the splits are "
                                 f"{', '.join(ecfg.splits)}")


class TrialCallback(L.Callback):
    """Reports the sweep's ``pruner.monitor`` (a quick-validation metric, lower is better) to
    Optuna at each validation and stops training when the trial should be pruned or has used its
    time budget (the driver then raises, outside Lightning)."""

    def __init__(self, trial: optuna.Trial, budget_s: float | None, t0: float, monitor: str | None = None):
        self.trial, self.budget_s, self.t0, self.monitor = trial, budget_s, t0, monitor
        self.pruned_at: int | None = None
        self.over_budget = False
        self._warned = False

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.budget_s is not None and time.time() - self.t0 > self.budget_s:
            self.over_budget = True
            trainer.should_stop = True

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or self.monitor is None:  # None: no pruner, nothing to report
            return
        if self.monitor not in trainer.callback_metrics:
            if not self._warned:
                self._warned = True
                log.warning("pruner.monitor=%s is not logged by this trial's validation (have: %s): it is never "
                            "pruned", self.monitor, ", ".join(sorted(k for k in trainer.callback_metrics
                                                                     if k.startswith("val/"))) or "nothing")
            return
        value = float(trainer.callback_metrics[self.monitor])
        if not math.isfinite(value):
            return
        step = int(pl_module.batches_seen)
        self.trial.report(value, step)
        if self.trial.should_prune():
            self.pruned_at = step
            trainer.should_stop = True


def log_to_wandb(run, metrics: dict[str, float], results: dict[str, Any], eval_dir: Path) -> None:
    """Evaluation into the trial's wandb run: summary metrics, the tables, the plots and the
    results.json artifact (``sgm.eval.wandb_log``, as ``sgm-eval`` logs its own run)."""
    from sgm.eval.wandb_log import log_evaluation

    log_evaluation(run, results, eval_dir, metrics)


def run_trial(trial: optuna.Trial, sweep: Sweep, on_params: Callable[[dict], None] | None = None,
              revision: str | None = None) -> float:
    """Train + evaluate one trial; returns the objective value (raises on failure / pruning)."""
    from sgm.eval.columns import flat_metrics
    from sgm.eval.evaluate import evaluate
    from sgm.training.train import train

    t0 = time.time()
    params = suggest(trial, sweep)
    if on_params is not None:
        on_params(params)
    row = str(train_config(sweep, params, sweep.dir / "trials" / "probe", "probe").ablation.name)
    label = trial_label(trial.number, params, row)
    run_dir = sweep.dir / "trials" / label
    resume = trial.user_attrs.get("resume_from")  # a stopped trial of this grid point: go on from its last.ckpt
    if resume and (Path(resume) / "checkpoints" / "last.ckpt").is_file():
        run_dir, label = Path(resume), Path(resume).name
        log.info("trial %d resumes %s from its last.ckpt", trial.number, run_dir)
    else:
        resume = None
    trial.set_user_attr("run_dir", str(run_dir))
    trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
    trial.set_user_attr("revision", revision or git_revision())
    cfg = train_config(sweep, params, run_dir, label, resume=resume is not None)
    trial.set_user_attr("ablation", str(cfg.ablation.name))
    trial.set_user_attr("seed", int(cfg.seed))
    monitor = sweep.pruner.get("monitor")  # required with a pruner (sgm.sweep.spec)
    cb = TrialCallback(trial, sweep.trial_budget_s, t0, monitor)
    log.info("trial %d: %s -> %s", trial.number, " ".join(trial_overrides(params)), run_dir)
    wandb_run = None
    try:
        result = train(cfg, callbacks=[cb], finish_wandb=False)
        wandb_run = result.get("wandb_run")
        trial.set_user_attr("train_seconds", round(result["fit_seconds"], 1))
        trial.set_user_attr("batches", int(result["batches_seen"]))
        if result.get("stopped_early"):  # the protocol's stopping rule ended it, not its batch cap
            trial.set_user_attr("stopped_early", result["stopped_early"])
        if cb.over_budget:
            raise TrialBudgetExceeded(f"training passed the trial budget of {sweep.trial_budget_s:.0f} s "
                                      f"after {result['batches_seen']} batches")
        if cb.pruned_at is not None:
            raise optuna.TrialPruned(f"pruned at batch {cb.pruned_at} ({monitor})")
        ecfg = eval_config(sweep, cfg, Path(result["checkpoint"]), run_dir / "eval")
        results = evaluate(ecfg)
        metrics = flat_metrics(results)
        trial.set_user_attr("metrics", {k: (v if math.isfinite(v) else None) for k, v in metrics.items()})
        trial.set_user_attr("seconds", round(time.time() - t0, 1))
        if wandb_run is not None:
            log_to_wandb(wandb_run, metrics, results, run_dir / "eval")
        if sweep.trial_budget_s is not None and time.time() - t0 > sweep.trial_budget_s:
            raise TrialBudgetExceeded(f"training + evaluation took {time.time() - t0:.0f} s, over the trial budget "
                                      f"of {sweep.trial_budget_s:.0f} s")
        if sweep.metric not in metrics:
            raise SweepError(f"objective.metric={sweep.metric!r} is not an evaluation metric (have: "
                             f"{', '.join(sorted(metrics))})")
        value = metrics[sweep.metric]
        if not math.isfinite(value):
            raise ValueError(f"{sweep.metric} is not finite ({value})")
        if sweep.constraints:  # Optuna's convention: feasible when every value is <= 0
            cons = []
            for c in sweep.constraints:
                v = metrics[c["metric"]]
                cons.append((float(c["min"]) - v) if "min" in c else (v - float(c["max"])))
            for i, v in enumerate(cons):  # keys "0", "1", ...: what constraints_func stored in earlier studies
                trial.set_constraint(str(i), v)
            trial.set_user_attr("constraint", cons)
        return float(value)
    finally:
        if wandb_run is not None:
            import wandb

            wandb.finish()


def _counts(study: optuna.Study) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        out[t.state.name] = out.get(t.state.name, 0) + 1
    return out


def run_sweep(sweep: Sweep, max_trials: int | None = None) -> optuna.Study:
    """This worker's share of the sweep: run trials until the study is done (or ``max_trials``)."""
    check_compose(sweep)
    revision = git_revision()  # when the worker starts: the code its trials run
    study = open_study(sweep)
    from sgm.atomic import write_json

    write_json(sweep.dir / "sweep.json", sweep.raw, indent=1, default=str)
    done_here, failures = 0, 0
    TS = optuna.trial.TrialState
    while max_trials is None or done_here < max_trials:
        with warnings.catch_warnings():  # trials of killed workers: failed, grid points queued again
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        c = _counts(study)
        if sweep.is_grid:
            if c.get("WAITING", 0) == 0:
                break
        elif sum(c.get(s, 0) for s in ("COMPLETE", "PRUNED", "RUNNING", "WAITING")) >= sweep.trials:
            break
        trial = study.ask()
        seed_for_trial(study.sampler, sweep.sampler.get("seed"), trial.number)
        current: dict[str, Any] = {}
        if sweep.is_grid and not trial.user_attrs.get("grid_point"):
            # another worker popped the last point between our check and our ask
            trial.set_user_attr("fail_reason", "grid exhausted (another worker took the last point)")
            study.tell(trial, state=TS.FAIL)
            break
        try:
            with Heartbeat(study, trial):
                value = run_trial(trial, sweep, on_params=current.update, revision=revision)
        except optuna.TrialPruned as e:
            trial.set_user_attr("prune_reason", str(e))
            study.tell(trial, state=TS.PRUNED)
            log.info("trial %d pruned: %s", trial.number, e)
        except (KeyboardInterrupt, SystemExit):  # Lightning turns Ctrl-C during fit into sys.exit(1)
            trial.set_user_attr("fail_reason", "interrupted (SIGINT/SIGTERM)")
            study.tell(trial, state=TS.FAIL)
            if sweep.is_grid and current:
                study.enqueue_trial(current, user_attrs={"grid_point": True, "retry_of": trial.number,
                                                         **_resume_attrs(trial.user_attrs.get("run_dir"))})
            log.warning("interrupted: trial %d marked failed%s; re-run the same command to resume", trial.number,
                        " and its grid point queued again" if sweep.is_grid else "")
            raise KeyboardInterrupt from None
        except Exception as e:  # recorded, and the sweep goes on
            reason = f"{type(e).__name__}: {e}".splitlines()[0][:500]
            trial.set_user_attr("fail_reason", reason)
            study.tell(trial, state=TS.FAIL)
            failures += 1
            log.error("trial %d failed: %s", trial.number, reason)
            if failures >= sweep.max_failures:
                log.error("%d failures in this worker: stopping (max_failures)", failures)
                break
        else:
            study.tell(trial, value)
            log.info("trial %d: %s = %.4g", trial.number, sweep.metric, value)
        done_here += 1
    return study
