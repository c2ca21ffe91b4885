"""Builds a small PROX release in the dataset's exact on-disk layout, for the tests.

No real PROX data (nor the licensed SMPL-X model) may be committed, so everything is made
here: calibration json files with distortion and an offset colour camera, ``cam2world``, a
recording whose colour/depth/body-index images are stored mirrored as the Kinect writes them,
PROXD fit pickles, and a tiny SMPL-X-format model file (``SMPLX_MALE.npz``) with the real
file's keys (one of them an object array, as in the released files). Images are small: colour
192x108 (PROX 1920x1080 / 10), depth 128x106 (512x424 / 4), intrinsics scaled alike.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

COLOUR_SIZE = (108, 192)  # (H, W)
DEPTH_SIZE = (106, 128)
COLOUR = {"camera_mtx": [[106.05, 0.0, 95.13], [0.0, 106.04, 53.68], [0.0, 0.0, 1.0]],
          "k": [0.02, -0.04, 0.001, -0.0015, 0.01]}
IR = {"camera_mtx": [[91.6, 0.0, 63.8], [0.0, 91.6, 52.1], [0.0, 0.0, 1.0]],
      "k": [0.09, -0.27, 0.0008, 0.0006, 0.09]}
#: SMPL-X kinematic tree of the 22 body joints (pelvis root), then jaw, eyes and 30 hand joints.
SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
                 15, 15, 15] + [20] * 15 + [21] * 15
#: Rest joints of the test model (pelvis at the origin, y down like the camera), SMPL-X order.
REST22 = np.array([
    [0.0, 0.0, 0.0], [0.09, 0.08, 0.0], [-0.09, 0.08, 0.0], [0.0, -0.1, 0.0],
    [0.1, 0.48, 0.0], [-0.1, 0.48, 0.0], [0.0, -0.22, 0.0], [0.1, 0.88, 0.0], [-0.1, 0.88, 0.0],
    [0.0, -0.3, 0.0], [0.1, 0.93, -0.1], [-0.1, 0.93, -0.1], [0.0, -0.5, 0.0], [0.08, -0.42, 0.0],
    [-0.08, -0.42, 0.0], [0.0, -0.62, 0.0], [0.18, -0.42, 0.0], [-0.18, -0.42, 0.0],
    [0.44, -0.42, 0.0], [-0.44, -0.42, 0.0], [0.68, -0.42, 0.0], [-0.68, -0.42, 0.0]])
FRAME = "s001_frame_{:05d}__00.00.{:02d}.{:03d}"


def rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def rodrigues(v: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(v)
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def view_mtx(R: np.ndarray, t) -> list:
    return np.concatenate([R, np.asarray(t, float)[:, None]], axis=1).tolist()


#: Extrinsics (x_cam = R p + t from a shared calibration frame p), both cameras non-trivial.
IR_R, IR_T = rot("y", -1.0) @ rot("x", 0.5), np.array([0.01, -0.005, 0.002])
COLOUR_R, COLOUR_T = rot("y", 2.0) @ rot("z", 0.7), np.array([-0.052, 0.003, -0.001])


def distort(xy: np.ndarray, k) -> np.ndarray:
    k1, k2, p1, p2, k3 = k
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return np.stack([x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)


def project_cv(cam: dict, X: np.ndarray) -> np.ndarray:
    """OpenCV projection with distortion (pixel centres at integers) of camera points (..., 3)."""
    K = np.asarray(cam["camera_mtx"])
    xd = distort(X[..., :2] / X[..., 2:3], cam["k"])
    return xd * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def smplx_model_arrays(seed: int = 0, n_shape: int = 20) -> dict[str, np.ndarray]:
    """A tiny SMPL-X-format model: each joint regresses exactly one template vertex."""
    rng = np.random.default_rng(seed)
    n_joints = len(SMPLX_PARENTS)
    rest = np.concatenate([REST22, REST22[[15, 15, 15]] + [[0, -0.05, 0.08]] * 3,
                           np.repeat(REST22[[20]], 15, 0), np.repeat(REST22[[21]], 15, 0)])
    extra = rng.normal(0, 0.3, (40, 3))
    v_template = np.concatenate([rest, extra])
    V = v_template.shape[0]
    J_reg = np.zeros((n_joints, V))
    J_reg[np.arange(n_joints), np.arange(n_joints)] = 1.0
    kintree = np.array([[4294967295] + SMPLX_PARENTS[1:], list(range(n_joints))], dtype=np.int64)
    return {
        "v_template": v_template, "shapedirs": rng.normal(0, 0.01, (V, 3, n_shape)),
        "posedirs": np.zeros((V * 3, (n_joints - 1) * 9)), "J_regressor": J_reg,
        "kintree_table": kintree, "weights": np.eye(V, n_joints), "f": np.array([[0, 1, 2]], np.uint32),
        "lmk_faces_idx": np.zeros(51, np.int64), "lmk_bary_coords": np.full((51, 3), 1 / 3),
        "hands_componentsl": np.eye(45), "hands_componentsr": np.eye(45),
        "hands_meanl": np.zeros(45), "hands_meanr": np.zeros(45),
        "joint2num": np.array({"pelvis": 0}, dtype=object),  # an object entry, as the release has
    }


def write_smplx_model(folder: Path, gender: str = "male", **kw) -> dict[str, np.ndarray]:
    m = smplx_model_arrays(**kw)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / f"SMPLX_{gender.upper()}.npz", **m)
    return m


def forward_joints(m: dict, betas, global_orient, body_pose, transl) -> np.ndarray:
    """Independent SMPL-X body-joint kinematics (22 joints), for checking the adapter."""
    betas = np.asarray(betas, float)
    v = m["v_template"] + m["shapedirs"][:, :, :betas.size] @ betas
    J = (m["J_regressor"] @ v)[:22]
    rots = [rodrigues(np.asarray(global_orient, float))] + \
        [rodrigues(r) for r in np.asarray(body_pose, float).reshape(21, 3)]
    G = [None] * 22
    for i in range(22):
        p = SMPLX_PARENTS[i]
        local = np.eye(4)
        local[:3, :3] = rots[i]
        local[:3, 3] = J[i] - (J[p] if p >= 0 else 0)
        G[i] = local if p < 0 else G[p] @ local
    return np.stack([g[:3, 3] for g in G]) + np.asarray(transl, float)


@dataclass
class ProxFixture:
    root: Path
    recording: str
    frames: list[str]
    cam2world: np.ndarray
    params: dict[str, np.ndarray]  # per-frame fit parameters (T, d)
    joints_cam: np.ndarray  # (T, 22, 3) SMPL-X body joints, colour camera (None where no fit)
    model: dict[str, np.ndarray]
    depth_ir: dict[int, np.ndarray] = field(default_factory=dict)  # calibrated view, metres, per frame


def make_prox(root: str | Path, recording: str = "N3Office_00034_01", *, num_frames: int = 80,
              no_fit: tuple[int, ...] = (), model: bool = True, seed: int = 0,
              with_calibration: bool = True) -> ProxFixture:
    """Write a PROX root (or add a recording to one) and return what it holds."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    scene = recording.split("_")[0]
    if with_calibration and not (root / "calibration").is_dir():
        (root / "calibration").mkdir(parents=True)
        for name, cam, R, t in (("Color", COLOUR, COLOUR_R, COLOUR_T), ("IR", IR, IR_R, IR_T)):
            d = dict(cam, view_mtx=view_mtx(R, t), f=[cam["camera_mtx"][0][0], cam["camera_mtx"][1][1]],
                     c=[cam["camera_mtx"][0][2], cam["camera_mtx"][1][2]], R=cv_rvec(R), T=list(t))
            (root / "calibration" / f"{name}.json").write_text(json.dumps(d))
    (root / "cam2world").mkdir(parents=True, exist_ok=True)
    c2w = np.eye(4)
    c2w[:3, :3] = rot("x", -100.0) @ rot("z", 30.0)
    c2w[:3, 3] = [1.5, -0.4, 1.3]
    (root / "cam2world" / f"{scene}.json").write_text(json.dumps(c2w.tolist()))
    m = write_smplx_model(root / "models" / "smplx") if model else smplx_model_arrays()

    rec = root / "recordings" / recording
    for sub in ("Color", "Depth", "BodyIndex"):
        (rec / sub).mkdir(parents=True)
    res = root / "fittings" / "PROXD" / recording / "results"
    res.mkdir(parents=True)
    T = num_frames
    frames = [FRAME.format(i + 1, (i * 33) // 1000, (i * 33) % 1000) for i in range(T)]
    t = np.arange(T)
    params = {
        "betas": np.tile(rng.normal(0, 1, 10), (T, 1)),
        "global_orient": np.stack([[0.05 * np.sin(i / 9), 0.3 + 0.01 * i, 0.02] for i in t]),
        "body_pose": rng.normal(0, 0.15, (T, 63)),
        "transl": np.stack([[-0.3 + 0.01 * i, 0.1, 2.6] for i in t]),
    }
    joints = np.stack([forward_joints(m, params["betas"][i], params["global_orient"][i],
                                      params["body_pose"][i], params["transl"][i]) for i in t])
    fix = ProxFixture(root, recording, frames, c2w, params, joints, m)
    Hc, Wc = COLOUR_SIZE
    Hd, Wd = DEPTH_SIZE
    for i, f in enumerate(frames):
        # Images are drawn in the calibrated view and stored mirrored, as the Kinect writes them.
        # Colour: dark, a bright disc at the (distorted) pelvis projection.
        uv = project_cv(COLOUR, joints[i, 0])
        vv, uu = np.mgrid[0:Hc, 0:Wc]
        img = np.full((Hc, Wc, 3), 30, np.uint8)
        img[(uu - uv[0]) ** 2 + (vv - uv[1]) ** 2 <= 16] = 255
        img[:, :8, 0] = 200  # a red band on the left of the calibrated view
        Image.fromarray(img[:, ::-1]).save(rec / "Color" / f"{f}.jpg", quality=95)
        # Depth (IR view): a slanted wall, a hole, a closer body patch.
        vd, ud = np.mgrid[0:Hd, 0:Wd]
        depth = 2.5 + 0.004 * ud + 0.002 * vd
        depth[:6, :6] = 0.0
        body = (np.abs(ud - 70) < 8) & (np.abs(vd - 50) < 15)
        depth[body] = 1.8
        raw = np.round(depth * 8000).astype(np.uint16)
        Image.fromarray(raw[:, ::-1]).save(rec / "Depth" / f"{f}.png")
        bi = np.where(body, 0, 255).astype(np.uint8)
        Image.fromarray(bi[:, ::-1]).save(rec / "BodyIndex" / f"{f}.png")
        fix.depth_ir[i] = raw.astype(np.float64) / 8000.0
        if i in no_fit:
            continue
        (res / f).mkdir(parents=True)
        fit = {k: params[k][i][None].astype(np.float32) for k in params}
        fit.update(left_hand_pose=np.zeros((1, 12), np.float32), right_hand_pose=np.zeros((1, 12), np.float32),
                   jaw_pose=np.zeros((1, 3), np.float32), leye_pose=np.zeros((1, 3), np.float32),
                   reye_pose=np.zeros((1, 3), np.float32), expression=np.zeros((1, 10), np.float32),
                   pose_embedding=np.zeros((1, 32), np.float32), camera_rotation=np.eye(3)[None].astype(np.float32),
                   camera_translation=np.zeros((1, 3), np.float32))
        with open(res / f / "000.pkl", "wb") as fh:
            pickle.dump(fit, fh)
    return fix


def cv_rvec(R: np.ndarray) -> list:
    """Rotation matrix -> Rodrigues vector (the calibration files' R)."""
    th = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    if th < 1e-12:
        return [0.0, 0.0, 0.0]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(th))
    return (w * th).tolist()
