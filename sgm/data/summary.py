"""A processed dataset at a glance: counts per split, window counts, speeds, a contact sheet.

``write_summary(root)`` writes ``<root>/summary.json`` and ``<root>/contact_sheet.png``
(each scene view with ground-truth root trajectories and a few skeletons drawn on it).
"""

from __future__ import annotations

import hashlib
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sgm.data.format import ACTIONS, SPLITS, load_sequence
from sgm.data.io import read_index
from sgm.data.windows import WindowSpec, sequence_path, valid_window_starts
from sgm.geometry import project
from sgm.skeleton import get_joint_set


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {}
    q = np.percentile(x, [5, 50, 95])
    return {"mean": float(x.mean()), "p05": float(q[0]), "p50": float(q[1]), "p95": float(q[2]),
            "max": float(x.max())}


def data_fingerprint(root: str | Path) -> str:
    """SHA-256 (first 16 hex digits) of ``index.json`` and every sequence file it lists, in index
    order: two roots with the same fingerprint hold the same data byte for byte. Builds of one
    seed agree on one machine (tests/test_synth.py); across CPUs the procedural build can differ,
    which this makes visible in summary.json and in every sgm-eval results.json."""
    root = Path(root)
    index = read_index(root)
    h = hashlib.sha256((root / "index.json").read_bytes())
    for e in index["sequences"]:
        with open(sequence_path(root, e), "rb") as f:
            for block in iter(lambda: f.read(1 << 22), b""):
                h.update(block)
    return h.hexdigest()[:16]


def summarize(root: str | Path, spec: WindowSpec = WindowSpec()) -> dict[str, Any]:
    root = Path(root)
    index = read_index(root)
    out: dict[str, Any] = {"source": index["source"], "fingerprint": data_fingerprint(root),
                           "window": {"length": spec.length, "step": spec.step}, "splits": {}}
    for split in SPLITS:
        entries = [e for e in index["sequences"] if e["split"] == split]
        if not entries:
            continue
        frames = windows = 0
        skips: Counter = Counter()
        speeds, walk_speeds, actions = [], [], Counter()
        scenes, images = set(), set()
        for e in entries:
            seq = load_sequence(sequence_path(root, e), images=False)
            depth = np.load(sequence_path(root, e), allow_pickle=False)["depth"]
            img = depth.shape[1:]
            images.update(hashlib.sha1(d.tobytes()).hexdigest() for d in depth)  # one per distinct view
            starts, sk = valid_window_starts(seq, spec, image_size=tuple(img))
            windows += len(starts)
            skips.update(sk)
            frames += seq.num_frames
            scenes.add(seq.scene_id)
            r = get_joint_set(seq.joint_set).root
            v = np.linalg.norm(np.diff(seq.joints_world[:, r, :2], axis=0), axis=1) * seq.fps
            speeds.append(v)
            if seq.actions is not None:
                actions.update(ACTIONS[a] for a in seq.actions)
                walk_speeds.append(v[seq.actions[1:] == ACTIONS.index("walk")])
        s = np.concatenate(speeds)
        ws = np.concatenate(walk_speeds) if walk_speeds else np.zeros(0)
        total_actions = sum(actions.values())
        out["splits"][split] = {
            "sequences": len(entries), "scenes": len(scenes), "condition_images": len(images), "frames": frames,
            "hours": frames / entries[0]["fps"] / 3600.0, "windows": windows,
            "skipped_windows": dict(skips),
            "root_speed_m_s": _percentiles(s), "walking_speed_m_s": _percentiles(ws),
            "action_fraction": {a: actions[a] / total_actions for a in ACTIONS if total_actions},
        }
    return out


def contact_sheet(root: str | Path, path: str | Path, max_tiles: int = 16, per_tile: int = 3) -> Path:
    """One tile per (scene, view): the condition image, root trajectories (one colour per
    sequence, a dot at the start) and skeletons every 3 s of the first sequence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    index = read_index(root)
    groups: dict[str, list[dict]] = defaultdict(list)
    for e in index["sequences"]:
        seq_key = e["name"].rsplit("_", 2)[0] if index["source"] == "synth" else e["scene_id"]
        groups[seq_key].append(e)
    keys = sorted(groups)[:max_tiles]
    cols = min(4, len(keys))
    rows = int(np.ceil(len(keys) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.5 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    colours = plt.cm.tab10(np.arange(10))
    for ax, key in zip(axes.ravel(), keys):
        entries = groups[key][:per_tile]
        for k, e in enumerate(entries):
            seq = load_sequence(sequence_path(root, e))
            if k == 0:
                ax.imshow(seq.rgb[0])
                ax.set_title(f"{key} ({seq.split})", fontsize=7)
            js = get_joint_set(seq.joint_set)
            cam = seq.joints_cam()
            ok = cam[:, js.root, 2] > 0.1
            uv = project(seq.intrinsics, np.where(ok[:, None, None], cam, 1.0))
            ax.plot(uv[ok, js.root, 0], uv[ok, js.root, 1], lw=1.0, color=colours[k % 10])
            ax.plot(*uv[0, js.root], "o", ms=3, color=colours[k % 10])
            if k == 0:
                for t in range(0, seq.num_frames, int(3 * seq.fps))[:8]:
                    if not ok[t]:
                        continue
                    for a, b in js.bones:
                        ax.plot(uv[t, [a, b], 0], uv[t, [a, b], 1], lw=0.6, color="white")
        h, w = seq.image_size
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
    fig.tight_layout()
    from sgm.atomic import save_figure

    path = save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def write_summary(root: str | Path, spec: WindowSpec = WindowSpec()) -> dict[str, Any]:
    root = Path(root)
    summary = summarize(root, spec)
    contact_sheet(root, root / "contact_sheet.png")
    summary["contact_sheet"] = "contact_sheet.png"
    from sgm.atomic import write_json

    write_json(root / "summary.json", summary, indent=1)
    return summary
