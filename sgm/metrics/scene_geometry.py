"""Per-window scene geometry for the motion-quality and exact-collision metrics.

Motions are camera-frame joints (OpenCV: x right, y down, z forward; metres) in the camera of
their window's condition frame. What the metrics need from the scene:

* the **floor plane** in that camera frame, ``(n, d)`` with ``|n| = 1`` and the height of a
  point X above the floor ``h = n . X + d``. The synthetic benchmark's world frame has z up and
  the floor at z = 0 (``SceneGeometry``, docs/data_format.md), so with ``X_cam = R X_world + t``
  (``world2cam`` at the window's start frame) ``n = R[:, 2]`` and ``d = -n . t``;
* the **room box** ``[0, Lx] x [0, Ly] x [0, Lz]`` and the furniture **boxes**
  ``[xmin, ymin, zmin, xmax, ymax, zmax]``, both axis-aligned in the world frame. The exact
  collision test maps the motion into the world frame with the inverse of the same ``world2cam``
  (a rigid map, so distances are the same as with the geometry mapped into the camera frame).

Real datasets (GTA-IM, PROX) store no geometry: their rows have ``has_geometry = False``, NaN
floor planes, room sizes and boxes, and every metric that needs them returns NaN for those
motions (reported as null, never as 0).

``WindowGeometry.from_dataset(dataset, window_indices)`` builds one row per window of a
``sgm.data.datamodule.WindowDataset`` (e.g. ``batch["index"]`` of a validation batch);
``rows.repeat_interleave(K)`` gives one row per sample when K samples were drawn per window.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = ["WindowGeometry", "floor_plane_from_world2cam", "heights_above_floor", "to_world"]


def _f64(x) -> Tensor:
    if isinstance(x, Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    return torch.from_numpy(np.array(x, dtype=np.float64))


def floor_plane_from_world2cam(world2cam) -> Tensor:
    """(..., 4, 4) world-to-camera transforms of a z-up world with the floor at z = 0 ->
    (..., 4) camera-frame floor planes ``[n_x, n_y, n_z, d]`` (height ``n . X + d``)."""
    W = _f64(world2cam)
    n = W[..., :3, 2]  # the world z axis in camera coordinates
    d = -(n * W[..., :3, 3]).sum(-1)
    return torch.cat([n, d[..., None]], dim=-1)


def heights_above_floor(points, floor) -> Tensor:
    """Heights (m) of camera-frame points (N, ..., 3) above per-motion floor planes (N, 4);
    NaN where the plane is NaN (no floor known)."""
    p, f = _f64(points), _f64(floor)
    if f.ndim != 2 or f.shape[1] != 4 or p.shape[0] != f.shape[0] or p.shape[-1] != 3:
        raise ValueError(f"need points (N, ..., 3) and floor planes (N, 4), got {tuple(p.shape)} and {tuple(f.shape)}")
    shape = (f.shape[0],) + (1,) * (p.ndim - 2)
    return (p * f[:, :3].reshape(*shape, 3)).sum(-1) + f[:, 3].reshape(shape)


def to_world(motions, world2cam) -> Tensor:
    """Camera-frame motions (N, T, J, 3) -> world frame with per-motion world2cam (N, 4, 4)."""
    m, W = _f64(motions), _f64(world2cam)
    R, t = W[:, :3, :3], W[:, :3, 3]
    return torch.einsum("nji,ntkj->ntki", R, m - t[:, None, None, :])  # R^T (X - t)


@dataclass
class WindowGeometry:
    """Scene geometry of N windows (or motions), float64 CPU tensors, one row each.

    world2cam (N, 4, 4): the window's condition-frame camera (always known);
    room_size (N, 3): Lx, Ly, Lz (NaN without geometry); boxes (N, M, 6) padded with NaN rows;
    has_geometry (N,) bool.
    """

    world2cam: Tensor
    room_size: Tensor
    boxes: Tensor
    has_geometry: Tensor

    def __len__(self) -> int:
        return int(self.world2cam.shape[0])

    @property
    def floor(self) -> Tensor:
        """(N, 4) camera-frame floor planes; NaN rows where no geometry is stored."""
        f = floor_plane_from_world2cam(self.world2cam)
        return torch.where(self.has_geometry[:, None], f, torch.full_like(f, float("nan")))

    def __getitem__(self, idx) -> "WindowGeometry":
        if isinstance(idx, int):
            idx = [idx]
        return WindowGeometry(self.world2cam[idx], self.room_size[idx], self.boxes[idx], self.has_geometry[idx])

    def repeat_interleave(self, k: int) -> "WindowGeometry":
        """Each row repeated k times (K samples per window, sample-major within a window)."""
        return WindowGeometry(*(x.repeat_interleave(int(k), dim=0) for x in
                                (self.world2cam, self.room_size, self.boxes, self.has_geometry)))

    @staticmethod
    def cat(parts: Sequence["WindowGeometry"]) -> "WindowGeometry":
        M = max((p.boxes.shape[1] for p in parts), default=0)
        boxes = [torch.nn.functional.pad(p.boxes, (0, 0, 0, M - p.boxes.shape[1]), value=float("nan")) for p in parts]
        return WindowGeometry(torch.cat([p.world2cam for p in parts]), torch.cat([p.room_size for p in parts]),
                              torch.cat(boxes), torch.cat([p.has_geometry for p in parts]))

    @classmethod
    def from_arrays(cls, world2cam, room_size=None, boxes=None) -> "WindowGeometry":
        """Rows from arrays: world2cam (N, 4, 4); room_size (N, 3) or None; boxes (N, M, 6)
        or a list of N (M_i, 6) arrays (or None entries for windows without geometry)."""
        W = _f64(world2cam)
        if W.ndim == 2:
            W = W[None]
        N = W.shape[0]
        if room_size is None:
            room = torch.full((N, 3), float("nan"), dtype=torch.float64)
        else:
            room = _f64(room_size).reshape(N, 3)
        if boxes is None:
            bx = torch.full((N, 0, 6), float("nan"), dtype=torch.float64)
        elif isinstance(boxes, (list, tuple)):
            rows = [np.zeros((0, 6)) if b is None else np.asarray(b, dtype=np.float64).reshape(-1, 6) for b in boxes]
            M = max((len(b) for b in rows), default=0)
            bx = torch.full((N, M, 6), float("nan"), dtype=torch.float64)
            for i, b in enumerate(rows):
                bx[i, :len(b)] = torch.from_numpy(b)
        else:
            bx = _f64(boxes).reshape(N, -1, 6)
        has = torch.isfinite(room).all(dim=1)
        return cls(W, room, bx, has)

    @classmethod
    def from_dataset(cls, dataset, window_indices) -> "WindowGeometry":
        """Rows for windows of a ``WindowDataset`` (indices into it, e.g. ``batch["index"]``)."""
        idx = [int(i) for i in (window_indices.tolist() if isinstance(window_indices, Tensor) else window_indices)]
        W, rooms, boxes = [], [], []
        for i in idx:
            s, t = dataset.window(i)
            seq = dataset.sequences[s]
            W.append(np.asarray(seq.world2cam_at(t), dtype=np.float64))
            g = seq.geometry
            rooms.append(np.full(3, np.nan) if g is None else np.asarray(g.room_size, dtype=np.float64))
            boxes.append(None if g is None else g.boxes)
        if not idx:
            return cls.from_arrays(np.zeros((0, 4, 4)))
        return cls.from_arrays(np.stack(W), np.stack(rooms), boxes)
