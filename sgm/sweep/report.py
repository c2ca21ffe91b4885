"""Finished trials -> the paper's table (mean +- std over seeds) as Markdown and CSV, plus Optuna plots."""

from __future__ import annotations

import csv
import json
import datetime as dt
import math
import platform
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from sgm.config import compose
from sgm.eval.columns import BASELINE_ROWS, COLUMNS, CONTROL_ROWS, QUALITY, Column, columns, paper_columns, radii_of_metrics
from sgm.provenance import git_revision
from sgm.safety import defuse_links
from sgm.sweep.curves import CURVE_METRICS, LAST, claim_verdict, plot_curves, row_curves, sign_held
from sgm.sweep.spec import Sweep, SweepError, load_sweep
from sgm.sweep.stats import METRICS, SCENE_AGNOSTIC, Unit, claimed_direction, load_unit, paired_interval, \
    row_interval, verdict

# The tables' rows (Table 2's baselines first, then Table 1's): the ablation option, its label and
# its M/D/P/C marks. A sweep's ``report.labels`` (ablation option -> label) renames rows.
ABLATION_ROWS = {
    "two_stage": ("Two-Stage GAN", ""), "hp_gan": ("HP-GAN", ""),
    "csgn": ("CSGN", ""), "csgn_split": ("CSGN, split critics", ""), "m": ("M", "M"), "md": ("M+D", "MD"), "mdp": ("M+D+P", "MDP"),
    "mdc": ("M+D+C", "MDC"), "mdpc": ("M+D+P+C (full)", "MDPC"), "deterministic": ("Deterministic", ""),
}
def _mean_std(values: list[float]) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)


def _fmt(m: float, s: float, n: int, nd: int) -> str:
    if n == 0 or not math.isfinite(m):
        return "-"
    return f"{m:.{nd}f} ± {s:.{nd}f}" if n > 1 else f"{m:.{nd}f}"


def collect(study: optuna.Study) -> list[dict[str, Any]]:
    """One record per COMPLETE trial: its params, user attrs and flat metrics. The ``ablation``
    param is the row the trial trained (its ``ablation.name``, which follows the flags), so a base
    override that toggled a flag (``ablation.context=true`` on ``md``) reports as that row."""
    out = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        params = dict(t.params)
        if "ablation" in params and t.user_attrs.get("ablation"):
            params["ablation"] = t.user_attrs["ablation"]
        out.append({"number": t.number, "params": params, "metrics": dict(t.user_attrs.get("metrics", {})),
                    "value": t.value, "seconds": t.user_attrs.get("seconds"), "run_dir": t.user_attrs.get("run_dir"),
                    "constraint": t.user_attrs.get("constraint", []), "batches": t.user_attrs.get("batches"),
                    "stopped_early": t.user_attrs.get("stopped_early"),
                    "start": t.datetime_start, "end": t.datetime_complete})
    return out


def group_rows(records: list[dict[str, Any]], group_by: list[str], split: str,
               cols: list[Column] | None = None) -> list[dict[str, Any]]:
    """Aggregate records by ``group_by`` params (mean +- std over everything else, e.g. seeds) in
    the paper's columns ``cols`` (default: with the radii the records hold), the quality columns
    and the GT's FID / NC."""
    if cols is None:
        cols = paper_columns(radii_of_metrics(k for r in records for k in r["metrics"]))
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        key = tuple(str(r["params"].get(k)) for k in group_by)
        groups.setdefault(key, []).append(r)
    order = list(ABLATION_ROWS)
    def sort_key(item):
        key = item[0]
        if group_by and group_by[0] == "ablation" and key[0] in order:
            return (order.index(key[0]), key[1:])
        return (len(order), key)
    rows = []
    for key, recs in sorted(groups.items(), key=sort_key):
        row: dict[str, Any] = {"key": dict(zip(group_by, key)), "n": len(recs),
                               "trials": [r["number"] for r in recs]}
        for c in cols:
            row[c.key] = _mean_std([r["metrics"].get(f"{split}/{c.key}") for r in recs])
        for c in columns(QUALITY):
            row[c.key] = _mean_std([None if (v := r["metrics"].get(f"{split}/{c.key}")) is None else v * c.scale
                                    for r in recs])
        row["gt_fid_ave"] = _mean_std([r["metrics"].get(f"{split}/gt_fid_ave") for r in recs])
        row["gt_nc_ave"] = _mean_std([r["metrics"].get(f"{split}/gt_nc_ave") for r in recs])
        rows.append(row)
    return rows


def _label(key: dict[str, str], labels: dict[str, str] | None = None) -> tuple[str, str]:
    if "ablation" in key and key["ablation"] in ABLATION_ROWS:
        label, marks = ABLATION_ROWS[key["ablation"]]
        label = str((labels or {}).get(key["ablation"], label))
        rest = [f"{k}={v}" for k, v in key.items() if k != "ablation"]
        return (label + (f" ({', '.join(rest)})" if rest else ""), marks)
    return (", ".join(f"{k}={v}" for k, v in key.items()) or "all", "")


def markdown(rows: list[dict[str, Any]], cols: list[Column] | None = None, labels: dict[str, str] | None = None) -> str:
    """The paper's table of the grouped rows (mean ± std) with the GT's FID and NC below; ``cols``
    default: the paper's columns with the radii the rows hold."""
    if cols is None:
        cols = paper_columns(radii_of_metrics(f"s/{k}" for r in rows for k in r))
    with_marks = any(_label(r["key"])[1] for r in rows)
    head = ["Method"] + (["M", "D", "P", "C"] if with_marks else []) + [c.header(arrows=True) for c in cols] + ["runs"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        label, marks = _label(r["key"], labels)
        cells = [label] + ([("x" if f in marks else "") for f in "MDPC"] if with_marks else [])
        cells += [_fmt(*r[c.key], c.digits) for c in cols] + [str(r["n"])]
        lines.append("| " + " | ".join(cells) + " |")
    gt_f = _mean_std([r["gt_fid_ave"][0] for r in rows])
    gt_n = _mean_std([r["gt_nc_ave"][0] for r in rows])
    if gt_f[2]:
        gt = {"fid_ave": gt_f[0], "nc_ave": gt_n[0]}
        cells = [BASELINE_ROWS["gt"][1]] + ([""] * 4 if with_marks else [])
        cells += [_fmt(gt[c.key], 0, 1, c.digits) if c.key in gt else "" for c in cols] + [""]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def quality_markdown(records: list[dict[str, Any]], rows: list[dict[str, Any]], split: str,
                     labels: dict[str, str] | None = None, quality: dict[str, float] | None = None) -> list[str]:
    """The motion-quality table (mean ± std over seeds) with the GT and scene-agnostic rows
    (their values averaged over every trial's evaluation); [] when no trial has these metrics.
    ``quality``: eval.yaml's thresholds, named in the note below the table."""
    cols = columns(QUALITY)
    if not any(r[c.key][2] for r in rows for c in cols):
        return []
    head = ["Method"] + [c.header(arrows=True) for c in cols] + ["runs"]
    lines = [f"## {split}: what a viewer sees (mean ± std over seeds; `sgm-eval`'s quality columns)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_label(r["key"], labels)[0]] + [_fmt(*r[c.key], c.digits) for c in cols] + [str(r["n"])]
        lines.append("| " + " | ".join(cells) + " |")
    for prefix, label in BASELINE_ROWS.values():
        vals = [_mean_std([None if (v := rec["metrics"].get(f"{split}/{prefix}{c.key}")) is None else v * c.scale
                           for rec in records]) for c in cols]
        if any(v[2] for v in vals):
            lines.append("| " + " | ".join([label] + [_fmt(m, 0.0, min(n, 1), c.digits) for (m, _, n), c
                                                      in zip(vals, cols)] + [""]) + " |")
    q = quality if quality is not None else {k: float(v) for k, v in compose("eval").quality.items()}
    lines += ["", f"Below floor: share of windows with a joint > {100 * q['below_floor_tol_m']:g} cm under "
              f"the floor; skating: share of supporting-ankle steps sliding faster than "
              f"{q['skating_speed_m_s']:g} m/s; jitter: mean |second difference| of the "
              "root-relative joints; bone spread: std over time of each bone's length; traj std last: std of "
              "the K trajectories at the last frame (`sgm/metrics/motion_quality.py`).", ""]
    return lines


def length_section(records: list[dict[str, Any]], group_by: list[str], labels: dict[str, str] | None = None) -> list[str]:
    """How long each row trained: batches over its trials, and how many a stopping rule ended
    (``callbacks=early_stopping``, e.g. ``protocol=cpu_long``) rather than the batch cap; empty
    when the trials recorded no batch counts."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        if r.get("batches") is not None:
            groups.setdefault(tuple(str(r["params"].get(k)) for k in group_by), []).append(r)
    if not groups:
        return []
    lines = ["## Training length (generator batches per trial; a stopping rule or the batch cap ended each)", "",
             "| row | trials | batches: mean (min..max) | stopped by the rule | its monitor's best (mean) |",
             "|---|---|---|---|---|"]
    order = list(ABLATION_ROWS)
    for key in sorted(groups, key=lambda k: (order.index(k[0]) if k and k[0] in order else len(order), k)):
        recs = groups[key]
        b = [int(r["batches"]) for r in recs]
        early = [r["stopped_early"] for r in recs if r.get("stopped_early")]
        best = [float(e["best"]) for e in early if e.get("best") is not None]
        label = _label(dict(zip(group_by, key)), labels)[0]
        rule = f"{len(early)} of {len(recs)}" + (f" ({early[0]['monitor']})" if early else "")
        lines.append(f"| {label} | {len(recs)} | {np.mean(b):.0f} ({min(b)}..{max(b)}) | {rule} | "
                     + (f"{np.mean(best):.2f}" if best else "-") + " |")
    return lines + [""]


def _digits(metric: str) -> int:
    return COLUMNS[metric].digits


def _ci(m: float, lo: float, hi: float, nd: int) -> str:
    if not math.isfinite(m):
        return "-"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{m:.{nd}f}"
    return f"{m:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def units_by_group(records: list[dict[str, Any]], group_by: list[str], split: str) -> dict[str, list[Unit]]:
    """``{row key (the first group_by value): [Unit per trial with bootstrap data]}``."""
    out: dict[str, list[Unit]] = {}
    for r in records:
        key = ",".join(str(r["params"].get(k)) for k in group_by)
        u = load_unit(r["run_dir"], split, int(r["params"].get("seed", 0))) if r.get("run_dir") else None
        if u is not None:
            out.setdefault(key, []).append(u)
    return out


def interval_section(records: list[dict[str, Any]], group_by: list[str], split: str, sweep: Sweep,
                     level: float = 0.95, curves: dict | None = None) -> list[str]:
    """The table with 95 % intervals, the reference rows, the paper's claims and the scene-awareness
    checks (``sgm.sweep.stats``); empty when no trial stored window-bootstrap replicates.
    ``curves`` (``sgm.sweep.curves.row_curves``): the rows' validation curves, which say whether
    each claim's sign held over the last checkpoints."""
    units = units_by_group(records, group_by, split)
    if not units:
        return []
    order = [k for k in ABLATION_ROWS if k in units] + sorted(k for k in units if k not in ABLATION_ROWS)
    marks = any(k in ABLATION_ROWS for k in order)
    point_only, with_ci = ("fid_short", "fid_mid", "fid_long"), ("fid_ave", "nc_ave", "exact_collision")
    head = (["Method"] + (["M", "D", "P", "C"] if marks else []) + [COLUMNS[m].header() for m in point_only]
            + [COLUMNS[m].header(arrows=True, suffix=" [95% CI]") for m in with_ci] + ["seeds"])
    pct = round(100 * level)
    lines = [f"## {split}: mean over seeds with {pct} % intervals (two-stage bootstrap: seeds, then test-window "
             "folds; `sgm/sweep/stats.py`)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    labels = sweep.report.get("labels") or {}
    for k in order:
        label, mk = ABLATION_ROWS.get(k, (k, ""))
        label = str(labels.get(k, label))
        cells = [label] + ([("x" if f in mk else "") for f in "MDPC"] if marks else [])
        for m in point_only:
            cells.append(_ci(row_interval(units[k], m, level)[0], float("nan"), float("nan"), _digits(m)))
        for m in with_ci:
            cells.append(_ci(*row_interval(units[k], m, level), _digits(m)))
        cells.append(str(len(units[k])))
        lines.append("| " + " | ".join(cells) + " |")
    # the reference rows depend on the windows only (the seed): one value per seed, averaged
    per_seed: dict[int, Unit] = {}
    for us in units.values():
        for u in us:
            per_seed.setdefault(u.seed, u)
    for name, (_, label) in BASELINE_ROWS.items():
        vals = {m: [u.ref_points.get(name, {}).get(m, float("nan")) for u in per_seed.values()] for m in with_ci}
        if all(not np.isfinite(v).any() for v in map(np.asarray, vals.values())):
            continue
        ci = {}
        for m in ("nc_ave", "exact_collision"):  # reference rows carry replicates for these
            ref_units = [u for u in per_seed.values() if m in u.refs.get(name, {})]
            if ref_units:
                pts = [Unit(u.seed, u.windows, u.setup, u.refs[name], {}, {}) for u in ref_units]
                ci[m] = row_interval(pts, m, level)
        cells = [label] + ([""] * 4 if marks else []) + ["", "", ""]
        for m in with_ci:
            v = np.asarray(vals[m], dtype=float)
            mean = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
            cells.append(_ci(*ci[m], _digits(m)) if m in ci else _ci(mean, float("nan"), float("nan"), _digits(m)))
        cells.append(str(len(per_seed)))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    claims = sweep.report.get("claims") or []
    if claims:
        lines += [f"### The paper's claims ({split}): paired differences A − B, same seeds and windows", "",
                  f"Sign held: whether the validation difference had the sign of A − B at each of the last {LAST} "
                  "validations (`sgm/sweep/curves.py`); a decided verdict whose sign did not hold is "
                  "budget-limited.", "",
                  "| claim | metric | paper A vs B | ours A | ours B | A − B [95% CI] | seeds | sign held | verdict |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for c in claims:
            a, b, m = str(c["a"]), str(c["b"]), str(c["metric"])
            nd = _digits(m)
            paper = c.get("paper")
            ptxt = " vs ".join("-" if x is None else f"{x:g}" for x in paper) if paper else "-"
            if a not in units or b not in units:
                lines.append(f"| {c['name']} | {METRICS[m][0]} | {ptxt} | - | - | - | 0 | - | no data |")
                continue
            d, lo, hi, n = paired_interval(units[a], units[b], m, level)
            va, vb = row_interval(units[a], m, level)[0], row_interval(units[b], m, level)[0]
            v = verdict(lo, hi, claimed_direction(m, paper))
            held = sign_held(curves or {}, a, b, m, d)
            v = claim_verdict(v, held)
            if n == 1 and v in ("reproduced", "refuted"):
                v += " (one seed: test windows only)"
            lines.append(f"| {c['name']} | {METRICS[m][0]} | {ptxt} | {va:.{nd}f} | {vb:.{nd}f} | "
                         f"{_ci(d, lo, hi, nd)} | {n} | {'-' if held is None else 'yes' if held else 'no'} | {v} |")
        lines.append("")
    aware = [k for k in (sweep.report.get("scene_aware") or []) if k in units]
    if aware:
        lines += [f"### Scene-aware? ({split}) Each row against the scene-agnostic reference rows of the same windows "
                  "and against its own controls (its samples turned by a random yaw; drawn from another view's image)",
                  "",
                  "| row | metric | row | reference | row − reference [95% CI] | seeds | verdict |",
                  "|---|---|---|---|---|---|---|"]
        for k in aware:
            for m in ("nc_ave", "exact_collision", "box_collision"):
                for ref in SCENE_AGNOSTIC:
                    d, lo, hi, n = paired_interval(units[k], [], m, level, b_reference=ref)
                    if n == 0:
                        continue
                    v = {"reproduced": "better than the reference", "refuted": "worse than the reference",
                         "inconclusive": "inconclusive"}.get(verdict(lo, hi, METRICS[m][1]), "no data")
                    rv = float(np.mean([u.refs[ref][m][0] for u in units[k] if m in u.refs.get(ref, {})]))
                    nd = _digits(m)
                    lines.append(f"| {ABLATION_ROWS.get(k, (k,))[0]} | {METRICS[m][0]} | "
                                 f"{row_interval(units[k], m, level)[0]:.{nd}f} | {_reference_label(ref)}: {rv:.{nd}f} | "
                                 f"{_ci(d, lo, hi, nd)} | {n} | {v} |")
        lines.append("")
    return lines


def _reference_label(ref: str) -> str:
    if ref in BASELINE_ROWS:
        return BASELINE_ROWS[ref][1]
    return f"its own samples, {CONTROL_ROWS[ref][1]} (control)"


def write_csv(rows: list[dict[str, Any]], cols: list[Column], path: Path) -> None:
    from sgm.atomic import atomic_file

    keys = list(rows[0]["key"]) if rows else []
    with atomic_file(path, "w") as f:
        w = csv.writer(f)
        w.writerow(keys + [x for c in cols for x in (f"{c.key}_mean", f"{c.key}_std")] + ["runs"])
        for r in rows:
            w.writerow([r["key"][k] for k in keys] + [x for c in cols for x in r[c.key][:2]] + [r["n"]])


def eval_settings(sweep: Sweep):
    """eval.yaml with the sweep's evaluation overrides: the radii and thresholds its trials used."""
    from sgm.training.checks import compose_checked

    return compose_checked("eval", [f"{k}={json.dumps(v) if isinstance(v, list) else v}" for k, v in sweep.eval.items()])


def included_records(sweep: Sweep) -> tuple[list[dict[str, Any]], list[str]]:
    """Rows a sweep shares with another one (``report.include: [{sweep: <file>, rows: [...]}]``):
    the other study's finished trials of those rows, when both sweeps train and evaluate with the
    same overrides (same base, protocol and evaluation settings); else a one-line error. Returns
    the records and a line per source for the report's header."""
    from sgm.sweep.driver import make_storage

    records, notes = [], []
    for inc in sweep.report.get("include") or []:
        if not isinstance(inc, dict) or "sweep" not in inc or not inc.get("rows"):
            raise SweepError(f"report.include: each entry needs a sweep file and rows, got {inc!r}")
        other = load_sweep(inc["sweep"], [f"protocol={sweep.protocol}"] if sweep.protocol else [])
        if other.train != sweep.train or other.eval != sweep.eval:
            raise SweepError(f"report.include: {inc['sweep']} trains or evaluates differently from {sweep.path} "
                             f"(train {other.train} vs {sweep.train}); its rows cannot share a table")
        try:
            study = optuna.load_study(study_name=other.name, storage=make_storage(other.storage))
        except KeyError:
            raise SweepError(f"report.include: no study {other.name!r} in {other.storage} (run {inc['sweep']} "
                             f"first)") from None
        rows = {str(r) for r in inc["rows"]}
        seeds = {str(v) for v in (sweep.grid or {}).get("seed", [])}
        got = [r for r in collect(study) if str(r["params"].get("ablation")) in rows
               and (not seeds or str(r["params"].get("seed")) in seeds)]
        records += got
        notes.append(f"rows {', '.join(sorted(rows))} from the study of `{inc['sweep']}` ({len(got)} trials, "
                     f"same protocol and evaluation)")
    return records, notes


def importance_evaluator() -> tuple[str, optuna.importance.BaseImportanceEvaluator]:
    """fANOVA (a random forest over the completed trials; needs scikit-learn, the ``tune`` extra)
    when it can run, else PED-ANOVA (no dependency: which values the best 10 % of trials share)."""
    try:
        import sklearn  # noqa: F401
    except ImportError:
        return "PED-ANOVA (scikit-learn not installed: `pip install -e '.[tune]'` for fANOVA)", \
            optuna.importance.PedAnovaImportanceEvaluator()
    return "fANOVA", optuna.importance.FanovaImportanceEvaluator(seed=0)


def _varied(done: list[optuna.trial.FrozenTrial]) -> bool:
    return len(done) >= 2 and any(len({str(t.params.get(k)) for t in done}) > 1 for k in done[0].params)


def importance_section(study: optuna.Study) -> list[str]:
    """The parameter importances of the completed trials' objective as a Markdown table (empty when
    fewer than two trials completed or no parameter varied)."""
    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not _varied(done):
        return []
    name, evaluator = importance_evaluator()
    try:
        imp = optuna.importance.get_param_importances(study, evaluator=evaluator)
    except (ValueError, RuntimeError, ZeroDivisionError) as e:  # e.g. too few trials for PED-ANOVA's quantile
        return ["## Parameter importances", "", f"Not computed ({name}): {e}", ""]
    lines = [f"## Parameter importances ({name}, {len(done)} completed trials; pruned ones are not in it)", "",
             "| parameter | importance |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in imp.items()]
    return lines + [""]


def optuna_plots(study: optuna.Study, out_dir: Path) -> list[Path]:
    """Optimisation history, parameter importances (the evaluator of ``importance_evaluator``) and
    slices (matplotlib backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import warnings

    from optuna.visualization import matplotlib as ovm

    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    saved = []
    plots = [("history", ovm.plot_optimization_history), ("slices", ovm.plot_slice)]
    if _varied(done):
        evaluator = importance_evaluator()[1]
        plots.insert(1, ("importances", lambda s: ovm.plot_param_importances(s, evaluator=evaluator)))
    for name, fn in plots:
        if not done:
            break
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # optuna marks its matplotlib backend experimental
            try:
                ax = fn(study)
            except (ValueError, RuntimeError, ZeroDivisionError):  # e.g. importances of a 1-valued param
                plt.close("all")
                continue
            fig = (ax.flat[0] if isinstance(ax, np.ndarray) else ax).figure
            width = 4.5 * len(done[0].params) + 1.5 if name == "slices" else 6.0
            fig.set_size_inches(max(width, fig.get_size_inches()[0]), max(4.0, fig.get_size_inches()[1]))
            fig.tight_layout()
        from sgm.atomic import save_figure

        path = save_figure(fig, out_dir / f"{name}.png", dpi=100)
        plt.close(fig)
        saved.append(path)
    return saved


def _machine() -> str:
    import os

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()} ({cpu}, {os.cpu_count()} cores, {platform.system()})"


def _best(study: optuna.Study, sweep: Sweep) -> str:
    try:
        t = study.best_trial  # with constraints: the best feasible trial
    except ValueError:
        return "; no trial met the constraints"
    params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in t.params.items())
    return f"; best{' feasible' if sweep.constraints else ''} trial {t.number}: {t.value:.4g} ({params})"


def build_report(sweep: Sweep, study: optuna.Study, out: str | Path | None = None,
                 command: str | None = None) -> dict[str, Any]:
    """Write <sweep dir>/report/{table.md, table.csv, *.png} (and ``report.out`` when set)."""
    out_dir = sweep.dir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    records = collect(study)
    shared, shared_notes = included_records(sweep)
    records += shared
    all_trials = study.get_trials(deepcopy=False)
    states: dict[str, int] = {}
    for t in all_trials:
        states[t.state.name] = states.get(t.state.name, 0) + 1
    group_by = list(sweep.report.get("group_by") or ([k for k in (sweep.grid or {}) if k != "seed"]))
    splits = sorted({k.split("/")[0] for r in records for k in r["metrics"]}) or ["test"]
    starts = [t.datetime_start for t in all_trials if t.datetime_start]
    ends = [t.datetime_complete for t in all_trials if t.datetime_complete]
    wall = (max(ends) - min(starts)).total_seconds() if starts and ends else 0.0
    trial_s = sum(r["seconds"] or 0 for r in records)
    revisions = sorted({t.user_attrs["revision"] for t in all_trials if "revision" in t.user_attrs})
    lines = [f"# Sweep `{sweep.name}`" + (f": {sweep.raw.get('description')}" if sweep.raw.get("description") else ""),
             "",
             f"- command: `{command or f'sgm-sweep {sweep.path}'}`",
             f"- protocol: {sweep.protocol or '-'}; train overrides: `{' '.join(sweep.train)}`",
             f"- evaluation: {', '.join(f'{k}={v}' for k, v in sweep.eval.items()) or 'eval.yaml defaults'}",
             f"- revision of the trials: {', '.join(revisions) or 'not recorded'} (report written at "
             f"{git_revision()}); machine: {_machine()}",
             f"- report written {dt.datetime.now().strftime('%Y-%m-%d %H:%M')}; trials: "
             + ", ".join(f"{v} {k.lower()}" for k, v in sorted(states.items())),
             f"- wall time (first trial start to last trial end): {wall / 60:.1f} min; "
             f"sum of completed trials' time: {trial_s / 60:.1f} min",
             *[f"- {n}" for n in shared_notes],
             f"- objective: {sweep.direction} `{sweep.metric}`"
             + (_best(study, sweep) if records and not sweep.is_grid else ""),
             ""]
    failed = [t for t in all_trials if t.state == optuna.trial.TrialState.FAIL]
    if failed:
        lines.append("Failed trials: " + "; ".join(f"{t.number} ({t.user_attrs.get('fail_reason', '?')})"
                                                  for t in failed) + "\n")
    tables = {}
    ecfg = eval_settings(sweep)
    cols = paper_columns(ecfg.collision.radii_mm)
    quality = {k: float(v) for k, v in ecfg.quality.items()}
    curves: dict = {}
    curve_png = None
    if sweep.is_grid:
        claim_metrics = [str(c["metric"]) for c in sweep.report.get("claims") or []]
        curves = row_curves(records, group_by, list(dict.fromkeys([*CURVE_METRICS, *claim_metrics])))
        names = {k: v[0] for k, v in ABLATION_ROWS.items()} | dict(sweep.report.get("labels") or {})
        curve_png = plot_curves(curves, out_dir / "curves.png", names,
                                f"{sweep.name}: quick validation, mean over seeds (band: min..max)")
        lines += length_section(records, group_by, sweep.report.get("labels"))
    for split in splits:
        rows = group_rows(records, group_by, split, cols)
        tables[split] = rows
        write_csv(rows, cols, out_dir / f"table_{split}.csv")
        if sweep.is_grid:  # a search space has no groups: its trials table below says more
            over = sorted({k for r in records for k in r["params"]} - set(group_by))
            section = interval_section(records, group_by, split, sweep, curves=curves)
            lines += section
            lines += [f"## {split}: mean ± std over " + (", ".join(over) or "trials")
                      + (" (all columns)" if section else ""), "", markdown(rows, cols, sweep.report.get("labels"))]
            lines += quality_markdown(records, rows, split, sweep.report.get("labels"), quality)
    if not sweep.is_grid and records:
        cons = [c["metric"] for c in sweep.constraints]
        split = sweep.metric.split("/")[0]  # the objective's split: a val objective shows val columns
        extra = [m for m in (f"{split}/nc_ave", f"{split}/exact_collision")
                 if m != sweep.metric and m not in cons and any(m in r["metrics"] for r in records)] + cons
        keys = list(records[0]["params"])
        lines += ["## Trials" + (" (feasible: every constraint met; Optuna's best trial is the best "
                                 "feasible one)" if cons else ""), "",
                  "| trial | " + " | ".join(keys + [sweep.metric] + extra) + (" | feasible |" if cons else " |"),
                  "|" + "---|" * (len(keys) + 2 + len(extra) + bool(cons))]
        for r in sorted(records, key=lambda r: r["value"], reverse=sweep.direction == "maximize"):
            cells = [str(r["number"])] + [f"{r['params'][k]:.4g}" if isinstance(r["params"][k], float)
                                          else str(r["params"][k]) for k in keys]
            cells += [f"{r['value']:.4g}"] + [f"{r['metrics'].get(m, float('nan')):.3f}" for m in extra]
            if cons:
                cells.append("yes" if all(v <= 0 for v in r["constraint"]) else "no")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines += importance_section(study)
    plots = optuna_plots(study, out_dir) + ([curve_png] if curve_png else [])
    notes = sweep.report.get("notes")
    tail = [Path(notes).read_text().rstrip(), ""] if notes and Path(notes).is_file() else []
    local = ["Plots (Optuna's and the learning curves): " + ", ".join(f"`{p.name}`" for p in plots) + f" in `{out_dir}`.", ""] if plots else []
    text = defuse_links("\n".join(lines + local + tail))  # names from sweep files: no script links
    from sgm.atomic import write_bytes, write_text

    write_text(out_dir / "table.md", text)
    target = out or sweep.report.get("out")
    if target:  # the committed copy carries its plots in <out without .md>/
        plot_dir = Path(target).with_suffix("")
        if plots:
            plot_dir.mkdir(parents=True, exist_ok=True)
            for p in plots:
                write_bytes(plot_dir / p.name, Path(p).read_bytes())
        links = ["Plots: " + " ".join(f"![{p.stem}]({plot_dir.name}/{p.name})" for p in plots), ""] if plots else []
        text = defuse_links("\n".join(lines + links + tail))
        write_text(target, text)
    return {"markdown": text, "tables": tables, "plots": [str(p) for p in plots], "out": str(target or out_dir / "table.md"),
            "records": len(records)}


def sample_runs(report: dict[str, Any], records: list[dict[str, Any]],
                split: str) -> tuple[list[str], list[str], str | None]:
    """One evaluated trial per row of the report's ``split`` table, for the HTML page's samples:
    (checkpoints, labels "<row> (trial N)", the data root they were evaluated on)."""
    by_number = {r["number"]: r for r in records}
    ckpts, names, root = [], [], None
    for row in (report.get("tables") or {}).get(split, []):
        for number in row["trials"]:
            run = by_number.get(number, {}).get("run_dir")
            res = Path(run) / "eval" / "results.json" if run else None
            if res is not None and res.is_file():
                r = json.loads(res.read_text())
                if Path(r["ckpt"]).is_file():
                    ckpts.append(r["ckpt"])
                    names.append(f"{_label(row['key'])[0]} (trial {number})")
                    root = root or r["data_root"]
                    break
    return ckpts, names, root
