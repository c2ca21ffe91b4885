"""``study_report(study)``: the paper's Table 5 from a study's ratings, as Markdown and JSON.

Per method and score: mean (std) over all its ratings (every rater x clip; std with ddof = 1),
with the numbers of ratings and raters behind it. Agreement between raters: Krippendorff's
alpha per score over the clips (units) and raters (coders), ordinal and interval
(``sgm.study.alpha``); a clip rated by one rater only is not pairable and adds nothing to it.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

import numpy as np

from sgm.study.alpha import coincidences, krippendorff_alpha
from sgm.study.build import DB, SCORES, check_study, load_key
from sgm.study.db import all_ratings
from sgm.safety import md_text

#: Table 5's column titles (the paper calls motion compatibility "Human").
COLUMN = {"scene": "Scene ↑", "motion": "Human ↑"}


def _stats(values: list[int]) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else None, "n": int(len(v))}


def _cell(s: dict[str, Any]) -> str:
    if s["mean"] is None:
        return "-"
    return f"{s['mean']:.2f} ({s['std']:.2f})" if s["std"] is not None else f"{s['mean']:.2f} (-)"


def _alpha(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def study_report(study: str | Path, out: str | Path | None = None) -> dict[str, Any]:
    """Write ``report.md`` and ``report.json`` into ``out`` (default: the study folder)."""
    path = check_study(study)
    key = load_key(path)
    methods, clip_key = list(key["methods"]), key["clips"]
    rows = [r for r in all_ratings(path / DB) if r[1] in clip_key]
    raters = sorted({r[0] for r in rows})
    per_method: dict[str, dict[str, list[int]]] = {m: {s: [] for s in SCORES} for m in methods}
    raters_of: dict[str, set[str]] = {m: set() for m in methods}
    for rater, clip, scene, motion in rows:
        m = clip_key[clip]["method"]
        per_method[m]["scene"].append(scene)
        per_method[m]["motion"].append(motion)
        raters_of[m].add(rater)
    table = []
    for m in methods:
        entry = {"method": m, "raters": len(raters_of[m]), "ratings": len(per_method[m]["scene"]),
                 "clips": sum(1 for c in clip_key.values() if c["method"] == m)}
        entry.update({s: _stats(per_method[m][s]) for s in SCORES})
        table.append(entry)
    clips = sorted(clip_key)
    col = {c: i for i, c in enumerate(clips)}
    agreement: dict[str, Any] = {}
    for s_i, s in enumerate(SCORES):
        mat = np.full((len(clips), len(raters)), np.nan)
        for rater, clip, *scores in rows:
            mat[col[clip], raters.index(rater)] = scores[s_i]
        _, o = coincidences(mat) if len(raters) else (None, np.zeros((0, 0)))
        pairable = int((np.sum(~np.isnan(mat), 1) >= 2).sum()) if len(raters) else 0
        agreement[s] = {"ordinal": krippendorff_alpha(mat, "ordinal") if len(raters) else None,
                        "interval": krippendorff_alpha(mat, "interval") if len(raters) else None,
                        "pairable_clips": pairable, "pairable_values": int(round(o.sum()))}
    per_rater = {r: sum(1 for x in rows if x[0] == r) for r in raters}
    report = {"study": str(path), "split": key.get("split"), "conditions": key.get("n"), "methods": methods,
              "clips": len(clip_key), "raters": len(raters), "ratings": len(rows), "per_rater": per_rater,
              "complete_raters": sum(1 for n in per_rater.values() if n == len(clip_key)),
              "table": table, "agreement": agreement, "revision": key.get("revision"),
              "written": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}
    report["markdown"] = markdown(report)
    target = Path(str(out)) if out is not None else path
    target.mkdir(parents=True, exist_ok=True)
    from sgm.atomic import atomic_group, write_json, write_text

    with atomic_group() as g:
        write_text(target / "report.md", report["markdown"], group=g)
        write_json(target / "report.json", {k: v for k, v in report.items() if k != "markdown"}, group=g, indent=1)
    report["out"] = str(target)
    return report


def markdown(rep: dict[str, Any]) -> str:
    """Table 5's layout (Method | Scene | Human, mean (std)) with counts and agreement.

    Rater names are typed by whoever opened the page, and method names, the split and the path
    come from files: every one goes through ``md_text``, so none is a link, a tag or a cell break."""
    lines = [f"# User study: {md_text(rep['study'])}", "",
             f"{rep['conditions']} conditions of split {md_text(rep['split'])}, each shown for every method "
             f"({rep['clips']} clips, equal counts per method); {rep['raters']} raters gave {rep['ratings']} ratings "
             f"({rep['complete_raters']} rated every clip). Scores from 1 (strongly abnormal) to 5 (strongly "
             f"compatible), written as mean (std) over all ratings of a method (std with ddof = 1); "
             f"\"Human\" is the paper's name for motion compatibility (trajectory and poses).", "",
             "| Method | " + " | ".join(COLUMN[s] for s in SCORES) + " | ratings | raters |",
             "|---|" + "---|" * (len(SCORES) + 2)]
    for r in rep["table"]:
        lines.append(f"| {md_text(r['method'])} | " + " | ".join(_cell(r[s]) for s in SCORES)
                     + f" | {r['ratings']} | {r['raters']} |")
    lines += ["", "Inter-rater agreement (Krippendorff's alpha over clips x raters; 1 = perfect, 0 = chance):", "",
              "| score | alpha (ordinal) | alpha (interval) | clips rated by >= 2 raters |", "|---|---|---|---|"]
    for s in SCORES:
        a = rep["agreement"][s]
        lines.append(f"| {COLUMN[s].rstrip(' ↑')} | {_alpha(a['ordinal'])} | {_alpha(a['interval'])} | "
                     f"{a['pairable_clips']} |")
    if rep["per_rater"]:
        lines += ["", "Ratings per rater: " + ", ".join(f"{md_text(r)} {n}" for r, n in rep["per_rater"].items())
                  + "."]
    return "\n".join(lines) + "\n"
