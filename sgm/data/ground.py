"""The floor under a window and what stands on it, as the scene terms of training read them.

Beyond the paper (issue 20): the paper's generators and critics learn where the floor and the
furniture are from the image alone. These are the inputs of the options that give that
knowledge directly (``model.scene_terms`` in configs/model/sgm.yaml, ``sgm.training.scene_terms``):

* ``ground_basis(floor)``: a gravity-aligned frame in the camera frame of the window, rows
  ``e1`` (the camera x axis laid flat), ``e2 = n x e1`` (horizontal, away from the camera for
  a level camera) and ``n`` (up, the floor normal). For a level OpenCV camera (y down) it is
  x, z, -y.
* ``obstacle_field(points, floor, basis, spec)``: bird's-eye distance fields of the obstacles
  that the condition depth map shows, one per height: scene points ``spec.floor_tol`` to
  ``spec.ceiling`` metres above the floor (the floor and the ceiling are not obstacles), each
  extruded ``spec.thickness`` metres further along its camera ray (a depth map sees the front
  of a box, not its inside), give each cell of a ``spec.size`` x ``spec.size`` grid of
  ``spec.cell`` metres in the floor plane its top height; furniture is solid down to the floor,
  so at level ``z_k = k * spec.dz`` a cell is occupied when its top is at least ``z_k``, and
  the field at that level is each cell's distance (m) to the nearest occupied one. A joint at
  height h reads the level ``h - r`` (r: the bone radius), so that one sitting on a seat is
  clear of it and one walking into it is not. With ``spec.signed`` the field is also negative
  inside an obstacle (minus each occupied cell's distance to the obstacle's boundary cells),
  so that a hinge on it pushes a joint that is deep inside out (unsigned, the field is 0
  everywhere inside, and such a joint feels no gradient at all).

The floor plane comes from the stored extrinsics under the synthetic benchmark's convention
(z-up world, floor at z = 0, ``sgm.metrics.scene_geometry``); sequences without scene geometry
(GTA-IM and PROX as read today) have NaN floors, and the terms skip their windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

__all__ = ["BevSpec", "ground_basis", "obstacle_field", "mirror_floor"]


@dataclass  # not frozen: Lightning walks the datamodule's hyperparameters with apply_to_collection
class BevSpec:
    """The bird's-eye grids (``model.scene_terms.bev``): ``size`` x ``size`` cells of ``cell``
    metres at ``levels`` heights ``0, dz, ...``; obstacles are scene points ``floor_tol`` to
    ``ceiling`` metres above the floor, extruded ``thickness`` metres along their rays;
    ``signed``: negative inside obstacles (the module docstring). The values live in
    configs/model/sgm.yaml (``scene_terms.bev``)."""

    cell: float
    size: int
    dz: float
    levels: int
    floor_tol: float
    ceiling: float
    thickness: float
    signed: bool = False

    @classmethod
    def from_config(cls, c) -> "BevSpec":
        spec = cls(float(c["cell"]), int(c["size"]), float(c["dz"]), int(c["levels"]), float(c["floor_tol"]),
                   float(c["ceiling"]), float(c["thickness"]),
                   bool(c.get("signed", False)))  # absent in checkpoints from before it existed
        if (spec.cell <= 0 or spec.size < 8 or spec.dz <= 0 or spec.levels < 2 or spec.thickness < 0
                or not 0 <= spec.floor_tol < spec.ceiling):
            raise ValueError(f"model.scene_terms.bev: need cell > 0, size >= 8, dz > 0, levels >= 2, thickness "
                             f">= 0 and 0 <= floor_tol < ceiling, got {spec}")
        return spec


def mirror_floor(floor: np.ndarray) -> np.ndarray:
    """The floor plane of a window mirrored x -> -x (flip augmentation)."""
    out = np.array(floor, dtype=np.float32, copy=True)
    out[0] = -out[0]
    return out


def ground_basis(floor: np.ndarray) -> np.ndarray:
    """(3, 3) float32 rows e1, e2, n of the gravity-aligned frame of a camera-frame floor plane
    ``[n, d]``; NaN when the floor is unknown (NaN) or the camera looks straight down."""
    n = np.asarray(floor[:3], dtype=np.float64)
    if not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
        return np.full((3, 3), np.nan, dtype=np.float32)
    n = n / np.linalg.norm(n)
    x = np.array([1.0, 0.0, 0.0])
    e1 = x - (x @ n) * n
    if np.linalg.norm(e1) < 1e-6:
        return np.full((3, 3), np.nan, dtype=np.float32)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.stack([e1, e2, n]).astype(np.float32)


def obstacle_field(points: np.ndarray, floor: np.ndarray, basis: np.ndarray,
                   spec: BevSpec) -> tuple[np.ndarray, np.ndarray]:
    """(field (levels, size, size) float16 metres, origin (2,) float32): the distance fields of
    the obstacles in ``points`` (N, 3) camera-frame scene points, indexed ``field[k, j, i]`` for
    height ``k * dz`` and the floor-plane coordinates ``(X . e1, X . e2) = origin + cell * (i +
    0.5, j + 0.5)``. The grid is centred on the camera's foot point sideways (e1) and starts half
    a metre behind it (e2), so that it covers what the camera sees. NaN fields for an unknown
    floor."""
    G, c, K = int(spec.size), float(spec.cell), int(spec.levels)
    origin = np.array([-G * c / 2.0, -0.5], dtype=np.float32)
    if not np.all(np.isfinite(basis)):
        return np.full((K, G, G), np.nan, dtype=np.float16), origin
    P = np.asarray(points, dtype=np.float64)
    n, d = basis[2].astype(np.float64), float(floor[3])
    P = P[((P @ n + d) >= spec.floor_tol) & ((P @ n + d) <= spec.ceiling)]
    top = np.full((G, G), -np.inf)
    if len(P):
        if spec.thickness > 0:  # the inside of what the camera sees the front of, along each ray
            r = np.linalg.norm(P, axis=1, keepdims=True)
            steps = np.arange(0.0, spec.thickness + 1e-9, c / 2.0)
            P = (P[None] * (1.0 + steps[:, None, None] / r[None])).reshape(-1, 3)
        h = P @ n + d
        ij = np.floor((P @ basis[:2].T.astype(np.float64) - origin) / c).astype(np.int64)
        ok = (ij >= 0).all(1) & (ij < G).all(1)
        np.maximum.at(top, (ij[ok, 1], ij[ok, 0]), h[ok])
    field = np.empty((K, G, G), dtype=np.float16)
    for k in range(K):
        occ = top >= k * spec.dz
        if not occ.any():
            field[k] = G * c
            continue
        field[k] = distance_transform_edt(~occ) * c
        if spec.signed and not occ.all():
            # 0 on the obstacle's boundary cells (as unsigned), -c one cell further in, ...
            field[k] -= np.maximum(distance_transform_edt(occ) - 1.0, 0.0) * c
    return field, origin
