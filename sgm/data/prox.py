"""PROX adapter: the released folders -> the canonical processed format (``sgm.data.format``).

Raw layout (facts in ``shared/reference/datasets.md``, checked against the public PROX code)::

    <root>/calibration/Color.json, IR.json       camera_mtx (3x3), k (distortion), view_mtx (3x4)
    <root>/cam2world/<Scene>.json                4x4: colour camera (where the fits live) -> scene
    <root>/recordings/<Scene>_<Subject>_<Seq>/Color/<frame>.jpg     1920x1080, mirrored
                                             /Depth/<frame>.png     512x424 uint16, mirrored
                                             /BodyIndex/<frame>.png 512x424, < 255 on the person
    <root>/fittings/PROXD/<recording>/results/<frame>/000.pkl      SMPL-X parameters

What the conversion does, and the choices it makes where the paper and the dataset are silent:

* Mirroring: colour, depth and body-index images are flipped left-right first (the calibration
  and the fits belong to the flipped images, as in PROX's own tools).
* Colour camera: OpenCV pinhole + distortion (``k1 k2 p1 p2 k3``) with pixel centres at integer
  coordinates. The stored condition image is the colour frame *undistorted* to the pinhole
  ``camera_mtx`` (principal point moved by +0.5 px into this project's convention, pixel
  (i, j) covering [j, j+1) x [i, i+1)), box-resized to ``height`` rows, then resampled through
  the distortion model (bilinear); so ``sgm.geometry.project`` with the stored intrinsics is
  exact on the stored image.
* Depth: ``raw / 8 / 1000`` metres. Each valid depth pixel is back-projected with the IR
  camera (its distortion undone iteratively), moved into the colour camera by the two
  ``view_mtx`` (``x_cam = R p + t`` from a shared calibration frame ``p``) and splatted into
  the stored image's pixel grid with the pinhole intrinsics, keeping the nearest point per
  pixel. The stored depth is the colour camera's z; pixels no depth point reaches stay 0
  (no measurement). The person mask is the body index carried with each point.
* Joints (PROX16, ``sgm.skeleton``): from the PROXD fits through the SMPL-X body model with
  ``smplx``'s kinematics (``smplx.lbs``), using the user's model folder ``smplx_dir``
  (``SMPLX_MALE.npz`` / ``SMPLX_FEMALE.npz``, directly or under ``smplx/``; the gender per
  subject as PROX's viewer decides it). The model file is read with ``allow_pickle=False``,
  only its numeric arrays; fit pickles go through the restricted unpickler
  (:func:`sgm.data.gta_im.safe_load_pickle`). Alternatively ``joints_dir`` holds one
  ``<recording>.npz`` per recording with ``frames`` (names) and ``joints`` (T, 16 or >= 22, 3)
  in the colour camera frame. World frame: ``cam2world`` of the scene; ``world2cam`` is its
  inverse (the Kinect does not move).
* Frames without a fit (or with a non-finite one) and jumps in the frame number cut a
  recording into runs; each run of at least ``min_frames`` frames is one sequence (named after
  the recording, ``@<first frame index>`` appended when a recording gives several), shorter
  runs are dropped and counted.
* Condition images at ``0, window_step, ...`` of each run (a window of ``min_frames`` fits
  after). A missing or truncated colour/depth image at such a frame makes the recording bad.
* Bad recordings (missing fits, no cam2world, unreadable images or pickles) are skipped with a
  logged reason, counted in the summary and ``index.json``; nothing converting is a one-line
  ``ValueError`` with nothing written.
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from PIL import Image

from sgm.data.format import Sequence, save_sequence
from sgm.data.gta_im import _SplitRule, safe_load_pickle, split_from_file
from sgm.data.io import SEQUENCE_DIR, atomic_output_dir, conversion_summary, index_entry, write_index
from sgm.skeleton import PROX16_SMPLX

log = logging.getLogger(__name__)

__all__ = ["KinectCamera", "read_camera", "read_kinect_depth", "register_depth", "undistort_colour",
           "SmplxJoints", "gender_of", "convert_prox", "DEPTH_SCALE", "FEMALE_SUBJECTS"]

#: Kinect depth PNG units: raw / 8 / 1000 = metres (PROX's readers).
DEPTH_SCALE = 1.0 / 8000.0
#: PROX subjects fitted with the female model (PROX's ``viz_fitting.py``); the others male.
FEMALE_SUBJECTS = frozenset({162, 3452, 159, 3403})
FPS = 30.0
_BODY_JOINTS = 22  # SMPL-X pelvis + 21 body joints: all PROX16 joints are among them
_CALIB_KEYS = ("camera_mtx", "k", "view_mtx")


class _Skip(Exception):
    """This recording cannot be converted; the message names the file and the reason."""


# ---- cameras -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class KinectCamera:
    """One PROX calibration file: OpenCV intrinsics ``K`` (pixel centres at integers),
    distortion ``dist`` (k1, k2, p1, p2, k3) and ``R, t`` with ``x_cam = R p + t``."""

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray


def read_camera(path: str | os.PathLike) -> KinectCamera:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PROX calibration file does not exist: {path}")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    missing = [k for k in _CALIB_KEYS if not isinstance(d, dict) or k not in d]
    if missing:
        raise ValueError(f"{path}: missing key(s) {missing} (a PROX calibration has {list(_CALIB_KEYS)})")
    try:
        K = np.asarray(d["camera_mtx"], dtype=np.float64)
        k = np.asarray(d["k"], dtype=np.float64).ravel()
        V = np.asarray(d["view_mtx"], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: non-numeric calibration ({e})") from None
    if K.shape != (3, 3) or V.shape not in ((3, 4), (4, 4)) or k.size > 5 or \
            not (np.isfinite(K).all() and np.isfinite(V).all() and np.isfinite(k).all()):
        raise ValueError(f"{path}: expected camera_mtx 3x3, view_mtx 3x4, at most 5 finite distortion "
                         f"coefficients; got {K.shape}, {V.shape}, {k.size}")
    return KinectCamera(K, np.pad(k, (0, 5 - k.size)), V[:3, :3].copy(), V[:3, 3].copy())


def _distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's distortion of normalised coordinates (..., 2)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _undistort(xy_d: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Invert :func:`_distort` by fixed-point iteration (as ``cv2.undistortPoints``, more steps)."""
    k1, k2, p1, p2, k3 = dist
    xy = xy_d.copy()
    for _ in range(iterations):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        xy = np.stack([(xy_d[..., 0] - dx) / radial, (xy_d[..., 1] - dy) / radial], axis=-1)
    return xy


def pinhole_intrinsics(colour: KinectCamera, size: tuple[int, int], out: tuple[int, int]) -> np.ndarray:
    """The stored image's intrinsics: ``camera_mtx`` in this project's pixel convention (+0.5),
    scaled from the colour image ``size`` (H, W) to ``out`` (h, w)."""
    (H, W), (h, w) = size, out
    K = colour.K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    K[0] *= w / W
    K[1] *= h / H
    return K


def register_depth(depth_m: np.ndarray, ir: KinectCamera, colour: KinectCamera, K_out: np.ndarray,
                   out: tuple[int, int], body: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Depth (already mirrored, metres, IR pixels) -> colour-camera z-depth on the stored grid.

    Returns ``(depth (h, w) float32, person (h, w) bool)``; the nearest point wins a pixel,
    pixels without a point are 0 / False. ``body`` (IR pixels, bool) marks the person.
    """
    h, w = out
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    fx, fy, cx, cy = ir.K[0, 0], ir.K[1, 1], ir.K[0, 2], ir.K[1, 2]
    xy = _undistort(np.stack([(u - cx) / fx, (v - cy) / fy], axis=-1), ir.dist)
    cam_ir = np.concatenate([xy * z[:, None], z[:, None]], axis=-1)
    p = (cam_ir - ir.t) @ ir.R  # R^T (x - t): the shared calibration frame
    X = p @ colour.R.T + colour.t
    depth = np.zeros(out, dtype=np.float64)
    person = np.zeros(out, dtype=bool)
    front = X[:, 2] > 1e-6
    X = X[front]
    uu = K_out[0, 0] * X[:, 0] / X[:, 2] + K_out[0, 2]
    vv = K_out[1, 1] * X[:, 1] / X[:, 2] + K_out[1, 2]
    i, j = np.floor(vv).astype(np.int64), np.floor(uu).astype(np.int64)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    i, j, zc = i[inside], j[inside], X[inside, 2]
    if zc.size:
        flat = i * w + j
        order = np.lexsort((zc, flat))  # by pixel, nearest first
        flat, zc = flat[order], zc[order]
        first = np.ones(flat.size, dtype=bool)
        first[1:] = flat[1:] != flat[:-1]
        depth.ravel()[flat[first]] = zc[first]
        if body is not None:
            b = body[v, u][front][inside][order]
            person.ravel()[flat[first]] = b[first]
    return depth.astype(np.float32), person


def undistort_colour(img: Image.Image, colour: KinectCamera, out: tuple[int, int]) -> np.ndarray:
    """Mirrored colour frame -> the pinhole image on the stored grid (h, w, 3) uint8.

    Box-resize first, then resample each stored pixel centre through the distortion model
    (distortion acts on normalised coordinates, so it is the same at every resolution).
    """
    h, w = out
    W, H = img.size
    if (w, h) != (W, H):
        method = Image.Resampling.BOX if h <= H and w <= W else Image.Resampling.BILINEAR
        img = img.resize((w, h), resample=method)
    a = np.asarray(img, dtype=np.float64)
    K = pinhole_intrinsics(colour, (H, W), out)
    vv, uu = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    xy = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1]], axis=-1)
    xd = _distort(xy, colour.dist)
    # Source position in the small image, as array coordinates (centres at integers).
    su = xd[..., 0] * K[0, 0] + K[0, 2] - 0.5
    sv = xd[..., 1] * K[1, 1] + K[1, 2] - 0.5
    su, sv = np.clip(su, 0, w - 1), np.clip(sv, 0, h - 1)
    u0, v0 = np.minimum(np.floor(su).astype(int), w - 2 if w > 1 else 0), \
        np.minimum(np.floor(sv).astype(int), h - 2 if h > 1 else 0)
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    fu, fv = (su - u0)[..., None], (sv - v0)[..., None]
    res = (a[v0, u0] * (1 - fu) * (1 - fv) + a[v0, u1] * fu * (1 - fv)
           + a[v1, u0] * (1 - fu) * fv + a[v1, u1] * fu * fv)
    return np.clip(np.round(res), 0, 255).astype(np.uint8)


def read_kinect_depth(path: str | os.PathLike) -> np.ndarray:
    """A PROX depth PNG (uint16) in metres, float64, NOT yet mirrored."""
    with Image.open(path) as im:
        im.load()
        a = np.asarray(im)
    if a.ndim != 2 or a.dtype.kind not in "ui":
        raise ValueError(f"{path}: expected a single-channel 16-bit depth PNG, got {a.dtype} {a.shape}")
    return a.astype(np.float64) * DEPTH_SCALE


# ---- body model --------------------------------------------------------------------------------
def gender_of(recording: str) -> str:
    """``female`` / ``male`` from the subject id in ``<Scene>_<Subject>_<Seq>`` (PROX's rule)."""
    parts = recording.split("_")
    try:
        subject = int(parts[1])
    except (IndexError, ValueError):
        raise _Skip(f"recording name {recording!r} is not <Scene>_<Subject>_<Seq>") from None
    return "female" if subject in FEMALE_SUBJECTS else "male"


class SmplxJoints:
    """SMPL-X body joints from fit parameters, with ``smplx``'s kinematics (``smplx.lbs``).

    Only the numeric arrays of the licensed model file are read (``allow_pickle=False``):
    ``v_template``, ``shapedirs``, ``J_regressor``, ``kintree_table``. Rest joints are regressed
    from the shaped template (betas and expression, as ``smplx.SMPLX`` does); pose blend shapes
    move vertices only, not joints, so they are not needed.
    """

    def __init__(self, smplx_dir: str | os.PathLike):
        self.dir = Path(smplx_dir)
        if not self.dir.is_dir():
            raise FileNotFoundError(f"prox.smplx_dir={self.dir}: folder does not exist")
        try:
            import smplx.lbs  # noqa: F401
        except ImportError:
            raise ImportError("prox.smplx_dir needs the smplx package: pip install 'sgm[prox]' "
                              "(or pip install smplx)") from None
        self._models: dict[str, dict[str, np.ndarray]] = {}

    def model_file(self, gender: str) -> Path:
        name = f"SMPLX_{gender.upper()}.npz"
        for p in (self.dir / name, self.dir / "smplx" / name):
            if p.is_file():
                return p
        raise FileNotFoundError(f"prox.smplx_dir={self.dir}: no {name} (put the SMPL-X model files "
                                f"in {self.dir} or {self.dir / 'smplx'})")

    def _model(self, gender: str) -> dict[str, np.ndarray]:
        if gender not in self._models:
            path = self.model_file(gender)
            try:
                with np.load(path, allow_pickle=False) as z:
                    m = {k: np.asarray(z[k]) for k in ("v_template", "shapedirs", "J_regressor",
                                                       "kintree_table")}
            except KeyError as e:
                raise ValueError(f"{path}: not an SMPL-X model file (missing {e})") from None
            except ValueError as e:
                raise ValueError(f"{path}: unreadable SMPL-X model file ({e})") from None
            V = m["v_template"].shape[0]
            if m["v_template"].shape != (V, 3) or m["shapedirs"].shape[:2] != (V, 3) or \
                    m["J_regressor"].shape[1] != V or m["J_regressor"].shape[0] < _BODY_JOINTS:
                raise ValueError(f"{path}: SMPL-X arrays have inconsistent shapes")
            self._models[gender] = m
        return self._models[gender]

    def __call__(self, gender: str, params: Mapping[str, np.ndarray]) -> np.ndarray:
        """Fit parameters (arrays (N, d)) -> the 22 body joints (N, 22, 3), camera frame."""
        import torch
        from smplx.lbs import batch_rigid_transform, batch_rodrigues, blend_shapes, vertices2joints

        m = self._model(gender)
        f64 = torch.float64
        betas = torch.as_tensor(params["betas"], dtype=f64)
        N = betas.shape[0]
        sd = m["shapedirs"]
        n_b = betas.shape[1]
        comps, dirs = [betas], [sd[:, :, :n_b]]
        if "expression" in params and params["expression"] is not None:
            expr = torch.as_tensor(params["expression"], dtype=f64).reshape(N, -1)
            start = 300 if sd.shape[2] >= 400 else 10  # smplx.SMPLX's layout of the expression space
            n_e = min(expr.shape[1], sd.shape[2] - start)
            if n_e > 0:
                comps.append(expr[:, :n_e])
                dirs.append(sd[:, :, start:start + n_e])
        shape = torch.cat(comps, dim=1)
        shapedirs = torch.as_tensor(np.concatenate(dirs, axis=2), dtype=f64)
        v = torch.as_tensor(m["v_template"], dtype=f64)[None] + blend_shapes(shape, shapedirs)
        J = vertices2joints(torch.as_tensor(m["J_regressor"][:_BODY_JOINTS], dtype=f64), v)
        pose = torch.cat([torch.as_tensor(params["global_orient"], dtype=f64).reshape(N, 3),
                          torch.as_tensor(params["body_pose"], dtype=f64).reshape(N, 63)], dim=1)
        rot = batch_rodrigues(pose.reshape(-1, 3)).reshape(N, _BODY_JOINTS, 3, 3)
        parents = torch.as_tensor(m["kintree_table"][0, :_BODY_JOINTS].astype(np.int64))
        parents[0] = -1
        posed, _ = batch_rigid_transform(rot, J, parents, dtype=f64)
        transl = torch.as_tensor(params.get("transl", np.zeros((N, 3))), dtype=f64).reshape(N, 1, 3)
        return (posed + transl).numpy()


# ---- recordings --------------------------------------------------------------------------------
_FRAME_NO = re.compile(r"frame_(\d+)")


def _frame_numbers(names: list[str]) -> np.ndarray:
    nums = [_FRAME_NO.search(n) for n in names]
    if all(nums):
        return np.array([int(m.group(1)) for m in nums])
    return np.arange(len(names))


def _read_fit(path: Path) -> dict[str, np.ndarray] | None:
    """One PROXD fit (restricted unpickler); None when absent or not a finite SMPL-X fit."""
    if not path.is_file():
        return None
    try:
        d = safe_load_pickle(path)
    except Exception as e:  # noqa: BLE001 - refused globals included: the recording is bad
        raise _Skip(f"{path}: unreadable fit ({type(e).__name__}: {e})") from None
    if not isinstance(d, Mapping):
        raise _Skip(f"{path}: expected a dict of SMPL-X parameters, got {type(d).__name__}")
    need = {"global_orient": 3, "body_pose": 63, "transl": 3}
    out = {}
    for k, n in need.items():
        a = np.asarray(d.get(k, np.zeros(0)), dtype=np.float64).reshape(-1)
        if a.size != n:
            raise _Skip(f"{path}: key '{k}' has {a.size} values, expected {n}")
        out[k] = a
    out["betas"] = np.asarray(d.get("betas", np.zeros(10)), dtype=np.float64).reshape(-1)
    if d.get("expression") is not None:
        out["expression"] = np.asarray(d["expression"], dtype=np.float64).reshape(-1)
    if not all(np.isfinite(v).all() for v in out.values()):
        return None
    return out


def _joints_from_fits(rec: str, frames: list[str], fits_dir: Path, body: SmplxJoints | None
                      ) -> np.ndarray:
    """(T, 16, 3) PROX16 joints, camera frame; NaN rows where a frame has no fit."""
    if body is None:
        raise _Skip(f"{rec}: no joints source: give prox.smplx_dir (SMPL-X model folder) or "
                    "prox.joints_dir (precomputed joints)")
    res = fits_dir / rec / "results"
    if not res.is_dir():
        raise _Skip(f"{res}: missing PROXD fits for this recording")
    fits = [_read_fit(res / f / "000.pkl") for f in frames]
    have = [i for i, f in enumerate(fits) if f is not None]
    out = np.full((len(frames), len(PROX16_SMPLX), 3), np.nan)
    if not have:
        return out
    nb = max(fits[i]["betas"].size for i in have)
    ne = max((fits[i].get("expression", np.zeros(0)).size for i in have), default=0)

    def stack(k, n):
        return np.stack([np.pad(fits[i].get(k, np.zeros(0)), (0, n - fits[i].get(k, np.zeros(0)).size))
                         for i in have])

    params = {k: stack(k, n) for k, n in (("global_orient", 3), ("body_pose", 63), ("transl", 3),
                                          ("betas", nb))}
    if ne:
        params["expression"] = stack("expression", ne)
    gender = gender_of(rec)
    chunks = [body(gender, {k: v[s:s + 512] for k, v in params.items()}) for s in range(0, len(have), 512)]
    out[have] = np.concatenate(chunks)[:, list(PROX16_SMPLX)]
    return out


def _joints_from_file(rec: str, frames: list[str], joints_dir: Path) -> np.ndarray:
    path = joints_dir / f"{rec}.npz"
    if not path.is_file():
        raise _Skip(f"{path}: missing precomputed joints for this recording")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [str(x) for x in z["frames"]]
            J = np.asarray(z["joints"], dtype=np.float64)
    except Exception as e:  # noqa: BLE001
        raise _Skip(f"{path}: unreadable joints file ({type(e).__name__}: {e}); expected keys "
                    "'frames' (names) and 'joints' (T, 16 or >= 22, 3)") from None
    if J.ndim != 3 or J.shape[0] != len(names) or J.shape[2] != 3 or \
            not (J.shape[1] == len(PROX16_SMPLX) or J.shape[1] >= _BODY_JOINTS):
        raise _Skip(f"{path}: 'joints' has shape {J.shape}, expected ({len(names)}, 16 or >= 22, 3)")
    if J.shape[1] != len(PROX16_SMPLX):
        J = J[:, list(PROX16_SMPLX)]
    at = {n: i for i, n in enumerate(names)}
    out = np.full((len(frames), len(PROX16_SMPLX), 3), np.nan)
    for t, f in enumerate(frames):
        if f in at:
            out[t] = J[at[f]]
    return out


def _runs(ok: np.ndarray, numbers: np.ndarray) -> list[tuple[int, int]]:
    """Maximal [start, stop) runs of consecutive ok frames without a jump in the frame number."""
    runs, start = [], None
    for t in range(len(ok) + 1):
        cont = t < len(ok) and ok[t] and (start is None or numbers[t] == numbers[t - 1] + 1)
        if start is not None and not cont:
            runs.append((start, t))
            start = None
        if t < len(ok) and ok[t] and start is None:
            start = t
    return runs


def _open_rgb(path: Path) -> Image.Image:
    if not path.is_file():
        raise _Skip(f"{path}: missing colour image")
    try:
        with Image.open(path) as im:
            im.load()
            return im.convert("RGB").transpose(Image.Transpose.FLIP_LEFT_RIGHT)
    except Exception as e:  # noqa: BLE001 - truncated/corrupt images
        raise _Skip(f"{path}: unreadable colour image ({type(e).__name__}: {e})") from None


def _open_depth(path: Path) -> np.ndarray:
    if not path.is_file():
        raise _Skip(f"{path}: missing depth image")
    try:
        return read_kinect_depth(path)[:, ::-1]
    except Exception as e:  # noqa: BLE001
        raise _Skip(f"{path}: unreadable depth image ({type(e).__name__}: {e})") from None


def _open_body(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        with Image.open(path) as im:
            im.load()
            a = np.asarray(im.convert("L"))[:, ::-1]
    except Exception as e:  # noqa: BLE001
        raise _Skip(f"{path}: unreadable body-index image ({type(e).__name__}: {e})") from None
    if a.shape != shape:
        raise _Skip(f"{path}: size {a.shape[1]}x{a.shape[0]} differs from the depth image's")
    return a < 255


def _convert_recording(rec_dir: Path, root: Path, *, ir: KinectCamera, colour: KinectCamera,
                       height: int | None, window_step: int, min_frames: int,
                       body: SmplxJoints | None, joints_dir: Path | None) -> tuple[list[Sequence], dict]:
    rec = rec_dir.name
    scene = rec.split("_")[0]
    c2w_path = root / "cam2world" / f"{scene}.json"
    if not c2w_path.is_file():
        raise _Skip(f"{c2w_path}: missing (the scene's camera-to-world transform)")
    try:
        cam2world = np.asarray(json.loads(c2w_path.read_text()), dtype=np.float64)
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise _Skip(f"{c2w_path}: unreadable ({e})") from None
    if cam2world.shape != (4, 4) or not np.isfinite(cam2world).all() or \
            abs(np.linalg.det(cam2world[:3, :3]) - 1) > 1e-3:
        raise _Skip(f"{c2w_path}: expected a 4x4 rigid transform, got shape {cam2world.shape}")
    frames = sorted(p.stem for p in (rec_dir / "Color").glob("*.jpg"))
    if not frames:
        raise _Skip(f"{rec_dir / 'Color'}: no colour frames")
    if joints_dir is not None:
        cam_joints = _joints_from_file(rec, frames, joints_dir)
        source = "file"
    else:
        cam_joints = _joints_from_fits(rec, frames, root / "fittings" / "PROXD", body)
        source = "smplx"
    ok = np.isfinite(cam_joints).all(axis=(1, 2))
    if not ok.any():
        where = joints_dir / f"{rec}.npz" if joints_dir is not None else root / "fittings" / "PROXD" / rec
        raise _Skip(f"{where}: no frame of this recording has a fit (finite joints)")
    runs = _runs(ok, _frame_numbers(frames))
    kept = [(a, b) for a, b in runs if b - a >= min_frames]
    stats = {"frames": len(frames), "frames_without_fit": int((~ok).sum()), "runs": len(runs),
             "runs_too_short": len(runs) - len(kept)}
    if not kept:
        raise _Skip(f"{rec}: no run of {min_frames} consecutive fitted frames (longest "
                    f"{max(b - a for a, b in runs)}; {stats['frames_without_fit']} of {len(frames)} frames "
                    "without a fit)")
    world2cam = np.linalg.inv(cam2world)
    seqs = []
    size = out = K_out = None
    for a, b in kept:
        starts = list(range(0, (b - a) - min_frames + 1, window_step))
        rgbs, depths, masks = [], [], []
        for s in starts:
            f = frames[a + s]
            img = _open_rgb(rec_dir / "Color" / f"{f}.jpg")
            if size is None:
                W, H = img.size
                size = (H, W)
                out = (H, W) if height is None else (int(height), max(1, int(round(W * height / H))))
                K_out = pinhole_intrinsics(colour, size, out)
            elif img.size != (size[1], size[0]):
                raise _Skip(f"{rec_dir / 'Color' / f}.jpg: size {img.size[0]}x{img.size[1]} differs from "
                            f"the recording's {size[1]}x{size[0]}")
            rgbs.append(undistort_colour(img, colour, out))
            d = _open_depth(rec_dir / "Depth" / f"{f}.png")
            bi = _open_body(rec_dir / "BodyIndex" / f"{f}.png", d.shape)
            dep, person = register_depth(d, ir, colour, K_out, out, bi)
            depths.append(dep)
            masks.append(person)
        name = rec if len(kept) == 1 else f"{rec}@{a:05d}"
        jc = cam_joints[a:b]
        jw = jc @ cam2world[:3, :3].T + cam2world[:3, 3]
        seqs.append(Sequence(
            name=name, joints_world=jw.astype(np.float32), joint_set="PROX16", fps=FPS,
            world2cam=world2cam, intrinsics=K_out, image_frames=np.asarray(starts, dtype=np.int32),
            rgb=np.stack(rgbs), depth=np.stack(depths), scene_id=scene, split="train",
            person_mask=np.stack(masks),
            meta={"source": "prox", "recording": rec, "first_frame": frames[a], "first_index": a,
                  "joints_from": source, "gender": gender_of(rec)},
        ))
    return seqs, stats


def find_recordings(root: Path) -> list[Path]:
    rec_root = root / "recordings"
    if not root.is_dir():
        raise FileNotFoundError(f"PROX root does not exist: {root}")
    if not rec_root.is_dir():
        raise ValueError(f"not a PROX root: {root} (no recordings/ folder)")
    recs = sorted(p for p in rec_root.iterdir() if p.is_dir() and (p / "Color").is_dir())
    if not recs:
        raise ValueError(f"not a PROX root: {root} (no recordings/*/Color)")
    return recs


def convert_prox(raw: str | os.PathLike, out: str | os.PathLike, *, smplx_dir: str | os.PathLike | None = None,
                 joints_dir: str | os.PathLike | None = None, height: int | None = 180,
                 window_step: int = 5, min_frames: int = 65,
                 splits: Mapping[str, Iterable] | None = None, split_file: str | os.PathLike | None = None,
                 default_split: str = "train", recordings: Iterable[str] | None = None,
                 overwrite: bool = False, progress: bool = True) -> dict[str, Any]:
    """Convert a PROX release at ``raw`` into a processed root at ``out`` (see the module doc).

    Joints come from ``smplx_dir`` (with the PROXD fits) or ``joints_dir``; exactly one is
    needed. ``splits`` maps split -> scene names / sequence names; ``split_file`` is a split
    file such as ``splits/prox_paper.yaml``. ``recordings`` restricts the conversion to those
    recording names. Returns a summary like :func:`sgm.data.gta_im.convert_gta_im`'s.
    """
    if height is not None and (int(height) != height or height < 1):
        raise ValueError(f"prox.height must be a positive integer or null, got {height!r}")
    for k, v in (("window_step", window_step), ("min_frames", min_frames)):
        if int(v) != v or v < 1:
            raise ValueError(f"prox.{k} must be a positive integer, got {v!r}")
    if (smplx_dir is None) == (joints_dir is None):
        raise ValueError("give exactly one of prox.smplx_dir (the SMPL-X model folder, used with the "
                         "PROXD fits) and prox.joints_dir (precomputed joints per recording)")
    if splits and split_file:
        raise ValueError("give prox.splits or prox.split_file, not both")
    root = Path(raw).resolve()
    recs = find_recordings(root)
    if recordings:
        want = {str(r) for r in recordings}
        unknown = sorted(want - {r.name for r in recs})
        if unknown:
            raise ValueError(f"prox.recordings: not in {root / 'recordings'}: {unknown}")
        recs = [r for r in recs if r.name in want]
    ir = read_camera(root / "calibration" / "IR.json")
    colour = read_camera(root / "calibration" / "Color.json")
    body = SmplxJoints(smplx_dir) if smplx_dir is not None else None
    if body is not None:
        for g in sorted({gender_of(r.name) for r in recs if len(r.name.split("_")) > 1
                         and r.name.split("_")[1].isdigit()}):
            body.model_file(g)  # fail before converting anything
    jdir = Path(joints_dir) if joints_dir is not None else None
    if jdir is not None and not jdir.is_dir():
        raise FileNotFoundError(f"prox.joints_dir={jdir}: folder does not exist")
    if split_file:
        splits = split_from_file(split_file, {r.name: r.name.split("_")[0] for r in recs},
                                 label="prox.split_file")
    split_of = _SplitRule(splits, default_split)

    from tqdm.auto import tqdm

    entries, skipped, stats = [], {}, {}
    with atomic_output_dir(out, overwrite) as tmp:
        (tmp / SEQUENCE_DIR).mkdir()
        for rec_dir in tqdm(recs, desc="PROX", unit="rec", disable=not progress):
            try:
                seqs, st = _convert_recording(rec_dir, root, ir=ir, colour=colour, height=height,
                                              window_step=int(window_step), min_frames=int(min_frames),
                                              body=body, joints_dir=jdir)
            except _Skip as e:
                skipped[rec_dir.name] = str(e)
                log.warning("skipping PROX recording %s: %s", rec_dir.name, e)
                continue
            stats[rec_dir.name] = st
            for seq in seqs:
                seq.split = split_of(seq.meta["recording"], seq.scene_id)
                rel = f"{SEQUENCE_DIR}/{seq.name}.npz"
                save_sequence(seq, tmp / rel)
                entries.append(index_entry(seq, rel))
        if not entries:
            first = next(iter(skipped.items()))
            raise ValueError(f"no PROX recording converted from {root}: all {len(skipped)} skipped "
                             f"(first: {first[0]}: {first[1]})".replace("\n", " "))
        info = {
            "raw": str(root), "height": height, "window_step": int(window_step), "fps": FPS,
            "min_frames": int(min_frames), "default_split": default_split,
            "joints_from": "smplx" if body is not None else "file",
            "split_file": None if not split_file else str(Path(split_file).resolve()),
            "splits": {k: [str(i) for i in ([v] if isinstance(v, str) else v)] for k, v in (splits or {}).items()},
            "num_converted": len(entries), "num_skipped": len(skipped), "skipped": skipped,
            "recordings": stats,
            "rgb": "mirrored, undistorted to the pinhole camera_mtx, box-resized",
            "depth": "mirrored, registered into the colour camera (nearest point per pixel), colour z",
        }
        write_index(tmp, "prox", entries, info)
    return conversion_summary(out, "prox", entries, skipped, recordings=stats)
