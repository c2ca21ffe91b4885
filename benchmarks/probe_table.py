"""Collect recipe probes (benchmarks/probe.sh) into the Markdown table of docs/results/probes.md.

    python benchmarks/probe_table.py runs/probes [--out docs/results/probes_table.md]

One row per probe folder: its overrides, batches trained in its wall time, the last validation
of its ``val_history`` (quick eval on fixed val windows, EMA generators where the probe keeps
them) and the best Motion FID over the run with its batch (a late rise shows as best < last).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

COLS = [("fid_ave", "val FID", 1), ("nc_ave", "NC", 3), ("exact_collision", "exact coll.", 2),
        ("below_floor", "below floor", 2), ("skating", "skating", 2), ("jitter", "jitter m/s²", 1),
        ("bone_spread", "bone spread m", 3), ("traj_std_last", "traj std (last) m", 2), ("apd", "APD", 1)]
STATS = [("fake_speed", "speed m/s", 2), ("fake_turn_rate", "turn rad/s", 2)]


def _f(v, nd):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def rows(folder: Path) -> list[dict]:
    out = []
    for d in sorted(p for p in folder.iterdir() if (p / "probe.json").is_file()):
        probe = json.loads((d / "probe.json").read_text())
        res_p = d / "result.json"
        if not res_p.is_file():
            continue
        res = json.loads(res_p.read_text())
        hist = res.get("val_history") or []
        last = hist[-1] if hist else {}
        fids = [(h.get("fid_ave"), h["batch"]) for h in hist if h.get("fid_ave") is not None]
        best = min(fids) if fids else (None, None)
        out.append({"probe": probe, "res": res, "last": last, "best": best, "gt": last})
    return out


def table(items: list[dict]) -> str:
    head = ["probe", "overrides (on experiment=cpu_budget; `model.` dropped)", "batches"] + [c[1] for c in STATS] + [c[1] for c in COLS] + ["best FID @ batch"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for it in items:
        p, res, last = it["probe"], it["res"], it["last"]
        st = res.get("stats_final") or {}
        shown = " ".join(o.removeprefix("model.") for o in p["overrides"].split() if not o.startswith("trainer.val_check"))
        cells = [p["name"], f"`{shown}`" if shown else "(defaults)", str(res.get("batches_seen"))]
        cells += [_f(st.get(k), nd) for k, _, nd in STATS]
        cells += [_f(last.get(k), nd) for k, _, nd in COLS]
        b, at = it["best"]
        cells.append(f"{_f(b, 1)} @ {at}" if b is not None else "-")
        lines.append("| " + " | ".join(cells) + " |")
    if items:
        ref = max(items, key=lambda it: len(it["last"]))  # the newest probe logs the most GT keys
        g = ref["last"]
        st = ref["res"].get("stats_final") or {}
        lines.append("| real (val windows) | | | " + " | ".join(_f(st.get(k.replace("fake_", "real_")), nd) for k, _, nd in STATS)
                     + " | " + " | ".join(_f(g.get(f"gt_{k}"), nd) if f"gt_{k}" in g else "-" for k, _, nd in COLS) + " | |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    md = table(rows(a.folder))
    if a.out:
        a.out.write_text(md)
    print(md)


if __name__ == "__main__":
    main()
