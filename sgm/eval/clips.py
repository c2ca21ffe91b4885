"""The same test conditions for several checkpoints and the ground truth, and their clips.

``sample_conditions`` picks ``n`` windows of a split (seeded), samples one motion per window
from every model (its own crop size as input, the same seed for all) and keeps the real motion;
``render_clips`` draws each motion as a GIF over a common, larger crop of the condition image
(``sgm.viz.motion_clip``). The user study (``sgm.study``) and the HTML report
(``sgm.eval.html``) both use them, so a page shows exactly what raters see.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.io import read_index
from sgm.data.windows import WindowSpec, check_root
from sgm.metrics.protocol import pick_windows

#: The name under which the real motions appear (the paper's "GT").
GT = "GT"


@dataclass
class Conditions:
    """``n`` windows of one split: their images at ``render_size`` px, the crop intrinsics,
    the real motion and one motion per method, all (T, J, 3) camera-frame metres."""

    split: str
    joint_set: str
    fps: float
    windows: list[dict[str, Any]]          # per window: index, sequence, start frame, scene
    rgb: np.ndarray                        # (n, 3, S, S)
    intrinsics: np.ndarray                 # (n, 3, 3)
    motions: dict[str, np.ndarray] = field(default_factory=dict)  # method -> (n, T, J, 3)


def _one_of(values: set, what: str, ckpts: list[str]):
    if len(values) != 1:
        raise ValueError(f"ckpts={ckpts}: the checkpoints differ in {what} ({sorted(values)}); "
                         f"the same conditions need the same {what}")
    return next(iter(values))


@torch.no_grad()
def sample_conditions(ckpts: list[str], names: list[str], data_root: str | Path, split: str = "test", n: int = 8,
                      seed: int = 0, window_step: int = 5, crop_px: int | None = None, render_size: int = 128,
                      include_gt: bool = True, progress: Callable | None = None) -> Conditions:
    """Load every checkpoint, pick ``n`` windows of ``split`` and sample each model once per window."""
    from sgm.eval import load_model
    from sgm.training.module import absolute, real_motion

    ckpts, names = [str(c) for c in ckpts], [str(x) for x in names]
    if len(ckpts) != len(names):
        raise ValueError(f"names={names} must name each of the {len(ckpts)} ckpts")
    if len(set(names)) != len(names) or (include_gt and GT in names):
        raise ValueError(f"names={names} must be distinct (and not {GT!r}, the ground truth's name)")
    if n < 1:
        raise ValueError(f"n={n} must be at least 1")
    root = check_root(str(data_root))
    models = [load_model(c) for c in ckpts]
    js = _one_of({m.js.name for m in models}, "joint set", ckpts) if models else None
    data_js = {e["joint_set"] for e in read_index(root)["sequences"]}
    if js is not None and data_js != {js}:
        raise ValueError(f"the ckpts were trained on {js} motions but data.root={root} holds {', '.join(sorted(data_js))}")
    length = _one_of({int(m.hparams.window_length) for m in models}, "window length", ckpts) if models else 65
    fps = float(models[0].fps) if models else 30.0
    render = WindowDataset(root, split, WindowSpec(length, int(window_step), crop_px, int(render_size)))
    if n > len(render):
        raise ValueError(f"n={n}: split {split!r} of {root} has only {len(render)} windows")
    idx = pick_windows(len(render), n, torch.Generator().manual_seed(int(seed)))
    items = collate_windows([render[i] for i in idx])
    cond = Conditions(split=split, joint_set=js or render.joint_set, fps=fps,
                      windows=[{"index": i, "sequence": render.sequence_name(i), "start_frame": render.window(i)[1],
                                "scene": render.scene_name(i)} for i in idx],
                      rgb=items["rgb"].float().numpy(), intrinsics=items["intrinsics"].float().numpy())
    if include_gt:
        cond.motions[GT] = absolute(real_motion(items), items["start_root"]).float().numpy()
    for name, model in zip(names, models):
        ds = WindowDataset(None, split, WindowSpec(length, int(window_step), crop_px, int(model.hparams.crop_size)),
                           sequences=render.sequences, scene_names=render.scene_names)
        batch = collate_windows([ds[i] for i in idx])
        cond.motions[name] = model.sample(batch, 1, seed=int(seed))["motion"][:, 0].float().numpy()
        if progress is not None:
            progress(name)
    return cond


def render_clips(cond: Conditions, out_dir: Path, file_name: Callable[[str, int], str], scale: int = 2,
                 frame_step: int = 2, progress: Callable | None = None) -> dict[tuple[str, int], Path]:
    """One GIF per (method, window) named ``file_name(method, window)`` in ``out_dir``."""
    from sgm.viz import motion_clip

    out: dict[tuple[str, int], Path] = {}
    for method, motions in cond.motions.items():
        for w in range(len(cond.windows)):
            out[(method, w)] = motion_clip(cond.rgb[w], cond.intrinsics[w], motions[w], cond.joint_set,
                                           out_dir / file_name(method, w), scale=scale, frame_step=frame_step,
                                           motion_fps=cond.fps)
            if progress is not None:
                progress()
    return out


def scene_png(rgb: np.ndarray, path: Path, scale: int = 2) -> Path:
    """The condition image alone (3, S, S) in [0, 1], enlarged ``scale`` times, as PNG."""
    from PIL import Image

    img = (np.clip(np.transpose(rgb, (1, 2, 0)), 0, 1) * 255).astype(np.uint8)
    S = img.shape[0]
    from sgm.atomic import save_image

    return save_image(Image.fromarray(img).resize((S * scale, S * scale), Image.NEAREST), path)
