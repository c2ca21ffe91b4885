"""Writes the three notebooks (with no outputs) from the cell sources below.

    python notebooks/build_notebooks.py [out_dir]     # default: next to this file

Edit the cells here rather than in Jupyter, so that the notebooks stay reviewable and their outputs
never reach git (tests/test_notebooks.py checks both and executes them on the tiny benchmark).
Each notebook reads its inputs from environment variables with the main job's paths as defaults.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

EXPLORE = [
    ("md", """# The benchmark: scenes, depth and motions

Looks at a processed dataset (the synthetic benchmark or a converted GTA-IM root): its splits,
one scene's image and depth, the motions drawn over it, and the statistics of speed and turning
that the model has to match. Set `SGM_DATA_ROOT` to look at another root."""),
    ("code", """import os, json
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
from sgm.data import load_sequence
from sgm.data.io import read_index
from sgm.data.windows import sequence_path
from sgm.metrics.motion_stats import motion_statistics

ROOT = Path(os.environ.get("SGM_DATA_ROOT", "../data/synth_default"))
index = read_index(ROOT)
seqs = index["sequences"]
print(ROOT, "-", len(seqs), "sequences")
for split in sorted({e["split"] for e in seqs}):
    sel = [e for e in seqs if e["split"] == split]
    print(f"{split:10s} {len(sel):4d} sequences, {sum(e['num_frames'] for e in sel):7d} frames, "
          f"{len({e['scene_id'] for e in sel})} scenes")"""),
    ("md", "## One scene: image, depth, and its motions projected with the camera intrinsics"),
    ("code", """entry = next(e for e in seqs if e["split"] == "train")
seq = load_sequence(sequence_path(ROOT, entry))
# the other sequences filmed by the same (static) camera
same_view = [s for s in (load_sequence(sequence_path(ROOT, e), images=False) for e in seqs
                         if e["scene_id"] == seq.scene_id and e["split"] == "train")
             if s.world2cam.shape == seq.world2cam.shape and np.allclose(s.world2cam, seq.world2cam)][:6]
K = seq.intrinsics
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
ax[0].imshow(seq.rgb[0]); ax[0].set_title(f"{seq.scene_id}: RGB")
im = ax[1].imshow(np.where(seq.depth[0] > 0, seq.depth[0], np.nan), cmap="viridis")
ax[1].set_title("z-depth (m)"); fig.colorbar(im, ax=ax[1], fraction=0.046)
from sgm.skeleton import get_joint_set
for s in same_view:
    j = s.joints_cam()
    r = get_joint_set(s.joint_set).root
    z = np.clip(j[:, r, 2], 0.05, None)
    u, v = K[0, 0] * j[:, r, 0] / z + K[0, 2], K[1, 1] * j[:, r, 1] / z + K[1, 2]
    ax[0].plot(u, v, lw=1.5)
for a in ax: a.axis("off")
plt.show()"""),
    ("md", "## Speed and turning of the training motions (what the generated motions are compared against)"),
    ("code", """import torch
train = [e for e in seqs if e["split"] == "train"][:40]
stats = {"speed": [], "turn_rate": [], "bone_len": []}
for e in train:
    s = load_sequence(sequence_path(ROOT, e), images=False)
    j = torch.from_numpy(s.joints_cam()[None]).float()
    st = motion_statistics(j, s.joint_set, s.fps)
    for k in stats:
        stats[k].append(float(st[k].mean()))
fig, ax = plt.subplots(1, 3, figsize=(12, 3))
for a, (k, v) in zip(ax, stats.items()):
    a.hist(v, bins=15); a.set_title(k)
plt.show()
print({k: round(float(np.mean(v)), 3) for k, v in stats.items()})"""),
]

SAMPLES = [
    ("md", """# Diverse motions for one scene (the paper's Fig. 1 and Fig. 8)

Loads a checkpoint, takes test windows of one scene and draws K sampled motions per start pose
next to the ground truth. Set `SGM_CKPT` (default: the main job's) and `SGM_DATA_ROOT`."""),
    ("code", """import os
from pathlib import Path
import numpy as np
import torch
import matplotlib.pyplot as plt
from sgm.eval import load_model
from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.windows import WindowSpec
from sgm.training.module import absolute, real_motion
from sgm.viz import draw_motion

CKPT = Path(os.environ.get("SGM_CKPT", "../runs/main_job/checkpoints/final.ckpt"))
ROOT = Path(os.environ.get("SGM_DATA_ROOT", "../data/synth_default"))
K_SAMPLES = int(os.environ.get("SGM_K", "5"))
model = load_model(CKPT)
hp = model.hparams
spec = WindowSpec(int(hp.window_length), 5, None, int(hp.crop_size))
ds = WindowDataset(ROOT, "test", spec)
print(f"{hp.ablation['name']}: {len(ds)} test windows")"""),
    ("code", """scene = ds.scene_name(0)
idx = [i for i in range(len(ds)) if ds.scene_name(i) == scene][:: max(1, len(ds) // 40)][:4]
batch = collate_windows([ds[i] for i in idx])
with torch.no_grad():
    out = model.sample(batch, K_SAMPLES, seed=0)
real = absolute(real_motion(batch), batch["start_root"]).numpy()
fake = out["motion"].numpy()
colours = plt.cm.autumn(np.linspace(0, 0.8, K_SAMPLES))
fig, axes = plt.subplots(1, len(idx), figsize=(4 * len(idx), 4), squeeze=False)
for a, b in zip(axes[0], range(len(idx))):
    img = batch["rgb"][b].permute(1, 2, 0).numpy()
    a.imshow(img); a.axis("off")
    Kb = batch["intrinsics"][b].numpy()
    draw_motion(a, real[b], Kb, model.js.name, (0.2, 0.9, 0.3), lw=2)
    for k in range(K_SAMPLES):
        draw_motion(a, fake[b, k], Kb, model.js.name, colours[k], skeleton=(k == 0))
    a.set_xlim(0, img.shape[1]); a.set_ylim(img.shape[0], 0)
fig.suptitle(f"{scene}: ground truth (green) and {K_SAMPLES} samples per start pose")
plt.show()"""),
    ("md", "## How far apart are the samples? (trajectory std over time, Fig. 7)"),
    ("code", """from sgm.metrics.diversity import trajectory_std_over_time
curves = np.stack([trajectory_std_over_time(out["traj"][b]).numpy() for b in range(len(idx))])
plt.plot(np.arange(curves.shape[1]) / model.fps, curves.mean(0))
plt.xlabel("time (s)"); plt.ylabel("std over samples (m)"); plt.show()
print("mean std (m):", float(curves.mean()))"""),
]

RESULTS = [
    ("md", """# A sweep's results: the ablation table, Optuna's plots, and the runs' curves

Reads a sweep folder written by `sgm-sweep` (default: the Table 1 CPU protocol's) and its offline
wandb runs. Set `SGM_SWEEP_DIR` and `SGM_SWEEP_FILE` for another sweep."""),
    ("code", """import os
from pathlib import Path
import optuna
import matplotlib.pyplot as plt
from sgm.sweep import load_sweep
from sgm.sweep.driver import make_storage
from sgm.sweep.report import collect, group_rows, markdown
from sgm.wandb_offline import find_runs, read_run
from IPython.display import Markdown, display

SWEEP_FILE = Path(os.environ.get("SGM_SWEEP_FILE", "../sweeps/ablation_table1.yaml"))
SWEEP_DIR = os.environ.get("SGM_SWEEP_DIR")
sweep = load_sweep(SWEEP_FILE, [f"dir={SWEEP_DIR}"] if SWEEP_DIR else [])
study = optuna.load_study(study_name=sweep.name, storage=make_storage(sweep.storage))
records = collect(study)
print(len(records), "completed trials of", len(study.trials))"""),
    ("code", """group_by = list(sweep.report.get("group_by") or [k for k in (sweep.grid or {}) if k != "seed"])
split = sweep.metric.split("/")[0]
display(Markdown(markdown(group_rows(records, group_by, split))))"""),
    ("code", """import warnings
from optuna.visualization import matplotlib as ovm
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ovm.plot_optimization_history(study)
plt.show()"""),
    ("md", "## Training curves from the offline wandb runs (no server needed)"),
    ("code", """fig, ax = plt.subplots(1, 2, figsize=(12, 4))
for path in find_runs(sweep.dir):
    run = read_run(path)
    for a, key in zip(ax, ("val/stat_gap", "train/wdist")):
        s = run.series(key)
        if s:
            a.plot([x for x, _ in s], [y for _, y in s], label=run.name)
for a, key in zip(ax, ("val/stat_gap", "train/wdist")):
    a.set_title(key); a.set_xlabel("optimizer step")
ax[0].set_yscale("log"); ax[0].legend(fontsize=6)
plt.show()"""),
]


def build(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src)
                for kind, src in cells]
    for i, c in enumerate(nb.cells):  # stable ids keep the diffs quiet
        c["id"] = f"cell-{i}"
    return nb


def main(out: Path = HERE) -> None:
    for name, cells in (("explore_data", EXPLORE), ("samples", SAMPLES), ("results", RESULTS)):
        nbformat.write(build(cells), Path(out) / f"{name}.ipynb")


if __name__ == "__main__":
    import sys

    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
