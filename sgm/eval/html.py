"""Static HTML pages of an evaluation (``sgm-eval ... html=true``, ``sgm-report --html EVAL_DIR``)
or of a sweep (``sgm-report --html sweeps/<name>.yaml``): no server, nothing from the internet.

A page is ``<out>/index.html`` with its pictures copied beside it in ``<out>/assets/``: the
tables (the same Markdown that ``results.md`` / ``table.md`` hold, turned into HTML tables), the
claims with their intervals where the results carry any (a ``claims`` list), the plots, and
animated samples: for the same test conditions, one clip per method side by side (an
evaluation: its model and the ground truth; a sweep: one trained run per table row), drawn
with ``sgm.eval.clips`` exactly as the user study draws them.
"""

from __future__ import annotations

import datetime as dt
import html
import json
import re
import shutil
from pathlib import Path
from typing import Any

from sgm.atomic import write_text
from sgm.eval.clips import GT, render_clips, sample_conditions
from sgm.safety import html_link

STYLE = """
body{font:15px/1.45 system-ui,sans-serif;margin:0;background:#fafaf8;color:#222}
main{max-width:1180px;margin:0 auto;padding:1rem 1.5rem 3rem}
h1{font-size:1.5rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #ddd}h3{font-size:1.05rem}
table{border-collapse:collapse;margin:.6rem 0;font-size:.88rem;background:#fff}
th,td{border:1px solid #ccc;padding:.2rem .45rem;text-align:right}th{background:#eee}
td:first-child,th:first-child{text-align:left}
code{background:#f0f0ec;padding:0 .2rem}
.plots img{max-width:100%;border:1px solid #ddd;background:#fff}
.samples td,.samples th{text-align:center;vertical-align:top}.samples img{width:192px;height:192px;image-rendering:pixelated}
.note{color:#555;font-size:.88rem}
"""


def _inline(text: str) -> str:
    """Escape, then the Markdown our reports use inline: `code`, **bold**, [links](url) (a link only
    to a relative, ``#`` or ``http(s)`` target: ``sgm.safety.html_link``)."""
    t = html.escape(text, quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", lambda m: html_link(m.group(1), m.group(2)), t)


def markdown_to_html(md: str) -> str:
    """The subset of Markdown the suite's reports are written in: headings, pipe tables, lists,
    paragraphs (images ``![x](y)`` are dropped: the page shows its plots itself)."""
    out: list[str] = []
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].rstrip()
        if not line.strip() or line.lstrip().startswith("!["):
            i += 1
        elif line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")) + 1, 4)  # the page's own title is h1
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
                if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                    rows.append(cells)
                i += 1
            head, body = rows[0], rows[1:]
            out.append("<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr></thead><tbody>"
                       + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
                       + "</tbody></table>")
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].lstrip().startswith(("#", "|", "- ", "![")):
                para.append(lines[i].strip())
                i += 1
            out.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(out)


def claims_html(claims: list[dict[str, Any]] | None) -> str:
    """A table of claims (whatever keys they carry: the claim, its value, interval, verdict)."""
    if not claims:
        return ""
    keys: list[str] = []
    for c in claims:
        keys += [k for k in c if k not in keys]

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
            return f"[{v[0]:.4g}, {v[1]:.4g}]"
        return _inline(v if isinstance(v, str) else json.dumps(v))

    return ("<h2>Claims</h2><table><thead><tr>" + "".join(f"<th>{html.escape(k)}</th>" for k in keys)
            + "</tr></thead><tbody>" + "".join("<tr>" + "".join(f"<td>{cell(c.get(k, ''))}</td>" for k in keys)
                                              + "</tr>" for c in claims) + "</tbody></table>")


def samples_html(ckpts: list[str], names: list[str], data_root: str | Path, assets: Path, split: str, n: int,
                 seed: int = 0, window_step: int = 5) -> str:
    """Render ``n`` conditions x (GT + every method) clips into ``assets`` and lay them out."""
    missing = [c for c in ckpts if not Path(c).is_file()]
    if missing or not Path(str(data_root)).is_dir():
        what = f"checkpoint {missing[0]}" if missing else f"data root {data_root}"
        return f'<h2>Samples</h2><p class="note">Not drawn: the {html.escape(what)} is not there.</p>'
    cond = sample_conditions(ckpts, names, data_root, split=split, n=n, seed=seed, window_step=window_step)
    slug = {m: re.sub(r"[^A-Za-z0-9_.-]+", "_", m) for m in cond.motions}
    files = render_clips(cond, assets, lambda m, w: f"sample_{w}_{slug[m]}.gif")
    methods = [m for m in cond.motions if m != GT] + [GT]
    head = "<tr><th>condition</th>" + "".join(f"<th>{html.escape(m)}</th>" for m in methods) + "</tr>"
    body = ""
    for w, win in enumerate(cond.windows):
        body += (f"<tr><td>{html.escape(win['scene'])}<br><span class='note'>{html.escape(win['sequence'])}, "
                 f"frame {win['start_frame']}</span></td>"
                 + "".join(f'<td><img src="assets/{files[(m, w)].name}" alt="{html.escape(m)}, condition {w + 1}">'
                           f"</td>" for m in methods) + "</tr>")
    return (f"<h2>Samples</h2><p class='note'>The same {n} windows of split <code>{html.escape(split)}</code> "
            f"(seed {seed}) for every method: one sampled motion each (skeleton and the path so far, drawn over "
            f"the condition image), and the real motion (GT).</p><table class='samples'><thead>{head}</thead>"
            f"<tbody>{body}</tbody></table>")


def _page(title: str, parts: list[str]) -> str:
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return ("<!doctype html>\n<html lang='en'><head><meta charset='utf-8'><link rel='icon' href='data:,'>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body><main><h1>{html.escape(title)}</h1>\n" + "\n".join(p for p in parts if p)
            + f"\n<p class='note'>Written {stamp} by sgm.eval.html.</p></main></body></html>\n")


def _plots(paths: list[Path], assets: Path) -> str:
    shown = []
    for p in paths:
        if p.is_file():
            shutil.copyfile(p, assets / p.name)
            shown.append(f'<p><img src="assets/{html.escape(p.name)}" alt="{html.escape(p.stem)}"></p>')
    return "<h2>Plots</h2><div class='plots'>" + "".join(shown) + "</div>" if shown else ""


def _fresh(out: Path) -> Path:
    assets = out / "assets"
    if assets.exists():
        shutil.rmtree(assets)
    assets.mkdir(parents=True)
    return assets


def eval_page(eval_dir: str | Path, out: str | Path | None = None, samples: int = 4, seed: int = 0,
              ckpt: str | None = None, data_root: str | None = None, split: str | None = None) -> Path:
    """``<out>/index.html`` (default out: ``<eval_dir>/html``) for an ``sgm-eval`` folder."""
    from sgm.eval.evaluate import results_markdown

    eval_dir = Path(str(eval_dir))
    res_path = eval_dir / "results.json"
    if not res_path.is_file():
        raise FileNotFoundError(f"{res_path} does not exist: not an sgm-eval folder (run sgm-eval first)")
    try:
        results = json.loads(res_path.read_text())
        splits = list(results["splits"])
        name = next(iter(results["splits"].values()))["generated"]["name"]
    except (json.JSONDecodeError, KeyError, StopIteration, TypeError) as e:
        raise ValueError(f"{res_path} is not an sgm-eval results file ({type(e).__name__}: {e})") from None
    out = Path(str(out)) if out is not None else eval_dir / "html"
    assets = _fresh(out)
    ckpt = str(ckpt or results["ckpt"])
    root = str(data_root or results["data_root"])
    intro = (f"<p>Checkpoint <code>{html.escape(ckpt)}</code>, data <code>{html.escape(root)}</code>, "
             f"K = {results['num_samples']} samples per window; from <code>{html.escape(str(res_path))}</code>.</p>")
    parts = [intro, claims_html(results.get("claims")), "<h2>Results</h2>" + markdown_to_html(results_markdown(results)),
             _plots([eval_dir / "plots.png"], assets)]
    if samples > 0:
        parts.append(samples_html([ckpt], [name], root, assets, split or splits[0], int(samples), seed))
    write_text(out / "index.html", _page(f"Evaluation: {name}", parts))
    return out / "index.html"


def sweep_page(sweep, report: dict[str, Any], runs: tuple[list[str], list[str], str | None],
               out: str | Path | None = None, samples: int = 4, seed: int = 0, split: str = "test") -> Path:
    """``<out>/index.html`` (default: ``<sweep dir>/report/html``) for a sweep's report: its
    ``table.md``, its plots, and samples of the trained runs ``runs`` (checkpoints, their labels,
    the data root: ``sgm.sweep.report.sample_runs``, one run per row of the table)."""
    out = Path(str(out)) if out is not None else sweep.dir / "report" / "html"
    assets = _fresh(out)
    parts = [markdown_to_html(report["markdown"]), claims_html(report.get("claims")),
             _plots([Path(p) for p in report.get("plots", [])], assets)]
    ckpts, names, root = runs
    if samples > 0 and ckpts:
        parts.append(samples_html(ckpts, names, root, assets, split, int(samples), seed))
    elif samples > 0:
        parts.append("<h2>Samples</h2><p class='note'>Not drawn: no finished trial with a checkpoint and an "
                     "evaluation.</p>")
    write_text(out / "index.html", _page(f"Sweep: {sweep.name}", parts))
    return out / "index.html"
