"""Throughput of the window pipeline: the train loader, and ``extract_window`` alone.

    python benchmarks/iterate_datamodule.py --root DIR [--batch-size 32] [--num-workers 0] [--batches N]

Prints one JSON object (windows per second, setup time, the settings used).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgm.data.datamodule import SceneMotionDataModule  # noqa: E402
from sgm.data.windows import extract_window  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", required=True, help="processed dataset root (index.json + sequences/)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--batches", type=int, default=20, help="train batches to time (after one warm-up batch)")
    p.add_argument("--window-length", type=int, default=65)
    p.add_argument("--window-step", type=int, default=5)
    p.add_argument("--crop-px", type=int, default=None)
    p.add_argument("--crop-size", type=int, default=128)
    p.add_argument("--extract", type=int, default=200, help="windows to time with extract_window alone")
    a = p.parse_args(argv)

    t0 = time.perf_counter()
    dm = SceneMotionDataModule(a.root, batch_size=a.batch_size, num_workers=a.num_workers,
                               window_length=a.window_length, window_step=a.window_step,
                               crop_px=a.crop_px, crop_size=a.crop_size, seed=0)
    dm.setup("fit")
    setup_s = time.perf_counter() - t0
    ds = dm.train_set

    # extract_window alone (numpy arrays, no collation)
    n_ex = min(a.extract, len(ds))
    t0 = time.perf_counter()
    for i in range(n_ex):
        s, t = ds.window(i)
        extract_window(ds.sequences[s], t, ds.spec, seq_idx=s)
    extract_s = time.perf_counter() - t0

    # the train loader (one warm-up batch starts the workers, then N timed batches, wrapping epochs)
    loader = dm.train_dataloader()
    if len(loader) == 0:
        raise SystemExit(f"{a.root}: {len(ds)} training windows give no batch of {a.batch_size}")
    it = iter(loader)
    next(it)
    done = batches = 0
    t0 = time.perf_counter()
    while batches < a.batches:
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        batches += 1
        done += int(b["start"].shape[0])
    loader_s = time.perf_counter() - t0
    result = {
        "root": str(a.root), "train_windows": len(ds), "batch_size": a.batch_size, "num_workers": a.num_workers,
        "window_length": a.window_length, "crop_px": a.crop_px, "crop_size": a.crop_size,
        "setup_s": round(setup_s, 3),
        "extract_window_per_s": round(n_ex / max(extract_s, 1e-9), 1),
        "loader_batches": batches, "loader_windows": done,
        "loader_windows_per_s": round(done / max(loader_s, 1e-9), 1),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
