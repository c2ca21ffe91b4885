"""The rows of docs/results/scene_probes.md from sgm-eval results (issue 20's metrics).

    python benchmarks/scene_probes_table.py NAME=runs/probes/NAME/eval/results.json ... [--split test]
        [--base NAME]

For each evaluation: the model's exact and box collision with their sequence-bootstrap
intervals, the paired differences against the straight walk, the random-yaw reference and the
two controls (model minus row, per bootstrap replicate: every row of one results.json is drawn
with the same sequence folds and weights, so the replicates pair up), the controls' box
collision as a ratio of the model's, below floor, the lowest sole's height, skating, APD, the
trajectory spread at the last frame, Motion FID, non-collision and jitter, each beside the
ground truth's where the issue's targets compare them. The batches trained come from the
evaluated checkpoint. With ``--base NAME`` a second table gives every other row minus that row
on Motion FID ave, non-collision and exact collision, paired over the replicates: two
evaluations pair up when they drew the same bootstrap (same seed, folds and sequences: the same
windows of the same data), which the table checks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sgm.metrics.bootstrap import centred, percentile_interval
from sgm.safe_load import load as safe_load


def _diff(a: dict | None, b: dict | None, level: float) -> str:
    """'+0.123 [lo, hi]' of a - b over paired replicates ('-' when either has none)."""
    if not a or not b or not a.get("replicates") or not b.get("replicates"):
        return "-"
    ra, rb = np.asarray(a["replicates"]), np.asarray(b["replicates"])
    if len(ra) != len(rb):
        return "-"
    point = a["value"] - b["value"]
    lo, hi = percentile_interval(centred(ra - rb, point), level)
    mark = " *" if hi < 0 else ""
    return f"{point:+.3f} [{lo:+.3f}, {hi:+.3f}]{mark}"


def _ci(x: dict | None) -> str:
    return "-" if not x else f"{x['value']:.3f} [{x['lo']:.3f}, {x['hi']:.3f}]"


def _get(d: dict, *path, default=None):
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def row(name: str, path: Path, split: str) -> dict[str, str]:
    r = json.loads(path.read_text())
    s = r["splits"][split]
    g, gt, refs, ctl = s["generated"], s["gt"], s.get("references") or {}, s.get("controls") or {}
    bs = s.get("bootstrap") or {}
    level = float(bs.get("level", 0.95))
    batches = None
    if Path(r["ckpt"]).is_file():  # the checkpoint evaluated (a stopped run's last.ckpt too)
        batches = safe_load(r["ckpt"])["sgm_state"]["batches_seen"]
    box = _get(g, "scene_collision", "box_rate")
    out = {"row": name, "batches": "-" if batches is None else str(batches),
           "exact coll. [95 %]": _ci(bs.get("exact_collision")),
           "box coll.": f"{box:.3f}" if box is not None else "-"}
    for key, label, rep in (("straight_walk", "- straight walk", _get(bs, "references", "straight_walk", "exact_collision")),
                            ("random_yaw", "- random yaw", _get(bs, "references", "random_yaw", "exact_collision")),
                            ("turned", "- turned (control)", _get(bs, "controls", "turned", "exact_collision")),
                            ("other_view", "- other view (control)", _get(bs, "controls", "other_view", "exact_collision"))):
        out[f"exact {label}"] = _diff(bs.get("exact_collision"), rep, level)
    for c in ("turned", "other_view"):
        cb = _get(ctl, c, "scene_collision", "box_rate")
        out[f"box {c} / model"] = "-" if cb is None or not box else f"{cb / box:.2f}x"
    q, gq = g.get("quality") or {}, gt.get("quality") or {}
    out["below floor"] = f"{q.get('below_floor', float('nan')):.3f}"
    out["lowest sole m (GT)"] = f"{q.get('foot_height', float('nan')):.3f} ({gq.get('foot_height', float('nan')):.3f})"
    out["skating (GT)"] = f"{q.get('skating', float('nan')):.3f} ({gq.get('skating', float('nan')):.3f})"
    out["jitter (GT)"] = f"{q.get('jitter', float('nan')):.2f} ({gq.get('jitter', float('nan')):.2f})"
    apd, apd_gt = _get(g, "diversity", "apd"), _get(gt, "diversity", "multimodal", "apd")
    out["APD (GT multimodal)"] = "-" if apd is None else f"{apd:.1f} ({apd_gt:.1f})" if apd_gt else f"{apd:.1f}"
    curve = _get(g, "diversity", "traj_std_curve_m")
    out["traj std last m"] = "-" if not curve else f"{curve[-1]:.2f}"
    fid, fid_gt = _get(g, "motion_fid", "ave"), _get(gt, "motion_fid", "ave")
    out["FID ave (GT)"] = "-" if fid is None else f"{fid:.1f} ({fid_gt:.1f})" if fid_gt is not None else f"{fid:.1f}"
    nc = _get(g, "non_collision", "mean")
    nc_sw = _get(refs, "straight_walk", "non_collision", "mean")
    out["NC ave (straight walk)"] = "-" if nc is None else f"{nc:.3f} ({nc_sw:.3f})" if nc_sw is not None else f"{nc:.3f}"
    return out


PAIRED = (("fid_ave", "FID ave"), ("nc_ave", "NC ave"), ("exact_collision", "exact coll."))


def _same_draws(a: dict, b: dict) -> bool:
    return all(a.get(k) == b.get(k) for k in ("replicates", "folds", "seed", "sequences"))


def paired_rows(named: list[tuple[str, Path]], base: str, split: str) -> list[dict[str, str]]:
    """Each row minus the ``base`` row over paired replicates of two evaluations (see the module
    docstring); '-' where the two did not draw the same bootstrap."""
    boot = {n: json.loads(p.read_text())["splits"][split].get("bootstrap") or {} for n, p in named}
    if base not in boot:
        raise SystemExit(f"--base {base}: not one of the rows ({', '.join(boot)})")
    b = boot[base]
    out = []
    for name, _ in named:
        if name == base:
            continue
        a = boot[name]
        same = bool(a) and _same_draws(a, b)
        row = {"row": f"{name} - {base}"}
        for key, label in PAIRED:
            row[f"{label} [95 %]"] = _diff(a.get(key), b.get(key), float(a.get("level", 0.95))) if same else "-"
        out.append(row)
    return out


def markdown(rows: list[dict[str, str]]) -> str:
    """Rows of equal keys as a markdown table (the keys are the header)."""
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    return "\n".join(lines + ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows])


def _print(rows: list[dict[str, str]]) -> None:
    print(markdown(rows))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", help="NAME=path/to/results.json")
    ap.add_argument("--split", default="test")
    ap.add_argument("--base", help="a row's NAME: every other row minus it, paired (a second table)")
    a = ap.parse_args(argv)
    named = []
    for item in a.results:
        name, _, path = item.partition("=")
        named.append((name, Path(path)))
    _print([row(name, path, a.split) for name, path in named])
    print(f"\nsplit {a.split}; paired differences model - row over the sequence-bootstrap replicates "
          "(* : the whole 95 % interval below 0, the model collides less)")
    if a.base:
        print()
        _print(paired_rows(named, a.base, a.split))
        print(f"\nrow - {a.base} over the replicates both evaluations drew (* : the whole 95 % interval below 0)")


if __name__ == "__main__":
    main()
