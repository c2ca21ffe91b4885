"""Optuna sweeps over ``train(cfg)`` + ``evaluate(cfg)``: sweep files, the driver, reports."""

from sgm.sweep.spec import Sweep, SweepError, load_sweep

__all__ = ["Sweep", "SweepError", "load_sweep"]
