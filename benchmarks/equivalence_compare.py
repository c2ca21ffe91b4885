"""benchmarks/equivalence_compare.py A B: two outputs of benchmarks/equivalence.sh, compared: every number
of every JSON (times, paths and revisions left out), the per-step losses, the state_dict keys and values of
every checkpoint, and every Markdown file byte for byte. Prints one line per artifact and the count of
differences (exit 1 when there is any)."""

from __future__ import annotations

import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

import torch

from sgm.safe_load import load as safe_load

#: Markdown lines that differ between two runs of the same code (the sweep report's provenance)
VOLATILE = ("- command:", "- revision of the trials", "- report written", "- wall time", "Optuna plots:")
#: keys whose values differ between two runs of the same code (wall times, paths, revisions)
SKIP = re.compile(r"(seconds|time|wall|_s$|path|out|dir|ckpt|revision|created|host|pid|date|checkpoint)", re.I)


def walk(a: Any, b: Any, where: str, diffs: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if SKIP.search(str(k)):
                continue
            if k not in a or k not in b:
                diffs.append(f"key only in {'A' if k in a else 'B'}: {where}/{k}")
            else:
                walk(a[k], b[k], f"{where}/{k}", diffs)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"length differs {where}: {len(a)} vs {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, f"{where}[{i}]", diffs)
    elif a != b and not (isinstance(a, float) and isinstance(b, float) and a != a and b != b):  # NaN == NaN
        diffs.append(f"differs {where}: {a!r} vs {b!r}")


def _stable(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if not line.startswith(VOLATILE)]


def compare(A: Path, B: Path) -> list[str]:
    diffs: list[str] = []
    for f in sorted(A.rglob("*")):
        rel = f.relative_to(A)
        g = B / rel
        if not f.is_file() or "wandb" in rel.parts or f.suffix not in (".json", ".csv", ".ckpt", ".md"):
            continue
        if not g.is_file():
            diffs.append(f"missing in B: {rel}")
        elif f.suffix == ".json":
            before = len(diffs)
            walk(json.loads(f.read_text()), json.loads(g.read_text()), str(rel), diffs)
            print(f"{'identical' if len(diffs) == before else 'DIFFERS'}: {rel}")
        elif f.name == "metrics.csv":
            same = list(csv.DictReader(open(f))) == list(csv.DictReader(open(g)))
            print(f"losses {'identical' if same else 'DIFFER'}: {rel}")
            if not same:
                diffs.append(f"losses differ: {rel}")
        elif f.suffix == ".ckpt":
            sa = safe_load(f)["state_dict"]  # weights only: a checkpoint runs no code when read
            sb = safe_load(g)["state_dict"]
            bad = [k for k in sa if k not in sb or not torch.equal(sa[k], sb[k])]
            if list(sa) != list(sb) or bad:
                diffs.append(f"state_dict differs: {rel}: {sorted(set(sa) ^ set(sb))[:5] + bad[:5]}")
            print(f"state_dict {'identical' if not bad and list(sa) == list(sb) else 'DIFFERS'}: {rel} "
                  f"({len(sa)} tensors)")
        elif f.suffix == ".md":
            same = _stable(f) == _stable(g)
            print(f"markdown {'identical' if same else 'DIFFERS'}: {rel}")
            if not same:
                diffs.append(f"markdown differs: {rel}")
    return diffs


if __name__ == "__main__":
    diffs = compare(Path(sys.argv[1]), Path(sys.argv[2]))
    for d in diffs:
        print(" ", d)
    print("differences:", len(diffs))
    sys.exit(1 if diffs else 0)
