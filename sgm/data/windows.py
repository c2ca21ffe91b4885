"""Training windows cut from canonical sequences, with the scene crop centred on the start point.

A window is ``spec.length`` consecutive frames ``[s, s + length)``; frame ``s`` is the condition
(its image and its pose), the other ``length - 1`` frames are generated (paper sec. 4.1: 65
frames, step 5). All motion of a window is expressed in the camera frame of the condition image,
i.e. with ``world2cam_at(s)`` for every frame of the window, even when the camera moves.

The scene crop (paper sec. 3: "we fix the start point of R at the image center, since we can
always crop the image around the start point") is a square of ``crop_px`` source pixels whose
integer origin ``(u0, v0)`` is chosen so that the projected start root lies within half a
source pixel of the crop centre; it is then resized to ``crop_size`` pixels. Pixel ``(i, j)``
covers ``[j, j+1) x [i, i+1)`` (``sgm.geometry.pixel_centres``) and resizing is centre-aligned
(``align_corners=False``), so a source pixel coordinate ``u`` lands at
``(u - u0) * crop_size / crop_px`` in the crop, which is exactly what
``crop_intrinsics(K, u0, v0, crop_size / crop_px)`` projects to.

- RGB: bilinear with antialiasing (torch, uint8 path), zero outside the source image.
- Depth: nearest sample at the centre of each output pixel (``nearest-exact``: source index
  ``floor((i + 0.5) * crop_px / crop_size)``), so foreground and background depths are never
  blended; 0 outside the source image and where the source has no measurement.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence as TypingSequence

import numpy as np
import torch
import torch.nn.functional as F

from sgm.data.format import Sequence
from sgm.geometry import crop_intrinsics, project, transform_points
from sgm.skeleton import get_joint_set

#: Minimum camera-frame depth (metres) of the start root for a usable window.
MIN_START_DEPTH = 0.3

#: Reasons a window (or, for ``short_sequence``, a whole sequence) is skipped.
#: ``no_image``: no condition image stored for the start frame; ``behind_camera``: start root
#: z <= MIN_START_DEPTH; ``out_of_image``: the start root projects outside the image;
#: ``short_sequence``: counts *sequences* shorter than one window (they have no candidates).
SKIP_REASONS = ("no_image", "behind_camera", "out_of_image", "short_sequence")


@dataclass(frozen=True)
class WindowSpec:
    """How windows are cut.

    length: frames per window (frame 0 = condition, ``length - 1`` generated frames).
    step: stride between window starts.
    crop_px: side of the square source crop in source pixels (None = the image height).
    crop_size: side of the square output crop in pixels.
    """

    length: int = 65
    step: int = 5
    crop_px: int | None = None
    crop_size: int = 128

    def __post_init__(self) -> None:
        if int(self.length) < 2:
            raise ValueError(f"WindowSpec.length must be >= 2 (condition + generated frames), got {self.length}")
        if int(self.step) < 1:
            raise ValueError(f"WindowSpec.step must be >= 1, got {self.step}")
        if self.crop_px is not None and int(self.crop_px) < 1:
            raise ValueError(f"WindowSpec.crop_px must be >= 1 or None, got {self.crop_px}")
        if int(self.crop_size) < 1:
            raise ValueError(f"WindowSpec.crop_size must be >= 1, got {self.crop_size}")

    @property
    def num_generated(self) -> int:
        return self.length - 1

    def source_crop(self, image_height: int) -> int:
        """Side of the source crop in pixels for an image of the given height."""
        return int(self.crop_px) if self.crop_px is not None else int(image_height)


# ---- index files -----------------------------------------------------------------------------
def check_root(root: str | os.PathLike) -> Path:
    """Return ``root`` as a Path; FileNotFoundError (one line) when it is not a folder."""
    p = Path(root)
    if not p.is_dir():
        raise FileNotFoundError(f"processed dataset root {p} does not exist (build it with sgm-data first)")
    return p


def split_entries(index: dict[str, Any], split: str) -> list[dict[str, Any]]:
    """Index entries of one split, in index order (sorted by name)."""
    return [e for e in index["sequences"] if e.get("split") == split]


def sequence_path(root: str | os.PathLike, entry: dict[str, Any]) -> Path:
    """Path of an index entry's ``.npz``: ``entry['file']`` relative to the root, or to
    ``<root>/sequences`` (both spellings are accepted)."""
    root = Path(root)
    p = root / entry["file"]
    if p.is_file():
        return p
    alt = root / "sequences" / entry["file"]
    return alt if alt.is_file() else p


# ---- window validity -------------------------------------------------------------------------
def window_starts(num_frames: int, spec: WindowSpec) -> np.ndarray:
    """Candidate start frames: 0, step, 2 step, ... while the window fits."""
    return np.arange(0, int(num_frames) - spec.length + 1, spec.step, dtype=np.int64)


def _world2cam_at_frames(seq: Sequence, frames: np.ndarray) -> np.ndarray:
    W = np.asarray(seq.world2cam, dtype=np.float64)
    return W if W.ndim == 2 else W[frames]


def valid_window_starts(seq: Sequence, spec: WindowSpec, image_size: tuple[int, int] | None = None
                        ) -> tuple[np.ndarray, dict[str, int]]:
    """Valid start frames of one sequence and the skip counts by reason.

    ``image_size`` (H, W) overrides ``seq.image_size`` (for sequences loaded without images).
    """
    counts = {r: 0 for r in SKIP_REASONS}
    starts = window_starts(seq.num_frames, spec)
    if starts.size == 0:
        counts["short_sequence"] = 1
        return starts, counts
    H, W = seq.image_size if image_size is None else image_size
    if seq.static_image:
        has_img = np.ones(starts.shape, dtype=bool)
    else:
        has_img = np.isin(starts, seq.image_frames)
    root = get_joint_set(seq.joint_set).root
    X = transform_points(_world2cam_at_frames(seq, starts),
                         np.asarray(seq.joints_world[starts, root], dtype=np.float64))
    in_front = X[:, 2] > MIN_START_DEPTH
    uv = np.full((starts.size, 2), -1.0)
    uv[in_front] = project(seq.intrinsics, X[in_front])
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    counts["no_image"] = int((~has_img).sum())
    counts["behind_camera"] = int((has_img & ~in_front).sum())
    counts["out_of_image"] = int((has_img & in_front & ~inside).sum())
    return starts[has_img & in_front & inside], counts


def build_window_index(sequences: TypingSequence[Sequence], spec: WindowSpec,
                       image_sizes: TypingSequence[tuple[int, int]] | None = None
                       ) -> tuple[np.ndarray, dict[str, int]]:
    """All valid windows of ``sequences``: an (N, 2) int64 array of (sequence index, start frame)
    and the skip counts by reason (see SKIP_REASONS)."""
    rows = []
    total = {r: 0 for r in SKIP_REASONS}
    for i, seq in enumerate(sequences):
        starts, counts = valid_window_starts(seq, spec, None if image_sizes is None else image_sizes[i])
        for k, v in counts.items():
            total[k] += v
        rows.append(np.stack([np.full(starts.shape, i, dtype=np.int64), starts], axis=1))
    index = np.concatenate(rows, axis=0) if rows else np.zeros((0, 2), dtype=np.int64)
    return index, total


def format_skips(skipped: dict[str, int]) -> str:
    parts = [f"{k}={v}" for k, v in skipped.items() if v]
    return ", ".join(parts) if parts else "none"


# ---- motion ----------------------------------------------------------------------------------
def window_motion(seq: Sequence, starts: Iterable[int] | np.ndarray, length: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame motion of windows (float64), each in the camera of its start frame.

    Returns ``start_root`` (N, 3), ``traj`` (N, L, 3) root positions minus the start root, and
    ``poses`` (N, L, J, 3) root-relative joints (the root row is exactly 0).
    """
    starts = np.asarray(starts, dtype=np.int64).reshape(-1)
    if starts.size and (starts.min() < 0 or starts.max() + length > seq.num_frames):
        raise ValueError(f"{seq.name}: window [{starts.min()}, {starts.max() + length}) "
                         f"does not fit in {seq.num_frames} frames")
    root = get_joint_set(seq.joint_set).root
    frames = starts[:, None] + np.arange(length)[None, :]  # (N, L)
    Wm = _world2cam_at_frames(seq, starts)
    if Wm.ndim == 3:
        Wm = Wm[:, None, None]  # (N, 1, 1, 4, 4) broadcast over frames and joints
    X = transform_points(Wm, np.asarray(seq.joints_world[frames], dtype=np.float64))  # (N, L, J, 3)
    roots = X[:, :, root]  # (N, L, 3)
    start_root = roots[:, 0].copy()
    traj = roots - start_root[:, None]
    poses = X - roots[:, :, None]
    return start_root, traj, poses


# ---- image crops -----------------------------------------------------------------------------
def crop_origin(uv: np.ndarray, crop_px: int) -> tuple[int, int]:
    """Integer top-left corner of the crop whose centre is nearest to pixel coordinate ``uv``
    (round half up, so the centre lies within 0.5 px of ``uv``)."""
    u0 = int(np.floor(float(uv[0]) - crop_px / 2.0 + 0.5))
    v0 = int(np.floor(float(uv[1]) - crop_px / 2.0 + 0.5))
    return u0, v0


def _padded_crop(img: np.ndarray, u0: int, v0: int, c: int) -> np.ndarray:
    """Rows [v0, v0+c) x cols [u0, u0+c) of ``img`` (H, W, ...): a view when fully inside, else
    a zero-padded copy."""
    H, W = img.shape[:2]
    if u0 >= 0 and v0 >= 0 and u0 + c <= W and v0 + c <= H:
        return img[v0:v0 + c, u0:u0 + c]
    out = np.zeros((c, c) + img.shape[2:], dtype=img.dtype)
    r0, r1 = max(v0, 0), min(v0 + c, H)
    c0, c1 = max(u0, 0), min(u0 + c, W)
    if r1 > r0 and c1 > c0:
        out[r0 - v0:r1 - v0, c0 - u0:c1 - u0] = img[r0:r1, c0:c1]
    return out


def crop_rgb(rgb: np.ndarray, u0: int, v0: int, crop_px: int, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, size, size) float32 in [0, 1]: the square crop at (u0, v0) of side
    ``crop_px``, zero-padded outside the image, resized bilinearly (antialiased, centre-aligned)."""
    crop = _padded_crop(rgb, u0, v0, crop_px)
    if crop_px == size:
        res = np.ascontiguousarray(crop.transpose(2, 0, 1), dtype=np.float32)
        res /= np.float32(255.0)
        return res
    crop = np.ascontiguousarray(crop)
    if not crop.flags.writeable:
        crop = crop.copy()
    t = torch.from_numpy(crop).permute(2, 0, 1)[None]  # (1, 3, c, c), channels-last memory
    out = F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    # uint8 -> float in numpy: tiny torch element-wise ops pay thread start-up on busy machines
    res = np.ascontiguousarray(out[0].numpy(), dtype=np.float32)
    res /= np.float32(255.0)
    return res


def nearest_indices(origin: int, crop_px: int, size: int) -> np.ndarray:
    """Source index sampled by each output pixel (centre-aligned nearest, ``nearest-exact``)."""
    return origin + np.floor((np.arange(size) + 0.5) * (crop_px / size)).astype(np.int64)


def crop_nearest(img: np.ndarray, u0: int, v0: int, crop_px: int, size: int) -> np.ndarray:
    """(H, W) map -> (size, size) crop by centre-aligned nearest sampling; 0 outside the image."""
    H, W = img.shape[:2]
    rows = nearest_indices(v0, crop_px, size)
    cols = nearest_indices(u0, crop_px, size)
    rv = (rows >= 0) & (rows < H)
    cv = (cols >= 0) & (cols < W)
    out = np.zeros((size, size), dtype=img.dtype)
    out[np.ix_(rv, cv)] = img[np.ix_(rows[rv], cols[cv])]
    return out


# ---- one window --------------------------------------------------------------------------------
def extract_window(seq: Sequence, start: int, spec: WindowSpec, seq_idx: int = -1) -> dict[str, np.ndarray]:
    """Cut the window starting at frame ``start`` of ``seq`` (see the module docstring).

    Keys (S = crop_size, L = length, J = joints; float32 unless stated):
      rgb (3, S, S) in [0, 1]; depth (1, S, S) metres (0 = padded / no measurement);
      intrinsics (3, 3) of the crop; full_intrinsics (3, 3) of the stored image;
      crop_origin (2,) int64 source pixel (u0, v0) of the crop's top-left corner;
      start_root (3,) camera frame of frame ``start``; init_pose (J, 3) = poses[0];
      traj (L, 3) root positions minus the start root (traj[0] = 0);
      poses (L, J, 3) root-relative joints (root row = 0); seq_idx, start: int64 scalars.
    """
    start = int(start)
    start_root, traj, poses = window_motion(seq, [start], spec.length)
    start_root, traj, poses = start_root[0], traj[0], poses[0]
    if not start_root[2] > 0:
        raise ValueError(f"{seq.name}: start root of the window at frame {start} is behind the camera "
                         f"(z = {start_root[2]:.3f} m); it cannot be projected")
    img = seq.image_index(start)
    H, _ = seq.image_size
    c = spec.source_crop(H)
    S = int(spec.crop_size)
    K = np.asarray(seq.intrinsics, dtype=np.float64)
    u0, v0 = crop_origin(project(K, start_root), c)
    return {
        "rgb": crop_rgb(seq.rgb[img], u0, v0, c, S),
        "depth": crop_nearest(seq.depth[img], u0, v0, c, S)[None].astype(np.float32, copy=False),
        "intrinsics": crop_intrinsics(K, u0, v0, S / c).astype(np.float32),
        "full_intrinsics": K.astype(np.float32),
        "crop_origin": np.array([u0, v0], dtype=np.int64),
        "start_root": start_root.astype(np.float32),
        "init_pose": poses[0].astype(np.float32),
        "traj": traj.astype(np.float32),
        "poses": poses.astype(np.float32),
        "seq_idx": np.int64(seq_idx),
        "start": np.int64(start),
    }
