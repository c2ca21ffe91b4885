"""Hand-made canonical sequences and a small processed root for the window/DataModule tests.

A GTA19 stick figure walks in front of a camera (world z up, floor z = 0). Images carry a smooth
colour pattern; depth is a smooth plane-like map with a hole (0 = no measurement) in the
top-left corner and the person's pixels set nearer, marked in ``person_mask``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgm.data.format import Sequence, save_sequence
from sgm.data.io import index_entry, write_index
from sgm.geometry import intrinsics_from_fov, look_at_world2cam, pixel_centres, project, transform_points
from sgm.skeleton import GTA19

FPS = 30.0
H, W = 60, 80
ROOT_HEIGHT = 0.95

# Joint offsets from the root in a person frame (x forward, y left, z up), metres.
_OFFSETS = {
    "head": (0, 0, 0.65), "neck": (0, 0, 0.5),
    "right_clavicle": (0, -0.05, 0.48), "right_shoulder": (0, -0.2, 0.45),
    "right_elbow": (0, -0.22, 0.2), "right_wrist": (0, -0.22, -0.05),
    "left_clavicle": (0, 0.05, 0.48), "left_shoulder": (0, 0.2, 0.45),
    "left_elbow": (0, 0.22, 0.2), "left_wrist": (0, 0.22, -0.05),
    "spine0": (0, 0, 0.35), "spine2": (0, 0, 0.2), "spine4": (0, 0, 0),
    "right_hip": (0, -0.1, -0.05), "right_knee": (0, -0.1, -0.5), "right_ankle": (0, -0.1, -0.9),
    "left_hip": (0, 0.1, -0.05), "left_knee": (0, 0.1, -0.5), "left_ankle": (0, 0.1, -0.9),
}
_SWING = {"right_wrist": 1, "left_wrist": -1, "right_elbow": 0.5, "left_elbow": -0.5,
          "right_ankle": -1, "left_ankle": 1, "right_knee": -0.5, "left_knee": 0.5}


def default_camera(position=(0.0, 0.0, 1.5), yaw_deg: float = 0.0, pitch_deg: float = 10.0) -> np.ndarray:
    return look_at_world2cam(np.asarray(position, dtype=np.float64), yaw_deg, pitch_deg)


def default_intrinsics(h: int = H, w: int = W, fov_deg: float = 60.0) -> np.ndarray:
    return intrinsics_from_fov(h, w, fov_deg)


def body(roots: np.ndarray, headings: np.ndarray, phase_rate: float = 2 * np.pi / 30) -> np.ndarray:
    """(T, 19, 3) float32 joints for root positions (T, 3) and headings (T,) radians."""
    T = roots.shape[0]
    off = np.array([_OFFSETS[n] for n in GTA19.names], dtype=np.float64)  # (J, 3)
    swing = np.array([_SWING.get(n, 0.0) for n in GTA19.names])
    local = np.repeat(off[None], T, axis=0)
    local[:, :, 0] += 0.15 * np.sin(phase_rate * np.arange(T))[:, None] * swing[None]
    c, s = np.cos(headings), np.sin(headings)
    x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1]
    y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
    return (np.stack([x, y, local[..., 2]], axis=-1) + roots[:, None]).astype(np.float32)


def line_motion(T: int, start=(2.5, -1.0), end=(5.0, 1.0)) -> np.ndarray:
    a = np.linspace(0.0, 1.0, T)[:, None]
    xy = (1 - a) * np.asarray(start, float) + a * np.asarray(end, float)
    roots = np.concatenate([xy, np.full((T, 1), ROOT_HEIGHT)], axis=1)
    heading = np.full(T, np.arctan2(end[1] - start[1], end[0] - start[0]))
    return body(roots, heading)


def circle_motion(T: int, centre=(4.0, 0.0), radius: float = 1.0, turns: float = 1.0) -> np.ndarray:
    ang = np.linspace(0.0, 2 * np.pi * turns, T)
    roots = np.stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang),
                      np.full(T, ROOT_HEIGHT)], axis=1)
    return body(roots, ang + np.pi / 2)


def smooth_rgb(h: int, w: int, seed: float = 0.0) -> np.ndarray:
    """(h, w, 3) uint8 smooth pattern: red ramps in u, green ramps in v, blue is a slow wave."""
    uv = pixel_centres(h, w)
    r = 10 + 235 * uv[..., 0] / w
    g = 10 + 235 * uv[..., 1] / h
    b = 128 + 100 * np.sin(2 * np.pi * (uv[..., 0] / w + uv[..., 1] / h) + seed)
    return np.clip(np.round(np.stack([r, g, b], axis=-1)), 0, 255).astype(np.uint8)


def scene_depth(h: int, w: int) -> np.ndarray:
    """Smooth depth (float32 metres) with a 4x4 hole (0) in the top-left corner."""
    uv = pixel_centres(h, w)
    d = (3.0 + 4.0 * uv[..., 1] / h + 0.5 * uv[..., 0] / w).astype(np.float32)
    d[:4, :4] = 0.0
    return d


def person_pixels(K: np.ndarray, joints_cam: np.ndarray, h: int, w: int, radius_px: float = 4.0) -> np.ndarray:
    """(h, w) bool: pixels within ``radius_px`` of any projected joint (in front of the camera)."""
    uv = pixel_centres(h, w).reshape(-1, 2)
    pts = joints_cam[joints_cam[:, 2] > 0.1]
    if len(pts) == 0:
        return np.zeros((h, w), bool)
    pj = project(K, pts.astype(np.float64))
    d2 = ((uv[:, None] - pj[None]) ** 2).sum(-1).min(1)
    return (d2 <= radius_px ** 2).reshape(h, w)


def make_sequence(name: str, joints_world: np.ndarray, *, scene_id: str = "roomA", split: str = "train",
                  world2cam: np.ndarray | None = None, intrinsics: np.ndarray | None = None,
                  image_frames: np.ndarray | None = None, h: int = H, w: int = W, fps: float = FPS,
                  with_mask: bool = True) -> Sequence:
    """A canonical Sequence. ``image_frames`` None = one static image (drawn at frame 0).

    ``world2cam`` may be (4, 4) or (T, 4, 4). Person pixels get depth 1 m nearer than the scene.
    """
    world2cam = default_camera() if world2cam is None else np.asarray(world2cam, dtype=np.float64)
    K = default_intrinsics(h, w) if intrinsics is None else np.asarray(intrinsics, dtype=np.float64)
    frames = np.array([-1], np.int32) if image_frames is None else np.asarray(image_frames, np.int32)
    draw = [0] if image_frames is None else list(frames)
    rgb, depth, mask = [], [], []
    for k, f in enumerate(draw):
        Wf = world2cam if world2cam.ndim == 2 else world2cam[f]
        jc = transform_points(Wf, joints_world[f].astype(np.float64))
        m = person_pixels(K, jc, h, w)
        d = scene_depth(h, w)
        d[m] = np.maximum(d[m] - 1.0, 0.5)
        rgb.append(smooth_rgb(h, w, seed=0.3 * k))
        depth.append(d)
        mask.append(m)
    return Sequence(
        name=name, joints_world=np.ascontiguousarray(joints_world, dtype=np.float32), joint_set="GTA19",
        fps=float(fps), world2cam=world2cam, intrinsics=K, image_frames=frames,
        rgb=np.stack(rgb), depth=np.stack(depth), scene_id=scene_id, split=split,
        person_mask=np.stack(mask) if with_mask else None,
    )


def write_root(root: str | Path, sequences: list[Sequence], source: str = "fixture") -> Path:
    """Write ``sequences`` as a processed root (``sequences/<name>.npz`` + ``index.json``)."""
    root = Path(root)
    (root / "sequences").mkdir(parents=True, exist_ok=True)
    entries = []
    for seq in sequences:
        file = f"sequences/{seq.name}.npz"
        save_sequence(seq, root / file)
        entries.append(index_entry(seq, file))
    write_index(root, source, entries, {"fixture": True})
    return root


def default_sequences(T: int = 80) -> list[Sequence]:
    """train: a line walk, a circle walk (other scene), a per-frame-camera walk with images every
    2nd frame; val: a line walk; test: a circle walk. No ``test_view`` split."""
    moving = np.stack([default_camera(position=(0.0, 0.02 * t, 1.5), yaw_deg=0.5 * t) for t in range(T)])
    return [
        make_sequence("train_line", line_motion(T), scene_id="roomA", split="train"),
        make_sequence("train_circle", circle_motion(T), scene_id="roomB", split="train"),
        make_sequence("train_moving", line_motion(T, (3.0, 0.5), (4.0, -0.5)), scene_id="roomA", split="train",
                      world2cam=moving, image_frames=np.arange(0, T, 2)),
        make_sequence("val_line", line_motion(T, (4.0, 1.0), (2.5, -0.5)), scene_id="roomB", split="val"),
        make_sequence("test_circle", circle_motion(T, centre=(3.5, 0.3), radius=0.7), scene_id="roomC", split="test"),
    ]


def build_fixture_root(root: str | Path, T: int = 80) -> Path:
    return write_root(root, default_sequences(T))
