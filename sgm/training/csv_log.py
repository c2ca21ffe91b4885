"""``logger=csv`` that a resumed run does not wipe.

Lightning's CSVLogger deletes ``metrics.csv`` when its folder is not empty, so resuming a run
(``ckpt_path=last``) into its own ``run_dir`` lost every row the earlier processes had written.
Here a resumed run keeps them: the rows logged before the checkpoint's batch stay (rewritten
atomically), the ones logged after it are dropped, because the resumed process logs those
batches again, and new rows are appended under the same header (widened if new keys appear).
"""

from __future__ import annotations

import csv
import io

from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.loggers.logger import rank_zero_experiment

from sgm.atomic import write_text

__all__ = ["ResumableCSVLogger", "kept_rows"]


def kept_rows(text: str, below_step: int) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows) of a metrics.csv ``text`` without the rows whose ``step`` is at least
    ``below_step`` (and without rows that have no readable step)."""
    reader = csv.DictReader(io.StringIO(text))
    header = list(reader.fieldnames or [])
    rows = []
    for row in reader:
        try:
            if float(row.get("step") or "nan") < below_step:
                rows.append(row)
        except ValueError:
            continue
    return header, rows


class _KeepingWriter(ExperimentWriter):
    def __init__(self, log_dir: str, resume_step: int | None):
        self._resume_step = resume_step
        super().__init__(log_dir=log_dir)

    def _check_log_dir_exists(self) -> None:
        if self._resume_step is None or not self._fs.isfile(self.metrics_file_path):
            return super()._check_log_dir_exists()  # a fresh run: Lightning's own behaviour
        with self._fs.open(self.metrics_file_path, "r", newline="") as f:
            header, rows = kept_rows(f.read(), self._resume_step)
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=header)  # the csv module's \r\n, as Lightning writes
        writer.writeheader()
        writer.writerows(rows)
        write_text(self.metrics_file_path, out.getvalue())
        self.metrics_keys = header  # appended rows use (a widening of) the same columns


class ResumableCSVLogger(CSVLogger):
    """``CSVLogger`` whose metrics.csv survives a resume: ``resume_step`` (the resumed
    checkpoint's batch count; None for a fresh run) keeps the rows logged before it."""

    def __init__(self, *args, resume_step: int | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._resume_step = resume_step

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _KeepingWriter(self.log_dir, self._resume_step)
        return self._experiment
