"""Procedural rooms: walls, furniture boxes of semantic classes, seats, free space, cameras.

World frame: z up, floor at z = 0, the room spans [0, Lx] x [0, Ly] x [0, Lz]. Furniture is
axis-aligned boxes. Chairs and sofas are a seat box plus a backrest box; each offers sitting
spots (``Seat``) whose front faces free space.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from sgm.data.format import BOX_CLASSES, Camera, SceneGeometry
from sgm.geometry import intrinsics_from_fov, look_at_world2cam, project, transform_points

CLS = {n: i for i, n in enumerate(BOX_CLASSES)}

#: Horizontal clearance (m) kept between the walking root and any obstacle or wall: half the
#: body's width with swinging arms (~0.3 m) plus the 45 mm bone cylinder and a margin.
ROOT_CLEARANCE = 0.40
GRID_RES = 0.05  # occupancy-grid cell size (m)
GAP = 0.85  # minimum free gap between freestanding furniture footprints (m)


@dataclass
class Seat:
    """A place to sit: pelvis position when seated, facing direction, and seat geometry."""

    box: int  # index of the seat box in SceneGeometry.boxes
    pelvis_xy: np.ndarray  # (2,) root position when seated
    facing: float  # heading (rad) of a person sitting on it (away from the backrest)
    height: float  # seat top height
    front: float  # signed distance from pelvis_xy to the seat's front face along `facing`


@dataclass
class Scene:
    geometry: SceneGeometry
    seats: list[Seat]
    free: np.ndarray  # (nx, ny) bool occupancy grid: True = the root may stand here
    origin: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def room(self) -> np.ndarray:
        return self.geometry.room_size

    def cell_centres(self) -> np.ndarray:
        """(nx, ny, 2) centres of the occupancy grid's cells covering the room."""
        nx, ny = (int(np.ceil(v / GRID_RES)) for v in self.room[:2])
        xs = (np.arange(nx) + 0.5) * GRID_RES
        ys = (np.arange(ny) + 0.5) * GRID_RES
        return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)

    def to_cell(self, xy: np.ndarray) -> tuple[int, int]:
        i = int(np.clip(xy[0] // GRID_RES, 0, self.free.shape[0] - 1))
        j = int(np.clip(xy[1] // GRID_RES, 0, self.free.shape[1] - 1))
        return i, j

    def clearance_map(self) -> np.ndarray:
        """Horizontal distance (m) from every cell centre to the nearest footprint or wall."""
        return footprint_distance(self.geometry, self.cell_centres())


def footprint_distance(geom: SceneGeometry, xy: np.ndarray) -> np.ndarray:
    """Horizontal distance from points (..., 2) to the nearest box footprint or wall."""
    lx, ly = geom.room_size[:2]
    d = np.minimum.reduce([xy[..., 0], lx - xy[..., 0], xy[..., 1], ly - xy[..., 1]])
    for b in geom.boxes:
        dx = np.maximum(np.maximum(b[0] - xy[..., 0], xy[..., 0] - b[3]), 0.0)
        dy = np.maximum(np.maximum(b[1] - xy[..., 1], xy[..., 1] - b[4]), 0.0)
        d = np.minimum(d, np.hypot(dx, dy))
    return d


def _rect_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Horizontal gap between two footprints [x0, y0, x1, y1] (0 when they overlap)."""
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return float(np.hypot(dx, dy))


_FACINGS = {0: (1.0, 0.0), 1: (0.0, 1.0), 2: (-1.0, 0.0), 3: (0.0, -1.0)}


def _seat_boxes(cx, cy, facing_k, width, depth, seat_h, back_t, back_h):
    """Seat and backrest boxes of a seat centred at (cx, cy), facing axis direction facing_k."""
    fx, fy = _FACINGS[facing_k]
    # local frame: f = facing, l = lateral; seat spans f in [-depth/2, depth/2]
    def box(f0, f1, l0, l1, z0, z1):
        xs = sorted([cx + fx * f0 - fy * l0, cx + fx * f1 - fy * l1])
        ys = sorted([cy + fy * f0 + fx * l0, cy + fy * f1 + fx * l1])
        return np.array([xs[0], ys[0], z0, xs[1], ys[1], z1])
    seat = box(-depth / 2, depth / 2, -width / 2, width / 2, 0.0, seat_h)
    back = box(-depth / 2 - back_t, -depth / 2, -width / 2, width / 2, 0.0, back_h)
    return seat, back


def generate_scene(rng: np.random.Generator, max_tries: int = 50) -> Scene:
    """A random furnished room whose free space is connected and roomy enough to walk in."""
    for _ in range(max_tries):
        scene = _try_scene(rng)
        if scene is not None:
            return scene
    raise RuntimeError("could not generate a walkable scene; loosen the furniture settings")


def _try_scene(rng: np.random.Generator) -> Scene | None:
    lx, ly, lz = rng.uniform(5.5, 9.0), rng.uniform(4.5, 7.0), rng.uniform(2.6, 3.2)
    boxes: list[np.ndarray] = []
    classes: list[int] = []
    seats: list[tuple[int, float, float, int, float, float]] = []
    footprints: list[np.ndarray] = []  # the spaces each piece claims (incl. approach zones)

    def fits(fp: np.ndarray, gap: float, against_wall: bool = False) -> bool:
        if fp[0] < (0 if against_wall else gap) - 1e-9 or fp[1] < (0 if against_wall else gap) - 1e-9:
            return False
        if fp[2] > lx - (0 if against_wall else gap) + 1e-9 or fp[3] > ly - (0 if against_wall else gap) + 1e-9:
            return False
        return all(_rect_gap(fp, o) >= gap for o in footprints)

    def add(box: np.ndarray, cls: str, claim: np.ndarray | None = None) -> int:
        boxes.append(box)
        classes.append(CLS[cls])
        footprints.append(box[[0, 1, 3, 4]] if claim is None else claim)
        return len(boxes) - 1

    def wall_slot(width, depth):
        """Random footprint flush with a random wall: (x0, y0, x1, y1, inward facing k)."""
        wall = rng.integers(4)
        if wall in (0, 2):  # walls y = 0 / y = ly, piece runs along x
            x0 = rng.uniform(0.05, lx - width - 0.05)
            y0 = 0.0 if wall == 0 else ly - depth
            return np.array([x0, y0, x0 + width, y0 + depth]), (1 if wall == 0 else 3)
        y0 = rng.uniform(0.05, ly - width - 0.05)
        x0 = 0.0 if wall == 1 else lx - depth
        return np.array([x0, y0, x0 + depth, y0 + width]), (0 if wall == 1 else 2)

    # Shelves and cabinets against walls.
    for _ in range(rng.integers(1, 4)):
        cls = "shelf" if rng.random() < 0.5 else "cabinet"
        w, d = rng.uniform(0.6, 1.6), rng.uniform(0.3, 0.5)
        h = rng.uniform(1.6, 2.2) if cls == "shelf" else rng.uniform(0.7, 1.0)
        for _try in range(20):
            fp, _k = wall_slot(w, d)
            if all(_rect_gap(fp, o) >= 0.3 for o in footprints):
                add(np.array([fp[0], fp[1], 0.0, fp[2], fp[3], h]), cls)
                break

    # A sofa against a wall, facing into the room, with 2-3 sitting spots.
    if rng.random() < 0.7:
        w = rng.uniform(1.6, 2.2)
        depth, seat_h = rng.uniform(0.50, 0.56), rng.uniform(0.40, 0.45)
        back_t, back_h = rng.uniform(0.15, 0.2), rng.uniform(0.8, 0.9)
        for _try in range(20):
            fp, k = wall_slot(w, depth + back_t)
            fx, fy = _FACINGS[k]
            # centre of the seat part (the backrest is on the wall side)
            cx = (fp[0] + fp[2]) / 2 + fx * back_t / 2
            cy = (fp[1] + fp[3]) / 2 + fy * back_t / 2
            seat, back = _seat_boxes(cx, cy, k, w, depth, seat_h, back_t, back_h)
            claim = _claim(seat, back, k, 1.0)
            if fits(claim, 0.3, against_wall=True):
                i = add(seat, "sofa_seat", claim)
                add(back, "sofa_back", claim)
                n_spots = 2 if w < 1.9 else 3
                for off in np.linspace(-w / 2 + 0.45, w / 2 - 0.45, n_spots):
                    seats.append((i, cx - fy * off, cy + fx * off, k, depth, seat_h))
                break

    # Freestanding chairs facing a random axis direction, with room in front to sit down.
    for _ in range(rng.integers(1, 4)):
        w, depth = rng.uniform(0.45, 0.55), rng.uniform(0.42, 0.46)
        seat_h, back_t, back_h = rng.uniform(0.42, 0.47), rng.uniform(0.06, 0.08), rng.uniform(0.85, 0.95)
        k = int(rng.integers(4))
        for _try in range(30):
            cx, cy = rng.uniform(0.8, lx - 0.8), rng.uniform(0.8, ly - 0.8)
            seat, back = _seat_boxes(cx, cy, k, w, depth, seat_h, back_t, back_h)
            claim = _claim(seat, back, k, 1.0)
            if fits(claim, GAP):
                i = add(seat, "chair_seat", claim)
                add(back, "chair_back", claim)
                seats.append((i, cx, cy, k, depth, seat_h))
                break

    # Tables and obstacles in the middle.
    for cls, n, size in (("table", rng.integers(1, 3), ((0.8, 1.6), (0.6, 0.9), (0.72, 0.76))),
                         ("obstacle", rng.integers(1, 4), ((0.3, 0.6), (0.3, 0.6), (0.3, 1.2)))):
        for _ in range(n):
            w, d, h = (rng.uniform(*r) for r in size)
            for _try in range(30):
                x0, y0 = rng.uniform(GAP, lx - GAP - w), rng.uniform(GAP, ly - GAP - d)
                fp = np.array([x0, y0, x0 + w, y0 + d])
                if fits(fp, GAP):
                    add(np.array([x0, y0, 0.0, x0 + w, y0 + d, h]), cls)
                    break

    if not boxes:
        return None
    geom = SceneGeometry(np.array([lx, ly, lz]), np.stack(boxes).astype(np.float64),
                         np.array(classes, dtype=np.int16))
    scene = Scene(geom, [], np.zeros((1, 1), bool))
    clear = scene.clearance_map()
    free = clear >= ROOT_CLEARANCE
    labels, n = ndimage.label(free)
    if n == 0:
        return None
    sizes = ndimage.sum(free, labels, index=np.arange(1, n + 1))
    main = labels == (1 + int(np.argmax(sizes)))
    if main.sum() * GRID_RES ** 2 < 0.35 * lx * ly:
        return None
    scene.free = main
    for (i, cx, cy, k, depth, seat_h) in seats:
        fx, fy = _FACINGS[k]
        # Seated pelvis at least 0.12 m in front of the backrest face, and no more than 0.31 m
        # behind the front face, so that the knees clear the front edge with the shins hanging.
        f_p = max(-depth / 2 + 0.12, depth / 2 - 0.31)
        px, py = cx + fx * f_p, cy + fy * f_p
        scene.seats.append(Seat(i, np.array([px, py]), float(np.arctan2(fy, fx)), seat_h,
                                front=depth / 2 - f_p))
    return scene


def _claim(seat: np.ndarray, back: np.ndarray, k: int, front: float) -> np.ndarray:
    """Footprint of a seat + backrest plus a free approach zone of ``front`` metres."""
    x0, y0 = min(seat[0], back[0]), min(seat[1], back[1])
    x1, y1 = max(seat[3], back[3]), max(seat[4], back[4])
    fx, fy = _FACINGS[k]
    if fx > 0:
        x1 += front
    elif fx < 0:
        x0 -= front
    elif fy > 0:
        y1 += front
    else:
        y0 -= front
    return np.array([x0, y0, x1, y1])


# ---- cameras -----------------------------------------------------------------------------------
@dataclass
class View:
    camera: Camera
    world2cam: np.ndarray
    intrinsics: np.ndarray
    visible: np.ndarray  # (nx, ny) bool: free cells whose floor and pelvis-height points are in view


def _in_image(K, T, pts, h, w, margin=0.04, min_depth=1.2):
    pc = transform_points(T, pts)
    z = pc[..., 2]
    uv = project(K, np.where(z[..., None] > 1e-6, pc, 1.0))
    ok = (z > min_depth) & (uv[..., 0] > margin * w) & (uv[..., 0] < (1 - margin) * w)
    return ok & (uv[..., 1] > margin * h) & (uv[..., 1] < (1 - margin) * h)


def generate_views(rng: np.random.Generator, scene: Scene, n_views: int, height: int, width: int,
                   min_visible_m2: float = 4.0, max_tries: int = 200,
                   intrinsics: np.ndarray | None = None) -> list[View]:
    """Camera views on different walls: height 1.5-3 m, pitch 10-40 deg down, fov 50-70 deg
    (or the fixed camera matrix ``intrinsics`` at ``height`` x ``width``, e.g. a Kinect's)."""
    lx, ly, lz = scene.room
    centres = scene.cell_centres()
    clear = scene.clearance_map()
    views: list[View] = []
    walls = list(rng.permutation(4))
    tries = 0
    while len(views) < n_views and tries < max_tries:
        tries += 1
        wall = walls[len(views) % 4]
        off = rng.uniform(0.3, 0.8)
        t = rng.uniform(0.15, 0.85)
        pos_xy = {0: (t * lx, off), 1: (off, t * ly), 2: (t * lx, ly - off), 3: (lx - off, t * ly)}[int(wall)]
        pos = np.array([*pos_xy, rng.uniform(1.5, min(3.0, lz - 0.15))])
        # Keep the camera out of furniture (a tall shelf could swallow it).
        if footprint_distance(scene.geometry, pos[None, :2])[0] < 0.15:
            continue
        target = np.array([lx / 2, ly / 2]) + rng.normal(0, 0.5, 2)
        yaw = float(np.degrees(np.arctan2(*(target - pos[:2])[::-1])) + rng.uniform(-15, 15))
        pitch, fov = float(rng.uniform(10, 40)), float(rng.uniform(50, 70))
        T = look_at_world2cam(pos, yaw, pitch)
        if intrinsics is None:
            K = intrinsics_from_fov(height, width, fov)
        else:
            K = np.asarray(intrinsics, dtype=np.float64)
            fov = float(np.degrees(2 * np.arctan(height / (2 * K[1, 1]))))
        floor = np.concatenate([centres, np.zeros(centres.shape[:2] + (1,))], axis=-1)
        pelvis = floor + np.array([0.0, 0.0, 1.0])
        visible = scene.free & _in_image(K, T, floor, height, width) & _in_image(K, T, pelvis, height, width)
        # The camera stands inside the room: keep people at least 1 m away from it.
        visible &= np.linalg.norm(centres - pos[:2], axis=-1) > 1.0
        visible &= clear >= ROOT_CLEARANCE
        if visible.sum() * GRID_RES ** 2 < min_visible_m2:
            continue
        views.append(View(Camera(pos, yaw, pitch, fov), T, K, visible))
    if len(views) < n_views:
        raise RuntimeError(f"could only place {len(views)} of {n_views} camera views")
    return views
