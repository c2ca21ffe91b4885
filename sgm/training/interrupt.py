"""Kills that leave a resumable run: SIGTERM / SIGINT save ``last.ckpt`` and stop, and
``last.ckpt`` is also written every ``last_checkpoint_minutes`` of training, so that a SIGKILL
loses at most that much.

- :class:`StopSignals` (installed by ``train()`` in the main thread for the whole run): the first
  SIGTERM or SIGINT only sets a flag; the training goes on to the end of the batch it is in,
  :class:`LastCheckpoint` saves ``checkpoints/last.ckpt`` there (atomically, see
  ``sgm.training.checkpoint_io``) and ``train()`` raises :class:`TrainingInterrupted`, which
  ``sgm-train`` turns into one line saying how to resume and exit status 128 + the signal
  (143 for SIGTERM, 130 for SIGINT). Outside the training loop (start-up, the final sample
  sheet) the signal stops at once. A second signal stops at once too, leaving the last complete
  ``last.ckpt``.
- :class:`LastCheckpoint`: time-based saves of ``last.ckpt`` at batch ends (Lightning's own
  ``ModelCheckpoint`` still writes it at epoch ends and validations). A checkpoint written at a
  batch end resumes exactly there, mid-epoch included (the training sampler's position is in the
  checkpoint: ``sgm.data.datamodule.ResumableLoader``).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from pathlib import Path
from typing import Any

import lightning as L

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by SIGTERM / SIGINT. ``saved``: the last.ckpt written when it stopped (None:
    nothing to resume from yet); ``exit_code``: 128 + the signal number."""

    def __init__(self, signum: int, run_dir: str | Path | None = None, saved: str | Path | None = None,
                 batches: int | None = None):
        self.signum, self.run_dir, self.saved, self.batches = int(signum), run_dir, saved, batches
        super().__init__(self.describe())

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    def describe(self) -> str:
        at = f" at batch {self.batches}" if self.batches is not None else ""
        if self.saved:
            return f"interrupted by {self.signal_name}{at}: saved {self.saved}"
        return f"interrupted by {self.signal_name}{at} before anything was saved"


class _Stop(Exception):
    """Raised inside Lightning's loop (which turns a KeyboardInterrupt into sys.exit(1))."""


class StopSignals:
    """``with StopSignals() as s:`` SIGTERM / SIGINT set ``s.signum``; ``s.in_loop`` says whether the
    training loop is running (then the stop waits for the end of the batch), else the handler
    raises :class:`TrainingInterrupted` at once. Installs nothing outside the main thread."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.in_loop = False
        self._old: dict[int, Any] = {}

    def handler(self, signum, frame) -> None:
        if self.signum is not None or not self.in_loop:
            self.signum = signum if self.signum is None else self.signum
            raise TrainingInterrupted(signum)
        self.signum = signum
        log.warning("received %s: saving checkpoints/last.ckpt at the end of this batch, then stopping "
                    "(a second signal stops at once)", signal.Signals(signum).name)

    def install(self) -> None:
        """(Re-)install the handlers (Lightning installs its own SIGTERM handler when fit starts)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for s in SIGNALS:
            cur = signal.getsignal(s)
            if cur is not self.handler:
                self._old.setdefault(s, cur)
                signal.signal(s, self.handler)

    def __enter__(self) -> "StopSignals":
        self.install()
        return self

    def __exit__(self, *exc) -> None:
        if threading.current_thread() is threading.main_thread():
            for s, h in self._old.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)
        self._old = {}


class LastCheckpoint(L.Callback):
    """``last.ckpt`` every ``minutes`` of training (None: only on a stop signal; 0: after every
    batch) and when a stop signal arrived (then the run stops). ``seconds``: the time of each save."""

    def __init__(self, path: str | Path | None, minutes: float | None, signals: StopSignals):
        self.path = None if path is None else Path(path)
        self.minutes = None if minutes is None else float(minutes)
        self.signals = signals
        self.saved: Path | None = None
        self.seconds: list[float] = []
        self._t = time.monotonic()

    def on_train_start(self, trainer, pl_module) -> None:
        self.signals.install()  # after Lightning's own SIGTERM handler
        self.signals.in_loop = True
        self._t = time.monotonic()

    def on_train_end(self, trainer, pl_module) -> None:
        self.signals.in_loop = False

    def on_exception(self, trainer, pl_module, exception) -> None:
        self.signals.in_loop = False

    def _stop_requested(self, trainer) -> bool:
        stop = self.signals.signum is not None
        if trainer.world_size > 1:  # every rank stops at the same batch
            stop = bool(trainer.strategy.reduce_boolean_decision(stop, all=False))
        return stop

    def save(self, trainer) -> None:
        if self.path is None:
            return
        t0 = time.perf_counter()
        trainer.save_checkpoint(self.path)
        self.seconds.append(time.perf_counter() - t0)
        self.saved = self.path
        self._t = time.monotonic()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        stop = self._stop_requested(trainer)
        due = self.minutes is not None and time.monotonic() - self._t >= 60.0 * self.minutes
        if trainer.world_size > 1:  # rank 0's clock decides: every rank saves (a collective) at the same batch
            due = bool(trainer.strategy.broadcast(due, src=0))
        if stop or due:
            self.save(trainer)
        if stop:
            self.signals.in_loop = False
            raise _Stop()
