"""Finished trials -> the paper's table (mean +- std over seeds) as Markdown and CSV, plus Optuna plots."""

from __future__ import annotations

import csv
import datetime as dt
import math
import platform
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from sgm.provenance import git_revision
from sgm.study.safety import defuse_links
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
COLUMNS = [("fid_short", "FID short", 1), ("fid_mid", "FID mid", 1), ("fid_long", "FID long", 1),
           ("fid_ave", "FID ave ↓", 1), ("nc_30mm", "NC 30mm", 3), ("nc_45mm", "NC 45mm", 3),
           ("nc_60mm", "NC 60mm", 3), ("nc_ave", "NC ave ↑", 3)]


#: What a viewer of the motions notices, beside the paper's columns: flat metric key
#: (``sgm.evaluate.flat_metrics``), header, digits, display scale. The reference rows carry
#: them too (``gt_`` and ``sgm.evaluate.REFERENCE_PREFIX``), except the spread of K samples.
QUALITY_COLUMNS = [("exact_collision", "exact collision ↓", 3, 1.0), ("below_floor", "below floor ↓", 3, 1.0),
                   ("skating", "skating ↓", 3, 1.0), ("jitter", "jitter (m/s²)", 2, 1.0),
                   ("bone_spread", "bone spread (mm)", 1, 1000.0), ("traj_std_last", "traj std last (m)", 2, 1.0)]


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
    """One record per COMPLETE trial: its params, user attrs and flat metrics."""
    out = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        out.append({"number": t.number, "params": dict(t.params), "metrics": dict(t.user_attrs.get("metrics", {})),
                    "value": t.value, "seconds": t.user_attrs.get("seconds"), "run_dir": t.user_attrs.get("run_dir"),
                    "constraint": t.user_attrs.get("constraint", []),
                    "start": t.datetime_start, "end": t.datetime_complete})
    return out


def group_rows(records: list[dict[str, Any]], group_by: list[str], split: str) -> list[dict[str, Any]]:
    """Aggregate records by ``group_by`` params (mean +- std over everything else, e.g. seeds)."""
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
        for col, _, _ in COLUMNS:
            row[col] = _mean_std([r["metrics"].get(f"{split}/{col}") for r in recs])
        for col, _, _, scale in QUALITY_COLUMNS:
            row[col] = _mean_std([None if (v := r["metrics"].get(f"{split}/{col}")) is None else v * scale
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


def markdown(rows: list[dict[str, Any]], split: str, labels: dict[str, str] | None = None) -> str:
    with_marks = any(_label(r["key"])[1] for r in rows)
    head = ["Method"] + (["M", "D", "P", "C"] if with_marks else []) + [c[1] for c in COLUMNS] + ["runs"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        label, marks = _label(r["key"], labels)
        cells = [label] + ([("x" if f in marks else "") for f in "MDPC"] if with_marks else [])
        cells += [_fmt(*r[c], nd) for c, _, nd in COLUMNS] + [str(r["n"])]
        lines.append("| " + " | ".join(cells) + " |")
    gt_f = _mean_std([r["gt_fid_ave"][0] for r in rows])
    gt_n = _mean_std([r["gt_nc_ave"][0] for r in rows])
    if gt_f[2]:
        cells = ["GT (real test motions)"] + ([""] * 4 if with_marks else []) + ["", "", "", _fmt(gt_f[0], 0, 1, 1),
                                                                                  "", "", "", _fmt(gt_n[0], 0, 1, 3), ""]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def quality_markdown(records: list[dict[str, Any]], rows: list[dict[str, Any]], split: str,
                     labels: dict[str, str] | None = None) -> list[str]:
    """The motion-quality table (mean ± std over seeds) with the GT and scene-agnostic rows
    (their values averaged over every trial's evaluation); [] when no trial has these metrics."""
    from sgm.evaluate import REFERENCE_PREFIX

    if not any(r[c][2] for r in rows for c, *_ in QUALITY_COLUMNS):
        return []
    head = ["Method"] + [h for _, h, _, _ in QUALITY_COLUMNS] + ["runs"]
    lines = [f"## {split}: what a viewer sees (mean ± std over seeds; `sgm-eval`'s quality columns)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_label(r["key"], labels)[0]] + [_fmt(*r[c], nd) for c, _, nd, _ in QUALITY_COLUMNS] + [str(r["n"])]
        lines.append("| " + " | ".join(cells) + " |")
    for ref, prefix in [("gt", "gt_")] + [(k, v) for k, v in REFERENCE_PREFIX.items()]:
        vals = [_mean_std([None if (v := rec["metrics"].get(f"{split}/{prefix}{c}")) is None else v * scale
                           for rec in records]) for c, _, _, scale in QUALITY_COLUMNS]
        if any(v[2] for v in vals):
            lines.append("| " + " | ".join([REFERENCE_ROWS[ref]] + [_fmt(m, 0.0, min(n, 1), nd) for (m, _, n), (_, _, nd, _)
                                                                    in zip(vals, QUALITY_COLUMNS)] + [""]) + " |")
    lines += ["", "Below floor: share of windows with a joint > 2 cm under the floor; skating: share of "
              "supporting-ankle steps sliding faster than 0.25 m/s; jitter: mean |second difference| of the "
              "root-relative joints; bone spread: std over time of each bone's length; traj std last: std of "
              "the K trajectories at the last frame (`sgm/metrics/motion_quality.py`).", ""]
    return lines


#: Reference rows of every evaluation, in table order, with their labels.
REFERENCE_ROWS = {"gt": "GT (real test motions)", "straight_walk": "straight walk (scene-agnostic)",
                  "random_yaw": "random yaw (scene-agnostic)", "standing_still": "standing still (scene-agnostic)"}


def _digits(metric: str) -> int:
    return 1 if metric.startswith("fid") else 3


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
                     level: float = 0.95) -> list[str]:
    """The table with 95 % intervals, the reference rows, the paper's claims and the scene-awareness
    checks (``sgm.sweep.stats``); empty when no trial stored window-bootstrap replicates."""
    units = units_by_group(records, group_by, split)
    if not units:
        return []
    order = [k for k in ABLATION_ROWS if k in units] + sorted(k for k in units if k not in ABLATION_ROWS)
    marks = any(k in ABLATION_ROWS for k in order)
    head = (["Method"] + (["M", "D", "P", "C"] if marks else []) + ["FID short", "FID mid", "FID long",
            "FID ave [95% CI] ↓", "NC ave [95% CI] ↑", "exact collision [95% CI] ↓", "seeds"])
    pct = round(100 * level)
    lines = [f"## {split}: mean over seeds with {pct} % intervals (two-stage bootstrap: seeds, then test-window "
             "folds; `sgm/sweep/stats.py`)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    labels = sweep.report.get("labels") or {}
    for k in order:
        label, mk = ABLATION_ROWS.get(k, (k, ""))
        label = str(labels.get(k, label))
        cells = [label] + ([("x" if f in mk else "") for f in "MDPC"] if marks else [])
        for m in ("fid_short", "fid_mid", "fid_long"):
            cells.append(_ci(row_interval(units[k], m, level)[0], float("nan"), float("nan"), 1))
        for m in ("fid_ave", "nc_ave", "exact_collision"):
            cells.append(_ci(*row_interval(units[k], m, level), _digits(m)))
        cells.append(str(len(units[k])))
        lines.append("| " + " | ".join(cells) + " |")
    # the reference rows depend on the windows only (the seed): one value per seed, averaged
    per_seed: dict[int, Unit] = {}
    for us in units.values():
        for u in us:
            per_seed.setdefault(u.seed, u)
    for name, label in REFERENCE_ROWS.items():
        vals = {m: [u.ref_points.get(name, {}).get(m, float("nan")) for u in per_seed.values()]
                for m in ("fid_ave", "nc_ave", "exact_collision")}
        if all(not np.isfinite(v).any() for v in map(np.asarray, vals.values())):
            continue
        ci = {}
        for m in ("nc_ave", "exact_collision"):  # reference rows carry replicates for these
            ref_units = [u for u in per_seed.values() if m in u.refs.get(name, {})]
            if ref_units:
                pts = [Unit(u.seed, u.windows, u.setup, u.refs[name], {}, {}) for u in ref_units]
                ci[m] = row_interval(pts, m, level)
        cells = [label] + ([""] * 4 if marks else []) + ["", "", ""]
        for m in ("fid_ave", "nc_ave", "exact_collision"):
            v = np.asarray(vals[m], dtype=float)
            mean = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
            cells.append(_ci(*ci[m], _digits(m)) if m in ci else _ci(mean, float("nan"), float("nan"), _digits(m)))
        cells.append(str(len(per_seed)))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    claims = sweep.report.get("claims") or []
    if claims:
        lines += [f"### The paper's claims ({split}): paired differences A − B, same seeds and windows", "",
                  "| claim | metric | paper A vs B | ours A | ours B | A − B [95% CI] | seeds | verdict |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in claims:
            a, b, m = str(c["a"]), str(c["b"]), str(c["metric"])
            nd = _digits(m)
            paper = c.get("paper")
            ptxt = " vs ".join("-" if x is None else f"{x:g}" for x in paper) if paper else "-"
            if a not in units or b not in units:
                lines.append(f"| {c['name']} | {METRICS[m][0]} | {ptxt} | - | - | - | 0 | no data |")
                continue
            d, lo, hi, n = paired_interval(units[a], units[b], m, level)
            va, vb = row_interval(units[a], m, level)[0], row_interval(units[b], m, level)[0]
            v = verdict(lo, hi, claimed_direction(m, paper))
            if n == 1 and v in ("reproduced", "refuted"):
                v += " (one seed: test windows only)"
            lines.append(f"| {c['name']} | {METRICS[m][0]} | {ptxt} | {va:.{nd}f} | {vb:.{nd}f} | "
                         f"{_ci(d, lo, hi, nd)} | {n} | {v} |")
        lines.append("")
    aware = [k for k in (sweep.report.get("scene_aware") or []) if k in units]
    if aware:
        lines += [f"### Scene-aware? ({split}) Each row against the scene-agnostic reference rows of the same windows",
                  "",
                  "| row | metric | row | reference | row − reference [95% CI] | seeds | verdict |",
                  "|---|---|---|---|---|---|---|"]
        for k in aware:
            for m in ("nc_ave", "exact_collision"):
                for ref in SCENE_AGNOSTIC:
                    d, lo, hi, n = paired_interval(units[k], [], m, level, b_reference=ref)
                    if n == 0:
                        continue
                    v = {"reproduced": "better than the reference", "refuted": "worse than the reference",
                         "inconclusive": "inconclusive"}.get(verdict(lo, hi, METRICS[m][1]), "no data")
                    rv = float(np.mean([u.refs[ref][m][0] for u in units[k] if m in u.refs.get(ref, {})]))
                    nd = _digits(m)
                    lines.append(f"| {ABLATION_ROWS.get(k, (k,))[0]} | {METRICS[m][0]} | "
                                 f"{row_interval(units[k], m, level)[0]:.{nd}f} | {REFERENCE_ROWS[ref]}: {rv:.{nd}f} | "
                                 f"{_ci(d, lo, hi, nd)} | {n} | {v} |")
        lines.append("")
    return lines


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(rows[0]["key"]) if rows else []
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys + [x for c, _, _ in COLUMNS for x in (f"{c}_mean", f"{c}_std")] + ["runs"])
        for r in rows:
            w.writerow([r["key"][k] for k in keys] + [x for c, _, _ in COLUMNS for x in r[c][:2]] + [r["n"]])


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


def optuna_plots(study: optuna.Study, out_dir: Path) -> list[Path]:
    """Optimisation history, parameter importances and slices (matplotlib backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import warnings

    from optuna.visualization import matplotlib as ovm

    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    saved = []
    plots = [("history", ovm.plot_optimization_history), ("slices", ovm.plot_slice)]
    if len(done) >= 2 and any(len({str(t.params.get(k)) for t in done}) > 1 for k in done[0].params):
        plots.insert(1, ("importances", ovm.plot_param_importances))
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
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=100)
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
    for split in splits:
        rows = group_rows(records, group_by, split)
        tables[split] = rows
        write_csv(rows, out_dir / f"table_{split}.csv")
        if sweep.is_grid:  # a search space has no groups: its trials table below says more
            over = sorted({k for r in records for k in r["params"]} - set(group_by))
            section = interval_section(records, group_by, split, sweep)
            lines += section
            lines += [f"## {split}: mean ± std over " + (", ".join(over) or "trials")
                      + (" (all columns)" if section else ""), "", markdown(rows, split, sweep.report.get("labels"))]
            lines += quality_markdown(records, rows, split, sweep.report.get("labels"))
    if not sweep.is_grid and records:
        cons = [c["metric"] for c in sweep.constraints]
        extra = [m for m in ("test/nc_ave",) if m != sweep.metric and m not in cons] + cons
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
    plots = optuna_plots(study, out_dir)
    notes = sweep.report.get("notes")
    tail = [Path(notes).read_text().rstrip(), ""] if notes and Path(notes).is_file() else []
    local = ["Optuna plots: " + ", ".join(f"`{p.name}`" for p in plots) + f" in `{out_dir}`.", ""] if plots else []
    text = defuse_links("\n".join(lines + local + tail))  # names from sweep files: no script links
    (out_dir / "table.md").write_text(text)
    target = out or sweep.report.get("out")
    if target:  # the committed copy carries its plots in <out without .md>/
        import shutil

        plot_dir = Path(target).with_suffix("")
        if plots:
            plot_dir.mkdir(parents=True, exist_ok=True)
            for p in plots:
                shutil.copyfile(p, plot_dir / p.name)
        links = ["Optuna plots: " + " ".join(f"![{p.stem}]({plot_dir.name}/{p.name})" for p in plots), ""] if plots else []
        text = defuse_links("\n".join(lines + links + tail))
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(text)
    return {"markdown": text, "tables": tables, "plots": [str(p) for p in plots], "out": str(target or out_dir / "table.md"),
            "records": len(records)}
