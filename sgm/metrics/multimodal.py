"""Diversity of *real* futures (multimodal ground truth, after DLow's multimodal ADE).

For a test window i, its set of real futures is its own future plus the futures of the other
windows j of the same split that start in a similar state:

* same scene (``scene_id``; with ``same_view=True`` also the same camera: equal ``world2cam`` at
  the start frames), and not overlapping window i in time in the same sequence
  (``exclude_overlapping``: a window 5 frames later is the same motion, not another mode);
* start root within ``start_radius_m`` (0.5 m) of window i's, in the world frame;
* initial root-relative pose within ``pose_threshold_m`` (0.1 m) of window i's: the mean over
  joints of the per-joint distance, in the world frame (so the facing direction matters).

Each future (frames 1..L-1 of window j) is translated so that its start root coincides with
window i's and expressed in window i's camera frame — the convention of the generated APD
(``sgm.metrics.diversity.apd`` over the K absolute camera-frame motions of one window, which
all start at the condition's root). The window's value is the APD (mean L2 distance between the
flattened (T, J, 3) motions over all pairs) of that set; the split's value is the mean over the
windows that have >= 2 futures, reported with that count. Sets larger than ``max_futures`` are
subsampled (seeded, window i always kept).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from sgm.skeleton import get_joint_set

__all__ = ["pairwise_apd", "window_states", "multimodal_sets", "multimodal_gt_apd"]


def pairwise_apd(x) -> float:
    """Mean pairwise L2 distance of the rows of x (K, ...) flattened (= ``diversity.apd``),
    via a float64 Gram matrix of the centred rows; 0 for K < 2."""
    a = np.asarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
    K = a.shape[0]
    if K < 2:
        return 0.0
    a = a.reshape(K, -1)
    a = a - a.mean(axis=0, keepdims=True)
    g = a @ a.T
    sq = np.diag(g)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * g, 0.0)
    i, j = np.triu_indices(K, 1)
    return float(np.sqrt(d2[i, j]).mean())


def window_states(dataset) -> dict[str, np.ndarray]:
    """World-frame start state of every window of a ``WindowDataset``: ``seq`` (W,), ``start``
    (W,), ``scene`` (W,) scene codes, ``root`` (W, 3) start root, ``pose`` (W, J, 3) start pose
    minus root."""
    js = get_joint_set(dataset.joint_set)
    idx = np.asarray(dataset.index, dtype=np.int64)
    roots, poses = np.zeros((len(idx), 3)), np.zeros((len(idx), js.num_joints, 3))
    for s in np.unique(idx[:, 0]):
        rows = np.flatnonzero(idx[:, 0] == s)
        j = np.asarray(dataset.sequences[s].joints_world[idx[rows, 1]], dtype=np.float64)
        roots[rows] = j[:, js.root]
        poses[rows] = j - j[:, js.root][:, None]
    scenes = {n: k for k, n in enumerate(sorted({q.scene_id for q in dataset.sequences}))}
    scene = np.array([scenes[dataset.sequences[s].scene_id] for s in idx[:, 0]], dtype=np.int64)
    return {"seq": idx[:, 0], "start": idx[:, 1], "scene": scene, "root": roots, "pose": poses}


def multimodal_sets(dataset, windows: Sequence[int], start_radius_m: float = 0.5, pose_threshold_m: float = 0.1,
                    exclude_overlapping: bool = True, same_view: bool = False, states: dict | None = None
                    ) -> list[np.ndarray]:
    """For every window i in ``windows``: the window indices of its set of real futures (i first,
    then the matches in index order)."""
    st = window_states(dataset) if states is None else states
    L = dataset.spec.length
    out = []
    for i in (int(w) for w in windows):
        cand = np.flatnonzero(st["scene"] == st["scene"][i])
        cand = cand[cand != i]
        ok = np.linalg.norm(st["root"][cand] - st["root"][i], axis=1) < start_radius_m
        cand = cand[ok]
        ok = np.linalg.norm(st["pose"][cand] - st["pose"][i], axis=-1).mean(axis=1) < pose_threshold_m
        cand = cand[ok]
        if exclude_overlapping:
            same = st["seq"][cand] == st["seq"][i]
            cand = cand[~(same & (np.abs(st["start"][cand] - st["start"][i]) < L))]
        if same_view and len(cand):
            Wi = dataset.sequences[st["seq"][i]].world2cam_at(int(st["start"][i]))
            keep = [np.allclose(dataset.sequences[st["seq"][j]].world2cam_at(int(st["start"][j])), Wi, atol=1e-6)
                    for j in cand]
            cand = cand[np.asarray(keep, dtype=bool)]
        out.append(np.concatenate([[i], cand]).astype(np.int64))
    return out


def _futures(dataset, i: int, members: np.ndarray) -> np.ndarray:
    """(m, L-1, J, 3) futures of the member windows, translated to window i's start root, in
    window i's camera frame."""
    js = get_joint_set(dataset.joint_set)
    L = dataset.spec.length
    si, ti = dataset.window(i)
    W = np.asarray(dataset.sequences[si].world2cam_at(ti), dtype=np.float64)
    r_i = np.asarray(dataset.sequences[si].joints_world[ti, js.root], dtype=np.float64)
    out = []
    for j in members:
        sj, tj = dataset.window(int(j))
        jw = np.asarray(dataset.sequences[sj].joints_world[tj:tj + L], dtype=np.float64)
        f = jw[1:] - jw[0, js.root] + r_i
        out.append(f @ W[:3, :3].T + W[:3, 3])
    return np.stack(out)


def multimodal_gt_apd(dataset, windows: Sequence[int], start_radius_m: float = 0.5, pose_threshold_m: float = 0.1,
                      exclude_overlapping: bool = True, same_view: bool = False, max_futures: int = 64,
                      seed: int = 0) -> dict[str, Any]:
    """APD of the real futures of each window (module docstring), averaged over the windows with
    >= 2 futures: ``{"apd": float or None, "windows_used", "windows", "mean_futures",
    "per_window": [APD or None per window]}``."""
    sets = multimodal_sets(dataset, windows, start_radius_m, pose_threshold_m, exclude_overlapping, same_view)
    vals: list[float | None] = []
    sizes = []
    for i, members in zip(windows, sets):
        if len(members) < 2:
            vals.append(None)
            continue
        sizes.append(len(members))
        if len(members) > max_futures:
            rng = np.random.default_rng([int(seed), int(i)])
            members = np.concatenate([members[:1], rng.choice(members[1:], max_futures - 1, replace=False)])
        vals.append(pairwise_apd(_futures(dataset, int(i), members)))
    used = [v for v in vals if v is not None]
    return {"apd": float(np.mean(used)) if used else None, "windows_used": len(used), "windows": len(vals),
            "mean_futures": float(np.mean(sizes)) if sizes else 0.0, "per_window": vals,
            "settings": {"start_radius_m": start_radius_m, "pose_threshold_m": pose_threshold_m,
                         "exclude_overlapping": bool(exclude_overlapping), "same_view": bool(same_view),
                         "max_futures": int(max_futures)}}
