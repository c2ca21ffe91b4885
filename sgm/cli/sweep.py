"""``sgm-sweep sweeps/<name>.yaml [key=value ...]`` and ``sgm-report sweeps/<name>.yaml``.

Keys of the sweep file (``trials=``, ``protocol=``, ``storage=``, ``dir=``, ``eval.max_windows=``)
change the sweep; any other ``key=value`` is a train.yaml override appended to every trial
(``data.root=...``). Extra words: ``report=true`` (only write the report), ``max_trials=N``
(this worker runs at most N trials), ``retry_failed=true`` (queue failed grid points again).
"""

from __future__ import annotations

import logging
import shlex
import signal
import sys
from pathlib import Path

from sgm.cli.common import one_line_errors

log = logging.getLogger("sgm-sweep")
DRIVER_KEYS = ("report", "max_trials", "retry_failed")


def _split(argv: list[str]) -> tuple[str, list[str], dict[str, str]]:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip(), file=sys.stdout if argv else sys.stderr)
        sys.exit(0 if argv else 2)
    path, rest = argv[0], argv[1:]
    driver, overrides = {}, []
    for a in rest:
        k = a.split("=", 1)[0]
        if k in DRIVER_KEYS:
            if "=" not in a:
                raise ValueError(f"{a!r}: give {k}=<value>")
            driver[k] = a.split("=", 1)[1]
        else:
            overrides.append(a)
    return path, overrides, driver


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _truthy(v: str | None) -> bool:
    return str(v).lower() in ("1", "true", "yes", "on")


def _main(argv: list[str], report_only: bool = False) -> dict | None:
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    logging.getLogger("optuna").setLevel(logging.WARNING)
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    from sgm.sweep import load_sweep

    path, overrides, driver = _split(argv)
    sweep = load_sweep(path, overrides)
    command = "sgm-sweep " + " ".join(shlex.quote(a) for a in argv)
    if report_only or _truthy(driver.get("report")):
        import optuna

        from sgm.sweep.driver import make_storage
        from sgm.sweep.report import build_report

        db = sweep.storage[len("sqlite:///"):] if sweep.storage.startswith("sqlite:///") else None
        if db is not None and not Path(db).is_file():
            raise ValueError(f"no study database {db}: run sgm-sweep {path} first")
        try:
            study = optuna.load_study(study_name=sweep.name, storage=make_storage(sweep.storage))
        except KeyError:
            raise ValueError(f"no study {sweep.name!r} in {sweep.storage}: run sgm-sweep {path} first") from None
        rep = build_report(sweep, study, command=command.replace(" report=true", ""))
        print(rep["markdown"])
        print(f"sgm-sweep: report of {rep['records']} completed trials -> {rep['out']}", file=sys.stderr)
        return {"report": rep, "sweep": sweep, "study": study}
    from sgm.sweep.driver import open_study, requeue_failed, run_sweep

    if _truthy(driver.get("retry_failed")):
        if not sweep.is_grid:
            raise ValueError("retry_failed=true applies to grid sweeps (a search space samples new trials anyway)")
        n = requeue_failed(open_study(sweep), sweep)
        log.info("queued %d failed grid points again", n)
    max_trials = int(driver["max_trials"]) if "max_trials" in driver else None
    # a scheduler's SIGTERM takes the same path as Ctrl-C: the running trial is failed as
    # interrupted (and a grid point queued again) before the worker exits
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        study = run_sweep(sweep, max_trials=max_trials)
    except KeyboardInterrupt:
        print("sgm-sweep: interrupted; the study is consistent, re-run the same command to resume", file=sys.stderr)
        sys.exit(130)
    counts: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    print(f"sgm-sweep: study {sweep.name!r} ({sweep.storage}): "
          + ", ".join(f"{v} {k.lower()}" for k, v in sorted(counts.items())), file=sys.stderr)
    finished = counts.get("COMPLETE", 0) + counts.get("PRUNED", 0)
    if counts.get("WAITING", 0) == 0 and counts.get("RUNNING", 0) == 0 and (sweep.is_grid or finished >= sweep.trials):
        from sgm.sweep.report import build_report

        rep = build_report(sweep, study, command=command)
        print(f"sgm-sweep: report -> {rep['out']}", file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    one_line_errors("sgm-sweep")(_main)(sys.argv[1:] if argv is None else list(argv))


def report_main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else list(argv)
    if "--html" in args:  # a static page of a sweep or of an evaluation folder (sgm/eval/html.py)
        one_line_errors("sgm-report")(html_main)(args)
        return
    one_line_errors("sgm-report")(_main)(args, report_only=True)


HTML_USAGE = """sgm-report --html TARGET [--out DIR] [--samples N] [--seed S] [--split SPLIT] [--ckpt C] [--data-root D] [key=value ...]

TARGET: an sgm-eval folder (holding results.json), or a sweep file (sweeps/<name>.yaml, with
the sweep's key=value overrides after it). Writes DIR/index.html and DIR/assets/ (default DIR:
<eval folder>/html, or <sweep dir>/report/html); open it in a browser, no server needed.
--ckpt / --data-root replace the paths results.json names (e.g. relative to another folder)."""


def html_main(argv: list[str]) -> None:
    """``sgm-report --html``: the static page of an evaluation folder or of a sweep's report."""
    import argparse

    from sgm.eval.html import eval_page, sweep_page

    p = argparse.ArgumentParser(prog="sgm-report --html", usage=HTML_USAGE)
    p.add_argument("--html", action="store_true")
    p.add_argument("target")
    p.add_argument("--out", default=None)
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", default=None)
    p.add_argument("--ckpt", default=None)
    p.add_argument("--data-root", default=None)
    a, rest = p.parse_known_args(argv)
    if a.samples < 0:
        raise ValueError(f"--samples {a.samples}: give 0 (no samples) or more")
    target = Path(a.target)
    if target.is_dir():
        if rest:
            raise ValueError(f"{rest[0]!r}: an evaluation folder takes no key=value overrides")
        page = eval_page(target, a.out, a.samples, a.seed, a.ckpt, a.data_root, a.split)
    else:
        from sgm.sweep.report import collect, sample_runs

        got = _main([a.target, *rest], report_only=True)
        split = a.split or "test"
        runs = sample_runs(got["report"], collect(got["study"]), split)
        page = sweep_page(got["sweep"], got["report"], runs, a.out, a.samples, a.seed, split)
    print(f"sgm-report: HTML page -> {page}", file=sys.stderr)


if __name__ == "__main__":
    main()
