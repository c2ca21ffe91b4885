"""Writes docs/bad_inputs.md from the catalogue in tests/test_bad_inputs.py (``CASES``):
``python docs/bad_inputs_table.py > docs/bad_inputs.md``. The test suite checks that the file
is up to date (it never writes it)."""

from __future__ import annotations

import sys
from pathlib import Path

HEAD = """# Bad inputs: what each command says

Every case below ends with exit status 2 and one line `<command>: error: <message>` that contains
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


if __name__ == "__main__":
    tests = Path(__file__).resolve().parents[1] / "tests"
    sys.path.insert(0, str(tests))
    from test_bad_inputs import CASES

    sys.stdout.write(table(CASES))
