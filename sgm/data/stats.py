"""Normalisation statistics of the training windows, stored as ``<root>/stats.json``.

Statistics are taken over the *windows* of the training split (so frames shared by overlapping
windows count once per window, as the model sees them), each window in the camera frame of its
condition frame (``sgm.data.windows``). Accumulation is float64 with a pairwise (Chan et al.)
merge of per-batch moments; standard deviations are population (ddof = 0) values.

Keys of the stats dict (arrays are numpy float64 in memory, lists in the JSON file):
  version, split, joint_set, fps (the common fps; None when the split mixes frame rates),
  window {length, step}, num_sequences, num_windows, num_frames (= windows * length),
  skipped {reason: count},
  velocity_mean / velocity_std (3,): per-frame root displacement (traj diffs), metres/frame;
  pose_mean / pose_std (J, 3): root-relative joint coordinates (the root row is 0 / 0: clamp
  the std before dividing by it);
  speed_mean / speed_std: root speed |traj diff| * fps, metres/second (each sequence's own fps);
  bones (B, 2) int and bone_lengths (B,): mean bone lengths over all window frames, metres.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any, Sequence as TypingSequence

import numpy as np

from sgm.data.format import DataFormatError, Sequence, load_sequence
from sgm.data.windows import (
    WindowSpec,
    build_window_index,
    check_root,
    format_skips,
    sequence_path,
    window_motion,
)
from sgm.skeleton import JointSet, get_joint_set

STATS_NAME = "stats.json"
STATS_VERSION = 1
_ARRAY_KEYS = ("velocity_mean", "velocity_std", "pose_mean", "pose_std", "bone_lengths")
_CHUNK = 256  # windows per accumulation batch (bounds memory for long sequences)


class _Moments:
    """Running count / mean / sum of squared deviations over axis 0, merged batch-wise."""

    def __init__(self, shape: tuple[int, ...]):
        self.n = 0
        self.mean = np.zeros(shape, dtype=np.float64)
        self.m2 = np.zeros(shape, dtype=np.float64)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        nb = x.shape[0]
        if nb == 0:
            return
        mb = x.mean(axis=0)
        m2b = ((x - mb) ** 2).sum(axis=0)
        n = self.n + nb
        d = mb - self.mean
        self.mean = self.mean + d * (nb / n)
        self.m2 = self.m2 + m2b + d * d * (self.n * nb / n)
        self.n = n

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.m2 / max(self.n, 1))


def npz_array_shape(path: str | os.PathLike, key: str) -> tuple[int, ...]:
    """Shape of array ``key`` stored in an ``.npz`` without reading its data."""
    with zipfile.ZipFile(path) as zf:
        with zf.open(f"{key}.npy") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, _ = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, _, _ = np.lib.format.read_array_header_2_0(f)
            else:  # unusual header version: read the array itself
                with np.load(path, allow_pickle=False) as z:
                    return tuple(z[key].shape)
    return tuple(int(s) for s in shape)


def load_motion_only(root: Path, split: str) -> tuple[list[Sequence], list[tuple[int, int]]]:
    """Sequences of a split without their images, and each one's (H, W) image size."""
    from sgm.data.root import DataRoot

    entries = DataRoot.open(root).entries(split)
    seqs, sizes = [], []
    for e in entries:
        path = sequence_path(root, e)
        seq = load_sequence(path, images=False)
        try:
            shape = npz_array_shape(path, "rgb")
        except (KeyError, zipfile.BadZipFile, ValueError, OSError) as err:
            raise DataFormatError(path, "rgb", f"unreadable header ({err})") from None
        seqs.append(seq)
        sizes.append((int(shape[1]), int(shape[2])))
    return seqs, sizes


def single_joint_set(seqs: TypingSequence[Sequence], where: str, split: str) -> JointSet:
    """The one joint set of a split's sequences; ValueError when there are none or several."""
    if not seqs:
        raise ValueError(f"{where}: split {split!r} has no sequences")
    names = sorted({s.joint_set for s in seqs})
    if len(names) != 1:
        raise ValueError(f"{where}: split {split!r} mixes joint sets {names}")
    return get_joint_set(names[0])


def compute_stats(root: str | os.PathLike | None, spec: WindowSpec = WindowSpec(),
                  sequences: TypingSequence[Sequence] | None = None, split: str = "train") -> dict[str, Any]:
    """Statistics of the ``split`` (default training) windows of the processed dataset at ``root``.

    ``sequences`` (already loaded, with images) may be passed instead of reading them from
    ``root``; they are then used as they are.
    """
    where = "<given sequences>" if root is None else str(root)
    if sequences is None:
        if root is None:
            raise ValueError("compute_stats needs a root or sequences")
        root = check_root(root)
        seqs, sizes = load_motion_only(root, split)
    else:
        seqs, sizes = list(sequences), None
    js = single_joint_set(seqs, where, split)
    J = js.num_joints
    index, skipped = build_window_index(seqs, spec, sizes)
    if len(index) == 0:
        raise ValueError(f"{where}: split {split!r} has no valid windows of {spec.length} frames "
                         f"(step {spec.step}) in {len(seqs)} sequences; skipped: {format_skips(skipped)}")
    vel, pose, speed = _Moments((3,)), _Moments((J, 3)), _Moments(())
    bones = js.bones
    bone_sum = np.zeros(len(bones), dtype=np.float64)
    bone_n = 0
    for i, seq in enumerate(seqs):
        starts = index[index[:, 0] == i, 1]
        for c in range(0, len(starts), _CHUNK):
            _, traj, poses = window_motion(seq, starts[c:c + _CHUNK], spec.length)
            d = np.diff(traj, axis=1).reshape(-1, 3)  # (n * (L-1), 3)
            vel.update(d)
            speed.update(np.linalg.norm(d, axis=-1) * float(seq.fps))
            p = poses.reshape(-1, J, 3)
            pose.update(p)
            bone_sum += js.bone_lengths(p).sum(axis=0)
            bone_n += p.shape[0]
    fps_set = sorted({float(s.fps) for s in seqs})
    return {
        "version": STATS_VERSION,
        "split": split,
        "joint_set": js.name,
        "fps": fps_set[0] if len(fps_set) == 1 else None,
        "window": {"length": int(spec.length), "step": int(spec.step)},
        "num_sequences": len(seqs),
        "num_windows": int(len(index)),
        "num_frames": int(len(index) * spec.length),
        "skipped": dict(skipped),
        "velocity_mean": vel.mean, "velocity_std": vel.std,
        "pose_mean": pose.mean, "pose_std": pose.std,
        "speed_mean": float(speed.mean), "speed_std": float(speed.std),
        "bones": bones.astype(np.int64),
        "bone_lengths": bone_sum / max(bone_n, 1),
    }


def _to_json(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {k: _to_json(x) for k, x in v.items()}
    return v


def _digest(content: dict[str, Any]) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def save_stats(root: str | os.PathLike, stats: dict[str, Any]) -> Path:
    """Write ``<root>/stats.json`` atomically (temp file in the same folder + rename), with the
    SHA-256 of its content inside (``sha256``). A root that is not writable (a shared, read-only
    dataset) gets it in its cache folder instead (``sgm.atomic.writable_folder``, logged)."""
    from sgm.atomic import writable_folder, write_json

    content = _to_json({k: v for k, v in stats.items() if k != "sha256"})
    folder = writable_folder(Path(root), "the normalisation statistics (stats.json)")
    return write_json(folder / STATS_NAME, {**content, "sha256": _digest(content)}, indent=1, sort_keys=True)


def stats_path(root: str | os.PathLike) -> Path:
    """Where ``stats.json`` of ``root`` is: in the root, else in its cache folder (read-only roots)."""
    from sgm.atomic import cache_candidates

    cands = [c / STATS_NAME for c in cache_candidates(Path(root))]
    return next((c for c in cands if c.is_file()), cands[0])


def load_stats(root: str | os.PathLike) -> dict[str, Any]:
    """Read ``<root>/stats.json`` (arrays back as numpy float64, ``bones`` as int64); its content
    is checked against the SHA-256 written inside (DataFormatError naming the file on a mismatch)."""
    path = stats_path(root)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist (compute it with sgm.data.stats.compute_stats)")
    try:
        stats = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataFormatError(path, None, f"not valid JSON ({e})") from None
    if not isinstance(stats, dict):
        raise DataFormatError(path, None, "not a JSON object")
    digest = stats.pop("sha256", None)
    if digest is not None and digest != _digest(stats):
        raise DataFormatError(path, "sha256", "the content does not match its SHA-256: the file changed after it "
                                              "was written")
    for k in _ARRAY_KEYS:
        if k not in stats:
            raise DataFormatError(path, k, "missing")
        stats[k] = np.asarray(stats[k], dtype=np.float64)
    if "bones" in stats:
        stats["bones"] = np.asarray(stats["bones"], dtype=np.int64).reshape(-1, 2)
    return stats


def stats_match(stats: dict[str, Any], spec: WindowSpec, joint_set: str | None = None) -> bool:
    """Whether stored stats were computed for this window length/step (and joint set)."""
    w = stats.get("window", {})
    ok = w.get("length") == spec.length and w.get("step") == spec.step and stats.get("version") == STATS_VERSION
    return bool(ok and (joint_set is None or stats.get("joint_set") == joint_set))
