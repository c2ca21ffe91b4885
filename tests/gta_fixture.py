"""Builds small GTA-IM sequences in the dataset's exact raw on-disk layout, for the tests.

No real GTA-IM data may be committed, so everything here is synthetic: a 21-joint stick figure
walking in front of a (slowly panning) camera, random depths encoded the way GTA-IM encodes
them, an instance-id image with a disc around the projected head, and the two pickles.
Images are small ("full" resolution 192x108 by default, intrinsics scaled accordingly).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

#: Rough standing pose, body frame (x right, y forward, z up), metres, GTA-IM joint order.
_POSE21 = np.array([
    [0.00, 0.00, 1.70],  # head
    [0.00, 0.00, 1.55],  # neck
    [0.08, 0.00, 1.50],  # right_clavicle
    [0.20, 0.00, 1.45],  # right_shoulder
    [0.25, 0.00, 1.20],  # right_elbow
    [0.28, 0.05, 0.95],  # right_wrist
    [-0.08, 0.00, 1.50],  # left_clavicle
    [-0.20, 0.00, 1.45],  # left_shoulder
    [-0.25, 0.00, 1.20],  # left_elbow
    [-0.28, 0.05, 0.95],  # left_wrist
    [0.00, 0.00, 1.40],  # spine0
    [0.00, 0.00, 1.30],  # spine1
    [0.00, 0.00, 1.20],  # spine2
    [0.00, 0.00, 1.10],  # spine3
    [0.00, 0.00, 1.00],  # spine4 (root)
    [0.10, 0.00, 0.95],  # right_hip
    [0.10, 0.02, 0.50],  # right_knee
    [0.10, 0.00, 0.08],  # right_ankle
    [-0.10, 0.00, 0.95],  # left_hip
    [-0.10, 0.02, 0.50],  # left_knee
    [-0.10, 0.00, 0.08],  # left_ankle
])

PERSON_ID = 0x00A1B2  # instance id of the person in the _id.png (encoded B + 256 G + 65536 R)
OTHER_ID = 0x030201  # another object
BACKGROUND_ID = 0x000001


@dataclass
class GtaFixture:
    """What was written, for the tests to compare against (all at full resolution)."""

    path: Path
    joints_world: np.ndarray  # (T, 21, 3)
    joints_cam: np.ndarray  # (T, 21, 3)
    joints_2d: np.ndarray  # (T, 21, 2)
    world2cam_col: np.ndarray  # (T, 4, 4) column-vector convention
    intrinsics: np.ndarray  # (3, 3) at full resolution (the npz holds one copy per frame)
    size: tuple[int, int]  # (H, W)
    near: np.ndarray  # (T,)
    far: np.ndarray  # (T,)
    depth_target: dict[int, np.ndarray]  # frame -> continuous depth the encoder aimed at
    depth_true: dict[int, np.ndarray]  # frame -> exact depth of the stored integer code
    depth_code: dict[int, np.ndarray]  # frame -> the integer code v
    person_mask: dict[int, np.ndarray]  # frame -> (H, W) bool, the person's pixels
    room: str


def encode_depth(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """Invert GTA-IM's decoding: integer code v (uint32) of metric depth; depth 0 -> v 0."""
    d = np.asarray(depth, dtype=np.float64)
    v = np.zeros(d.shape, dtype=np.uint32)
    ok = d > 0
    ndc = (near * far / d[ok] - near) / (far - near)
    v[ok] = np.clip(np.round(50.0 / ndc), 1, 2**24 - 1).astype(np.uint32)
    return v


def decode_code(v: np.ndarray, near: float, far: float) -> np.ndarray:
    """Exact (float64) depth of integer codes v; 0 -> 0."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros_like(v)
    ok = v > 0
    out[ok] = near * far / (near + (50.0 / v[ok]) * (far - near))
    return out


def code_to_rgb(v: np.ndarray) -> np.ndarray:
    """24-bit code -> (H, W, 3) uint8 in RGB order (R = high byte, B = low byte)."""
    v = np.asarray(v, dtype=np.uint32)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=-1).astype(np.uint8)


def _look_at(position, target) -> np.ndarray:
    """Column-vector world (z up) -> OpenCV camera transform."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    fwd = target - position
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ position
    return T


def make_gta_im_sequence(
    dir: str | Path,
    name: str = "2020-06-10-21-47-45",
    *,
    num_frames: int = 80,
    size: tuple[int, int] = (108, 192),
    fov_deg: float = 50.0,
    room: str | int = "r001",
    near_far: str = "pickle",  # "pickle" | "no_far" | "no_clips" | "no_pickle"
    image_frames: str = "windows",  # "windows" (every 5th frame) | "all"
    seed: int = 0,
    intrinsics: str = "per_frame",  # "per_frame" (T, 3, 3) as gen_npz.py | "single" (3, 3) | "zoom"
    realtime: str = "dict",  # "dict" (frames + setting) | "no_setting" | "list" | "none"
) -> GtaFixture:
    """Write one GTA-IM sequence folder ``dir/name`` and return what it contains.

    ``info_frames.npz`` holds exactly what the official ``gen_npz.py`` saves: ``joints_2d``
    (T, 21, 2), ``joints_3d_cam`` (T, 21, 3), ``joints_3d_world`` (T, 21, 3), ``world2cam_trans``
    (T, 4, 4) in the row-vector convention (``X_cam_h = X_world_h @ M``) and ``intrinsics``
    (T, 3, 3), one matrix per frame, all float64 (``np.savez``, uncompressed). ``realtimeinfo.gz``
    is a plain pickle: ``gen_npz.py``'s dict with ``'frames'`` (per-frame dicts with ``'time'``),
    here optionally with ``['setting']['room']``, or the capture tools' plain list of frames.
    """
    rng = np.random.default_rng(seed)
    H, W = size
    path = Path(dir) / name
    path.mkdir(parents=True, exist_ok=False)
    T = num_frames

    f = H / (2.0 * np.tan(np.deg2rad(fov_deg) / 2.0))
    K = np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]])

    # The person walks along +x in front of a camera that slowly pans to follow.
    t = np.arange(T)
    root_xy = np.stack([-0.8 + 1.6 * t / T, 4.0 + 0.1 * np.sin(t / 7.0)], axis=-1)
    joints_world = np.repeat(_POSE21[None], T, axis=0).copy()
    joints_world[:, :, :2] += root_xy[:, None, :]
    joints_world += rng.normal(0.0, 0.01, joints_world.shape)
    cam_pos = np.array([0.3, -1.0, 1.6])
    world2cam_col = np.stack([_look_at(cam_pos, [0.2 * np.sin(i / 20.0), 4.0, 1.1]) for i in t])
    world2cam_trans = np.transpose(world2cam_col, (0, 2, 1))  # GTA-IM's row-vector matrices
    jh = np.concatenate([joints_world, np.ones((T, 21, 1))], axis=-1)
    joints_cam = np.einsum("tkj,tji->tki", jh, world2cam_trans)[..., :3]  # X_cam_h = X_world_h @ M
    uvz = joints_cam @ K.T
    joints_2d = uvz[..., :2] / uvz[..., 2:3]

    Ks = np.repeat(K[None], T, axis=0)  # gen_npz.py appends one matrix per frame
    if intrinsics == "zoom":
        Ks[T // 2:, 0, 0] *= 1.1
        Ks[T // 2:, 1, 1] *= 1.1
    np.savez(path / "info_frames.npz", joints_2d=joints_2d, joints_3d_cam=joints_cam,
             joints_3d_world=joints_world, world2cam_trans=world2cam_trans,
             intrinsics=K if intrinsics == "single" else Ks)

    near = np.full(T, 0.15)
    far = np.where(t % 2 == 0, 800.0, 1000.0)  # per-frame clips (the decoder must use each)
    info = []
    for i in range(T):
        d = {"head": joints_world[i, 0].tolist(), "cam_pos": np.asarray(cam_pos, dtype=np.float32),
             "cam_rot": [0.0, 0.0, float(i)], "cam_field_of_view": fov_deg}
        if near_far in ("pickle", "no_far"):
            d["cam_near_clip"] = float(near[i])
        if near_far == "pickle":
            d["cam_far_clip"] = float(far[i])
        info.append(d)
    if near_far == "no_far":
        far = np.full(T, 800.0)
    elif near_far in ("no_clips", "no_pickle"):
        near, far = np.full(T, 0.15), np.full(T, 800.0)
    if near_far != "no_pickle":
        with open(path / "info_frames.pickle", "wb") as fh:
            pickle.dump(info, fh)
    frames_raw = [{"time": 1000 * i // 30, "head": joints_world[i, 0].tolist(),
                   "cam_near_clip": float(near[i]), "cam_field_of_view": fov_deg} for i in range(T)]
    rt = {"dict": {"frames": frames_raw, "setting": {"room": room, "weather": "clear"}},
          "no_setting": {"frames": frames_raw}, "list": frames_raw}.get(realtime)
    if rt is not None:
        with open(path / "realtimeinfo.gz", "wb") as fh:  # a plain pickle despite its name
            pickle.dump(rt, fh)

    frames = range(0, T, 5) if image_frames == "windows" else range(T)
    vv, uu = np.mgrid[0:H, 0:W]
    fx_grad = (uu * 255 // max(W - 1, 1)).astype(np.uint8)
    fy_grad = (vv * 255 // max(H - 1, 1)).astype(np.uint8)
    fix = GtaFixture(path, joints_world, joints_cam, joints_2d, world2cam_col, K, (H, W), near, far,
                     {}, {}, {}, {}, str(room))
    for i in frames:
        rgb = np.stack([fx_grad, fy_grad, np.full((H, W), 60, np.uint8)], axis=-1)
        Image.fromarray(rgb).save(path / f"{i:05d}.jpg", quality=95)

        depth = rng.uniform(1.0, 20.0, (H, W))
        depth[: H // 4, : W // 4] = 5.0  # a patch at exactly 5 m
        depth[0, :3] = 0.0  # no measurement
        v = encode_depth(depth, near[i], far[i])
        Image.fromarray(code_to_rgb(v)).save(path / f"{i:05d}.png")
        fix.depth_target[i], fix.depth_code[i] = depth, v
        fix.depth_true[i] = decode_code(v, near[i], far[i])

        ids = np.full((H, W), BACKGROUND_ID, np.uint32)
        ids[H - 10:, :] = OTHER_ID
        u0, v0 = joints_2d[i, 0]
        r = 0.08 * f / joints_cam[i, 0, 2] * 3
        disc = (uu + 0.5 - u0) ** 2 + (vv + 0.5 - v0) ** 2 <= r * r
        ids[disc] = PERSON_ID
        Image.fromarray(code_to_rgb(ids)).save(path / f"{i:05d}_id.png")
        fix.person_mask[i] = disc
    return fix
