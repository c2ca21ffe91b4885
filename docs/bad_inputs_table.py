"""Writes docs/bad_inputs.md from the catalogues in tests/test_bad_inputs.py (``CASES``, the
commands), tests/test_nothing_lost.py (``SAFETY``: kills, corruption, overwrite, concurrency,
resource limits) and tests/test_study_security.py (``PROBES``, the study server):
``python docs/bad_inputs_table.py > docs/bad_inputs.md``. The test suite checks that the file
is up to date (it never writes it)."""

from __future__ import annotations

import sys
from pathlib import Path

HEAD = """# Bad inputs: what each command says

Every case of the first table ends with exit status 2 and one line `<command>: error: <message>` that contains
the text in the last column (the key, value or file at fault); no traceback, nothing written or
changed on disk, and no code run from the malicious files. `tests/test_bad_inputs.py` runs each
case (the arguments are appended to a valid base command line: for `sgm-train` a tiny dataset and
small networks, for `sgm-eval` a trained tiny checkpoint, its dataset and ERD bundle; `{name}`
stands for a file that the test makes). This table is written from that test's catalogue by
`python docs/bad_inputs_table.py > docs/bad_inputs.md`.

| # | command | input | case | arguments | the line names |
|---|---|---|---|---|---|
"""


def _cell(s: str) -> str:
    return s.replace("|", "\\|") or "-"


def table(cases) -> str:
    rows = [f"| {i + 1} | `{c.prog}` | {c.kind} | {_cell(c.what)} | `{_cell(c.args)}` | `{_cell(c.names)}` |"
            for i, c in enumerate(cases)]
    return HEAD + "\n".join(rows) + "\n"


SERVER_HEAD = """
## The study server: what a stranger's request gets

`sgm-study serve` answers each request below with the status shown and one line of JSON,
`{"error": "..."}`, that contains the text in the last column; nothing is stored or changed and
the server goes on serving. `tests/test_study_security.py` sends each one (`PROBES`) to a server
on loopback with two raters, alice and bob (`{alice}`, `{bob}`: their tokens; `{clip}`, `{scene}`:
a clip and a scene of the study; `{port}`: the server's port); a request carries the right `Host` header and, when it has a body, a
`Content-Length`, unless the row says otherwise. The same file also checks what a table cannot
show: tokens and invitation links, a non-loopback `--host` (refused without `--public`, a
warning with it), stalled connections (dropped after the socket timeout), bursts (8 raters x 50
ratings, up to 96 posts at once: every one answered, one row per rater and clip with the last
score), `kill -9` of the server mid-burst (no acknowledged rating lost), rater names in
`report.md`, links in pages and Markdown, and clips whose frame count and size are the same for
every method.

| # | kind | probe | request | answer | the error names |
|---|---|---|---|---|---|
"""


def _request(p) -> str:
    parts = [p.request] + [f"{k}: {v}" if v else f"no {k} header" for k, v in p.headers.items()]
    if p.body is not None:
        body = repr(p.body.encode("utf-8", "surrogateescape"))[2:-1]  # the bytes sent
        parts.append("body " + (body if len(body) <= 60 else body[:40] + f"... ({len(p.body)} characters)"))
    return "; ".join(parts)


def server_table(probes) -> str:
    rows = [f"| {i + 1} | {p.kind} | {_cell(p.what)} | `{_cell(_request(p))}` | {p.status} | `{_cell(p.names)}` |"
            for i, p in enumerate(probes)]
    return SERVER_HEAD + "\n".join(rows) + "\n"


SAFETY_HEAD = """
## Nothing lost: kills, corruption, overwrite, concurrency, resource limits

What a run, a dataset or an evaluation goes through on a bad day, and what is left afterwards.
Every row is run by the test named in its last column (`tests/test_nothing_lost.py`, whose `SAFETY`
list this is; corrupted files given on the command line are rows of the table above, kind
`corrupted file`). Artifacts are written beside their target and renamed into place
(`sgm/atomic.py`), torch files are verified before they are trusted (the CRC-32 of every record),
a run_dir has one writer (`sgm/training/run_dir.py`: a lock the OS releases when its holder dies)
and a manifest of its own files, and a stopped run resumes exactly (`sgm/training/interrupt.py`).
"""


def safety_table(rows) -> str:
    out = [SAFETY_HEAD]
    families = list(dict.fromkeys(r.family for r in rows))
    n = 0
    for fam in families:
        out.append(f"\n### {fam[0].upper() + fam[1:]}\n\n| # | case | what the user gets | test |\n|---|---|---|---|")
        for r in rows:
            if r.family == fam:
                n += 1
                out.append(f"| {n} | {_cell(r.case)} | {_cell(r.outcome)} | `{_cell(r.test)}` |")
    return "\n".join(out) + "\n"


def document(cases, probes, safety=()) -> str:
    return table(cases) + (safety_table(safety) if safety else "") + server_table(probes)


if __name__ == "__main__":
    tests = Path(__file__).resolve().parents[1] / "tests"
    sys.path.insert(0, str(tests))
    from test_bad_inputs import CASES
    from test_nothing_lost import SAFETY
    from test_study_security import PROBES

    sys.stdout.write(document(CASES, PROBES, SAFETY))
