"""The paper's Fig. 7: standard deviation over time of K sampled trajectories, one curve per method.

For each checkpoint: K samples for each of (up to) ``max_windows`` test windows, the spread of the
K root trajectories at every frame (:func:`sgm.metrics.diversity.trajectory_std_over_time`), mean
over the windows. The windows and the sample seeds are sgm-eval's (the first evaluated split with
the same ``seed``, ``max_windows`` and ``batch_size``), so a curve equals that evaluation's
``traj_std_curve_m``. A deterministic method draws K equal motions and scores exactly 0.

    python -m sgm.cli.fig7 ckpts=[a.ckpt,b.ckpt] names=[SGM,Deterministic] data.root=data/synth_default \\
        out=docs/results/synth_fig7.png

writes the plot and, beside it, ``<out>.json`` (curves, names, checkpoints, settings).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.windows import WindowSpec, check_root
from sgm.metrics.diversity import trajectory_std_over_time
from sgm.metrics.protocol import pick_windows, sample_seed
from sgm.training.module import SGMModule


@torch.no_grad()
def trajectory_std_curve(model: SGMModule, root: str | Path, split: str = "test", num_samples: int = 5,
                         max_windows: int = 200, seed: int = 0, batch_size: int = 32, window_step: int | None = 5,
                         crop_px: int | None = None, progress: bool = False) -> dict[str, Any]:
    """Mean over windows of the (T,) std of ``num_samples`` trajectories: ``{"curve": [T floats,
    metres], "windows": n}``. Windows and seeds as :func:`sgm.eval.evaluate.evaluate` draws them."""
    if num_samples < 2:
        raise ValueError(f"num_samples must be >= 2 for a spread of samples, got {num_samples}")
    hp = model.hparams
    spec = WindowSpec(int(hp.window_length), 5 if window_step is None else int(window_step),
                      None if crop_px is None else int(crop_px), int(hp.crop_size))
    ds = WindowDataset(check_root(str(root)), split, spec)
    n = min(len(ds), int(max_windows))
    if n == 0:
        raise ValueError(f"data.root={root} has no {split} windows of {hp.window_length} frames")
    idx = pick_windows(len(ds), n, torch.Generator().manual_seed(int(seed)))
    curves = []
    for s in tqdm(range(0, n, batch_size), desc="fig7", disable=not progress):
        batch = collate_windows([ds[i] for i in idx[s:s + batch_size]])
        out = model.sample(batch, num_samples, seed=sample_seed(seed, s))
        curves += [trajectory_std_over_time(t) for t in out["traj"]]
    return {"curve": torch.stack(curves).mean(0).tolist(), "windows": n}


def plot_fig7(curves: Sequence[Sequence[float]], names: Sequence[str], out: str | Path, fps: float,
              num_samples: int) -> Path:
    """Curves (metres per frame 1..T) against time in seconds, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    for c, name in zip(curves, names):
        t = np.arange(1, len(c) + 1) / float(fps)
        ax.plot(t, c, label=name)
    ax.set(xlabel="time (s)", ylabel="std of trajectories (m)",
           title=f"Std over time of {num_samples} sampled trajectories")
    top = max([max(c) for c in curves if len(c)] + [1e-3])
    ax.set_ylim(-0.03 * top, 1.05 * top)  # a deterministic method's 0 line stays visible above the axis
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from sgm.atomic import save_figure

    out = save_figure(fig, Path(out), dpi=120)
    plt.close(fig)
    return out


def fig7(ckpts: Sequence[str], names: Sequence[str] | None, root: str | Path, out: str | Path, split: str = "test",
         num_samples: int = 5, max_windows: int = 200, seed: int = 0, batch_size: int = 32,
         window_step: int | None = 5, crop_px: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Sample every checkpoint, plot, and write ``<out>.json``; returns what the JSON holds."""
    from sgm.eval import load_model

    if not ckpts:
        raise ValueError("ckpts is empty: give the checkpoints to compare, e.g. ckpts=[a.ckpt,b.ckpt]")
    if names is not None and len(names) != len(ckpts):
        raise ValueError(f"names has {len(names)} entries for {len(ckpts)} ckpts")
    models = [load_model(c) for c in ckpts]  # every file is checked before any sampling
    labels = list(names) if names is not None else [str(m.hparams.ablation["name"]) for m in models]
    fps = {float(m.fps) for m in models}
    if len(fps) != 1:
        raise ValueError(f"the checkpoints were trained at different frame rates ({sorted(fps)} fps)")
    rows = []
    for c, m, name in zip(ckpts, models, labels):
        r = trajectory_std_curve(m, root, split, num_samples, max_windows, seed, batch_size, window_step, crop_px,
                                 progress=progress)
        rows.append({"name": name, "ckpt": str(c), "arch": m.arch, **r})
    png = plot_fig7([r["curve"] for r in rows], labels, out, fps.pop(), num_samples)
    res = {"rows": rows, "data_root": str(root), "split": split, "num_samples": num_samples,
           "max_windows": max_windows, "seed": seed, "batch_size": batch_size, "png": str(png)}
    from sgm.atomic import write_json

    write_json(png.with_suffix(".json"), res, indent=1)
    return res

