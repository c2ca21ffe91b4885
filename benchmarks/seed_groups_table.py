"""Two configurations over several seeds each, side by side on one split (e.g. tuned vs defaults).

    python benchmarks/seed_groups_table.py tuned=runs/a-s0,runs/a-s1,runs/a-s2 \
        defaults=runs/b-s0,runs/b-s1,runs/b-s2 --base defaults [--split test] [--seeds 0,1,2]

Each comma-separated entry is a run directory holding ``eval/results.json`` (what ``sgm-eval
out=<dir>/eval`` writes); its seed is the position in ``--seeds`` (default 0, 1, 2, ...). Per
group: the mean over seeds of each metric with replicates and its two-stage interval (seeds with
replacement, then one sequence-bootstrap replicate of each: ``sgm.sweep.stats``, the same
statistics as the sweep tables), and every seed's point value, so the seed spread is in view.
With ``--base`` each other group minus the base, paired by seed: two evaluations of one seed pair
up only when they drew the same bootstrap (same windows, replicates, folds and seed), which
``Unit.paired_with`` checks; an unpaired seed is left out and the table says how many paired.
"""

from __future__ import annotations

import argparse

from scene_probes_table import markdown  # benchmarks/ is on sys.path when a script here runs

from sgm.eval.columns import COLUMNS
from sgm.sweep.stats import Unit, load_unit, paired_interval, row_interval

METRICS = ("fid_ave", "nc_ave", "exact_collision", "box_collision")


def load_group(name: str, dirs: list[str], seeds: list[int], split: str) -> list[Unit]:
    if len(dirs) > len(seeds):
        raise SystemExit(f"{name}: {len(dirs)} run directories but only {len(seeds)} seeds in --seeds")
    units = []
    for d, s in zip(dirs, seeds):
        u = load_unit(d, split, s)
        if u is None:
            raise SystemExit(f"{d}/eval/results.json: missing, or no bootstrap for split {split!r}")
        units.append(u)
    return units


def group_rows(groups: dict[str, list[Unit]]) -> list[dict[str, str]]:
    rows = []
    for name, units in groups.items():
        row = {"row": name, "seeds": str(len(units))}
        for m in METRICS:
            points = ", ".join(f"{u.metrics[m][0]:.3g}" for u in units if m in u.metrics)
            mean, lo, hi = row_interval(units, m)
            row[f"{COLUMNS[m].name} [95 %] (per seed)"] = f"{mean:.3f} [{lo:.3f}, {hi:.3f}] ({points})" if points else "-"
        rows.append(row)
    return rows


def paired_rows(groups: dict[str, list[Unit]], base: str) -> list[dict[str, str]]:
    if base not in groups:
        raise SystemExit(f"--base {base}: not one of the groups ({', '.join(groups)})")
    rows = []
    for name, units in groups.items():
        if name == base:
            continue
        row, paired = {"row": f"{name} - {base}"}, 0
        for m in METRICS:
            mean, lo, hi, n = paired_interval(units, groups[base], m)
            row[f"{COLUMNS[m].name} [95 %]"] = "-" if n == 0 else f"{mean:+.3f} [{lo:+.3f}, {hi:+.3f}]"
            paired = max(paired, n)
        row["paired seeds"] = str(paired)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("groups", nargs="+", help="NAME=run_dir[,run_dir...] (one run directory per seed)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds of the run directories (default 0,1,2,...)")
    ap.add_argument("--base", help="a group's NAME: every other group minus it, paired by seed")
    a = ap.parse_args(argv)
    groups: dict[str, list[Unit]] = {}
    for item in a.groups:
        name, sep, dirs = item.partition("=")
        if not sep or not dirs:
            raise SystemExit(f"{item!r}: expected NAME=run_dir[,run_dir...]")
        paths = dirs.split(",")
        seeds = [int(s) for s in a.seeds.split(",")] if a.seeds else list(range(len(paths)))
        groups[name] = load_group(name, paths, seeds, a.split)
    out = [markdown(group_rows(groups)),
           f"\nsplit {a.split}; mean over seeds, 95 % two-stage bootstrap (seeds, then sequence replicates)"]
    if min(len(u) for u in groups.values()) < 2:
        out.append("a group with one seed: its interval covers the test windows only, not how seeds spread")
    if a.base:
        out += ["", markdown(paired_rows(groups, a.base)),
                f"\ngroup - {a.base}, paired by seed over the replicates both evaluations drew"]
    text = "\n".join(out)
    print(text)
    return text


if __name__ == "__main__":
    main()
