"""Paths on the occupancy grid: A*, shortcutting, corner smoothing, and a speed profile.

The grid's free cells are those whose centre keeps ``ROOT_CLEARANCE`` from every obstacle
and wall (``Scene.free``); paths are checked against a slightly smaller clearance after
smoothing so that smoothing never cuts into furniture.
"""

from __future__ import annotations

import heapq

import numpy as np

from sgm.data.synth.scenes import GRID_RES, Scene, footprint_distance

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of free cells from start to goal (inclusive), or None."""
    if not (free[start] and free[goal]):
        return None
    nx, ny = free.shape
    gx, gy = goal
    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(np.hypot(start[0] - gx, start[1] - gy), 0.0, start)]
    closed = set()
    while heap:
        _, cost, cur = heapq.heappop(heap)
        if cur == goal:
            path = [cur]
            while cur in parent:
                cur = parent[cur]
                path.append(cur)
            return path[::-1]
        if cur in closed:
            continue
        closed.add(cur)
        for dx, dy in _NEIGHBOURS:
            nb = (cur[0] + dx, cur[1] + dy)
            if not (0 <= nb[0] < nx and 0 <= nb[1] < ny) or not free[nb] or nb in closed:
                continue
            if dx and dy and not (free[cur[0] + dx, cur[1]] and free[cur[0], cur[1] + dy]):
                continue  # no corner cutting
            c = cost + (1.4142135623730951 if dx and dy else 1.0)
            if c < g.get(nb, np.inf):
                g[nb] = c
                parent[nb] = cur
                heapq.heappush(heap, (c + np.hypot(nb[0] - gx, nb[1] - gy), c, nb))
    return None


def segment_clear(scene: Scene, a: np.ndarray, b: np.ndarray, clearance: float) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (GRID_RES / 2))) + 1)
    pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
    return bool((footprint_distance(scene.geometry, pts) >= clearance).all())


def shortcut(scene: Scene, pts: np.ndarray, clearance: float) -> np.ndarray:
    """Greedy line-of-sight simplification of a polyline."""
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not segment_clear(scene, pts[i], pts[j], clearance):
            j -= 1
        out.append(pts[j])
        i = j
    return np.array(out)


def chaikin(pts: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Corner cutting that keeps both end points."""
    for _ in range(iterations):
        if len(pts) < 3:
            return pts
        q = 0.75 * pts[:-1] + 0.25 * pts[1:]
        r = 0.25 * pts[:-1] + 0.75 * pts[1:]
        mid = np.stack([q, r], axis=1).reshape(-1, 2)[1:-1]
        pts = np.concatenate([pts[:1], mid, pts[-1:]])
    return pts


def plan_path(scene: Scene, start: np.ndarray, goal: np.ndarray, waypoint: np.ndarray | None,
              clearance: float) -> np.ndarray | None:
    """Smooth collision-free polyline (N, 2) from start through waypoint to goal, or None."""
    stops = [start] + ([waypoint] if waypoint is not None else []) + [goal]
    cells: list[tuple[int, int]] = []
    for a, b in zip(stops[:-1], stops[1:]):
        part = astar(scene.free, scene.to_cell(a), scene.to_cell(b))
        if part is None:
            return None
        cells.extend(part if not cells else part[1:])
    pts = (np.array(cells, dtype=np.float64) + 0.5) * GRID_RES
    pts[0], pts[-1] = start, goal
    pts = shortcut(scene, pts, clearance)
    smooth = chaikin(pts)
    if all(segment_clear(scene, a, b, clearance) for a, b in zip(smooth[:-1], smooth[1:])):
        pts = smooth
    return resample(pts, 0.02)


def resample(pts: np.ndarray, ds: float) -> np.ndarray:
    """Resample a polyline at (about) uniform arc-length spacing ds, keeping the end points."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return pts[:1]
    n = max(2, int(np.ceil(s[-1] / ds)) + 1)
    q = np.linspace(0, s[-1], n)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)


def speed_profile(pts: np.ndarray, cruise: float, accel: float = 0.8, lateral: float = 1.0,
                  fps: float = 30.0) -> np.ndarray:
    """Positions (T, 2) at ``fps`` along the path: start and end at rest, speed <= cruise.

    Speed is limited by the curvature (lateral acceleration) and by accel/decel ramps
    (forward and backward passes over arc length), then integrated in time.
    """
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-6:
        return pts[:1].copy()
    # curvature from heading change per arc length, smoothed
    d = np.diff(pts, axis=0)
    hd = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.zeros(len(pts))
    kappa[1:-1] = np.abs(np.diff(hd)) / np.maximum(0.5 * (seg[:-1] + seg[1:]), 1e-9)
    kappa = np.convolve(kappa, np.ones(9) / 9, mode="same")
    vmax = np.minimum(cruise, np.sqrt(lateral / np.maximum(kappa, 1e-9)))
    v = vmax.copy()
    v[0] = 0.0
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * accel * seg[i - 1]))
    v[-1] = 0.0
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * accel * seg[i]))
    # time at each sample: ds / mean speed; the first step from rest uses s = a t^2 / 2
    vm = 0.5 * (v[:-1] + v[1:])
    dt = np.where(vm > 1e-6, seg / np.maximum(vm, 1e-6), np.sqrt(2 * seg / accel))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    n = int(np.floor(t[-1] * fps)) + 1
    tq = np.arange(n) / fps
    sq = np.interp(tq, t, s)
    out = np.stack([np.interp(sq, s, pts[:, 0]), np.interp(sq, s, pts[:, 1])], axis=1)
    if np.linalg.norm(out[-1] - pts[-1]) > 1e-9:
        out = np.concatenate([out, pts[-1:]])
    return out
