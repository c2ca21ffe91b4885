"""Vectorised ray casting of a synthetic room: exact z-depth and a shaded RGB image.

Rays go through pixel centres. With camera-frame ray directions (x, y, 1), the ray parameter
of a hit equals its z-depth, so depth is exact up to float rounding. No person is drawn.
"""

from __future__ import annotations

import numpy as np

from sgm.data.format import BOX_CLASSES, Camera, SceneGeometry
from sgm.geometry import pixel_centres

# Base colours (RGB 0-1) per box class, then floor, walls, ceiling.
CLASS_COLOURS = {
    "table": (0.55, 0.36, 0.20), "chair_seat": (0.20, 0.45, 0.75), "chair_back": (0.16, 0.38, 0.66),
    "sofa_seat": (0.70, 0.25, 0.25), "sofa_back": (0.60, 0.20, 0.22), "shelf": (0.45, 0.45, 0.30),
    "cabinet": (0.82, 0.78, 0.68), "obstacle": (0.35, 0.60, 0.35),
}
FLOOR, WALL, CEILING = (0.62, 0.52, 0.40), (0.86, 0.86, 0.82), (0.95, 0.95, 0.95)


def cast_rays(geom: SceneGeometry, origin: np.ndarray, dirs: np.ndarray):
    """Nearest hit of rays ``origin + t * dirs`` (dirs (N, 3), any length) inside the room.

    Returns (t (N,), surface id (N,) int: -1 floor, -2 walls, -3 ceiling, >= 0 box index,
    normal (N, 3)). The camera must be inside the room, so every ray hits something.
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    inv = 1.0 / d
    # Leaving the room box: per axis the plane ahead of the ray.
    hi = np.asarray(geom.room_size, dtype=np.float64)
    t_axis = np.where(d > 0, (hi - o) * inv, (0.0 - o) * inv)
    axis = np.argmin(t_axis, axis=1)
    t = t_axis[np.arange(len(d)), axis]
    surf = np.where(axis == 2, np.where(d[:, 2] < 0, -1, -3), -2)
    normal = np.zeros_like(d)
    normal[np.arange(len(d)), axis] = -np.sign(d[np.arange(len(d)), axis])
    for i, b in enumerate(geom.boxes):
        t0 = (b[:3] - o) * inv
        t1 = (b[3:] - o) * inv
        tmin, tmax = np.minimum(t0, t1), np.maximum(t0, t1)
        near_axis = np.argmax(tmin, axis=1)
        t_near = tmin[np.arange(len(d)), near_axis]
        t_far = tmax.min(axis=1)
        hit = (t_near <= t_far) & (t_near > 1e-9) & (t_near < t)
        if hit.any():
            t = np.where(hit, t_near, t)
            surf = np.where(hit, i, surf)
            n = np.zeros_like(d)
            n[np.arange(len(d)), near_axis] = -np.sign(d[np.arange(len(d)), near_axis])
            normal = np.where(hit[:, None], n, normal)
    return t, surf, normal


def render(geom: SceneGeometry, camera: Camera, world2cam: np.ndarray, K: np.ndarray,
           height: int, width: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Render (rgb (H, W, 3) uint8, depth (H, W) float32 z-depth in metres)."""
    uv = pixel_centres(height, width).reshape(-1, 2)
    dirs_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1],
                         np.ones(len(uv))], axis=1)
    R = world2cam[:3, :3]
    dirs_world = dirs_cam @ R  # R^T d for each row
    origin = np.asarray(camera.position, dtype=np.float64)
    t, surf, normal = cast_rays(geom, origin, dirs_world)
    depth = t.reshape(height, width).astype(np.float32)
    pts = origin + t[:, None] * dirs_world

    base = np.empty((len(t), 3))
    base[surf == -1] = FLOOR
    base[surf == -2] = WALL
    base[surf == -3] = CEILING
    tint = rng.uniform(0.85, 1.15, size=(len(geom.boxes) + 3, 3))  # per-scene colour variation
    for i, c in enumerate(geom.box_class):
        base[surf == i] = np.array(CLASS_COLOURS[BOX_CLASSES[c]]) * tint[i]
    base[surf == -2] *= tint[-1]
    # Floor planks: brightness varies per 0.2 m plank, a cue for scale and perspective.
    floor = surf == -1
    plank = np.floor(pts[floor, 0] / 0.2).astype(np.int64)
    plank_gain = rng.uniform(0.85, 1.1, size=512)
    base[floor] *= plank_gain[plank % 512, None]
    # Lambertian shading from a ceiling light plus ambient.
    light = np.array([geom.room_size[0] / 2, geom.room_size[1] / 2, geom.room_size[2] - 0.05])
    to_light = light - pts
    to_light /= np.linalg.norm(to_light, axis=1, keepdims=True) + 1e-9
    lam = np.clip(np.sum(normal * to_light, axis=1), 0.0, 1.0)
    shade = 0.35 + 0.65 * lam
    rgb = base * shade[:, None]
    rgb = rgb * 255.0 + rng.normal(0.0, 3.0, size=rgb.shape)  # mild texture noise
    rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8).reshape(height, width, 3)
    return rgb, depth
