"""Camera geometry in the OpenCV convention (x right, y down, z forward; metres).

Transforms are 4x4 in the column-vector convention: ``X_cam = (T @ [X_world, 1])[:3]``.
(GTA-IM stores row-vector matrices; its adapter transposes them on the way in.)
"""

from __future__ import annotations

import numpy as np


def intrinsics_from_fov(height: int, width: int, fov_deg: float) -> np.ndarray:
    """Pinhole intrinsics with a *vertical* field of view, principal point at the image centre.

    Same convention as GTA-IM: ``f = H / (2 tan(fov / 2))``, ``c = (W / 2, H / 2)``.
    """
    f = height / (2.0 * np.tan(np.deg2rad(fov_deg) / 2.0))
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform (or a stack (..., 4, 4) broadcast against pts) to points (..., 3)."""
    T = np.asarray(T)
    return np.einsum("...ij,...j->...i", T[..., :3, :3], pts) + T[..., :3, 3]


def project(K: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) -> pixel coordinates (..., 2). Points need z > 0."""
    z = pts_cam[..., 2:3]
    uv = pts_cam[..., :2] / z
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def backproject(K: np.ndarray, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) with z-depth (...) -> camera-frame points (..., 3)."""
    x = (uv[..., 0] - K[0, 2]) * depth / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) * depth / K[1, 1]
    return np.stack([x, y, depth], axis=-1)


def pixel_centres(height: int, width: int) -> np.ndarray:
    """(H, W, 2) pixel-centre coordinates (u, v); pixel (i, j) covers [j, j+1) x [i, i+1)."""
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([u, v], axis=-1)


def depth_to_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Back-project a z-depth map (H, W) into camera-frame points (N, 3).

    Pixels with depth <= 0 or non-finite, and pixels where ``mask`` is True (e.g. the person),
    are dropped.
    """
    h, w = depth.shape
    keep = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        keep &= ~mask.astype(bool)
    uv = pixel_centres(h, w)[keep]
    return backproject(K, uv, depth[keep]).astype(np.float32)


def crop_intrinsics(K: np.ndarray, u0: float, v0: float, scale: float = 1.0) -> np.ndarray:
    """Intrinsics of a crop whose top-left corner is pixel (u0, v0), then resized by ``scale``."""
    Kc = np.array(K, dtype=np.float64, copy=True)
    Kc[0, 2] -= u0
    Kc[1, 2] -= v0
    Kc[:2] *= scale
    return Kc


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics after resizing an image by (sx, sy) with pixel-area (corner-aligned) mapping."""
    Kc = np.array(K, dtype=np.float64, copy=True)
    Kc[0] *= sx
    Kc[1] *= sy
    return Kc


def look_at_world2cam(position: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """World (z up) to OpenCV camera transform for a camera at ``position``.

    ``yaw`` turns the viewing direction about world z (0 = +x), ``pitch`` tilts it down
    (positive looks down). No roll.
    """
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])  # rows: camera axes in world coordinates
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.asarray(position, dtype=np.float64)
    return T
