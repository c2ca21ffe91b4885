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
from sgm.sweep.spec import Sweep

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


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(rows[0]["key"]) if rows else []
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys + [x for c, _, _ in COLUMNS for x in (f"{c}_mean", f"{c}_std")] + ["runs"])
        for r in rows:
            w.writerow([r["key"][k] for k in keys] + [x for c, _, _ in COLUMNS for x in r[c][:2]] + [r["n"]])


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
            lines += [f"## {split}: mean ± std over " + (", ".join(over) or "trials"), "", markdown(rows, split, sweep.report.get("labels"))]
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
    text = "\n".join(lines + local + tail)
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
        text = "\n".join(lines + links + tail)
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(text)
    return {"markdown": text, "tables": tables, "plots": [str(p) for p in plots], "out": str(target or out_dir / "table.md"),
            "records": len(records)}
