"""The canonical processed sequence format (version 1), one ``.npz`` file per sequence.

Every data source (the synthetic benchmark, GTA-IM, later PROX) is converted into this format;
everything downstream (windows, the DataModule, metrics) reads only this. The full field list,
with shapes, units and conventions, is in ``docs/data_format.md``. Files are written with
``numpy.savez_compressed`` and read with ``allow_pickle=False``: no field is a Python object.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sgm.skeleton import JOINT_SETS

FORMAT_VERSION = 1
SPLITS = ("train", "val", "test", "test_view")

#: Semantic classes of synthetic scene boxes (``SceneGeometry.box_class``).
BOX_CLASSES = ("table", "chair_seat", "chair_back", "sofa_seat", "sofa_back", "shelf", "cabinet", "obstacle")


class DataFormatError(ValueError):
    """A processed sequence file is malformed: the message names the file and the field."""

    def __init__(self, path: str | os.PathLike | None, field_name: str | None, problem: str):
        self.path = None if path is None else str(path)
        self.field = field_name
        where = f"{self.path}: " if self.path else ""
        what = f"field '{field_name}': " if field_name else ""
        super().__init__(f"{where}{what}{problem}")


@dataclass
class SceneGeometry:
    """Exact scene geometry of a synthetic sequence, world frame, z up, floor at z = 0.

    The room is the box [0, Lx] x [0, Ly] x [0, Lz] seen from inside (its walls, floor and
    ceiling); furniture is a set of axis-aligned boxes ``[xmin, ymin, zmin, xmax, ymax, zmax]``.
    """

    room_size: np.ndarray  # (3,) float64: Lx, Ly, Lz
    boxes: np.ndarray  # (N, 6) float64
    box_class: np.ndarray  # (N,) int16, index into BOX_CLASSES


@dataclass
class Camera:
    """The synthetic camera: position (world), yaw/pitch in degrees, vertical fov in degrees."""

    position: np.ndarray  # (3,)
    yaw_deg: float
    pitch_deg: float
    fov_deg: float


@dataclass
class Sequence:
    """One processed motion sequence in a scene, as stored on disk (see docs/data_format.md)."""

    name: str
    joints_world: np.ndarray  # (T, J, 3) float32, metres
    joint_set: str
    fps: float
    world2cam: np.ndarray  # (4, 4) or (T, 4, 4) float64, column-vector convention
    intrinsics: np.ndarray  # (3, 3) float64 at the stored image resolution
    image_frames: np.ndarray  # (F,) int32: sequence frame of each stored image; [-1] = one image for all
    rgb: np.ndarray  # (F, H, W, 3) uint8
    depth: np.ndarray  # (F, H, W) float32 z-depth, metres; 0 = no measurement
    scene_id: str
    split: str
    person_mask: np.ndarray | None = None  # (F, H, W) bool, True on the person's pixels
    actions: np.ndarray | None = None  # (T,) int8 per-frame labels (synthetic: see ACTIONS)
    geometry: SceneGeometry | None = None
    camera: Camera | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    version: int = FORMAT_VERSION

    # ---- convenience -------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.joints_world.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the stored condition images."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    @property
    def static_image(self) -> bool:
        return bool(self.image_frames.shape[0] == 1 and self.image_frames[0] == -1)

    def image_index(self, frame: int) -> int:
        """Index into ``rgb``/``depth`` of the condition image for sequence frame ``frame``.

        Raises KeyError when no image was stored for that frame.
        """
        if self.static_image:
            return 0
        hits = np.nonzero(self.image_frames == frame)[0]
        if hits.size == 0:
            raise KeyError(f"{self.name}: no condition image stored for frame {frame}")
        return int(hits[0])

    def world2cam_at(self, frame: int) -> np.ndarray:
        return self.world2cam if self.world2cam.ndim == 2 else self.world2cam[frame]

    def joints_cam(self) -> np.ndarray:
        """Joints in the camera frame (T, J, 3) float32 (per-frame transforms broadcast)."""
        T = self.world2cam if self.world2cam.ndim == 2 else self.world2cam[:, None]
        pts = self.joints_world.astype(np.float64)
        out = np.einsum("...ij,...j->...i", T[..., :3, :3], pts) + T[..., :3, 3]
        return out.astype(np.float32)


ACTIONS = ("walk", "stand", "turn", "sit_down", "sit", "stand_up")


# ---- validation ------------------------------------------------------------------------------
def _check(cond: bool, path, name: str, problem: str) -> None:
    if not cond:
        raise DataFormatError(path, name, problem)


def _check_array(path, name, a, shape: tuple, dtype, finite: bool = True) -> None:
    _check(isinstance(a, np.ndarray), path, name, f"expected an array, got {type(a).__name__}")
    _check(a.ndim == len(shape), path, name, f"expected {len(shape)} dimensions, got shape {a.shape}")
    for i, s in enumerate(shape):
        _check(s is None or a.shape[i] == s, path, name, f"expected shape {shape} (None = any), got {a.shape}")
    _check(a.dtype == np.dtype(dtype), path, name, f"expected dtype {np.dtype(dtype)}, got {a.dtype}")
    if finite and a.dtype.kind == "f":
        _check(bool(np.isfinite(a).all()), path, name, "contains NaN or infinite values")


def validate_sequence(seq: Sequence, path=None) -> Sequence:
    """Check shapes, dtypes, finiteness and cross-field consistency; raise DataFormatError."""
    _check(seq.version == FORMAT_VERSION, path, "format_version",
           f"unknown version {seq.version} (this sgm reads version {FORMAT_VERSION})")
    _check(seq.joint_set in JOINT_SETS, path, "joint_set", f"unknown joint set {seq.joint_set!r}")
    J = JOINT_SETS[seq.joint_set].num_joints
    _check_array(path, "joints_world", seq.joints_world, (None, J, 3), np.float32)
    T = seq.joints_world.shape[0]
    _check(T >= 1, path, "joints_world", "has no frames")
    _check(np.isfinite(seq.fps) and seq.fps > 0, path, "fps", f"must be positive, got {seq.fps}")
    if seq.world2cam.ndim == 2:
        _check_array(path, "world2cam", seq.world2cam, (4, 4), np.float64)
    else:
        _check_array(path, "world2cam", seq.world2cam, (T, 4, 4), np.float64)
    _check_array(path, "intrinsics", seq.intrinsics, (3, 3), np.float64)
    _check(seq.intrinsics[0, 0] > 0 and seq.intrinsics[1, 1] > 0, path, "intrinsics", "focal lengths must be > 0")
    _check_array(path, "image_frames", seq.image_frames, (None,), np.int32)
    F = seq.image_frames.shape[0]
    _check(F >= 1, path, "image_frames", "at least one condition image is required")
    if not (F == 1 and seq.image_frames[0] == -1):
        _check(bool(((seq.image_frames >= 0) & (seq.image_frames < T)).all()), path, "image_frames",
               f"frame indices must lie in [0, {T}) (or be [-1] for one image for all frames)")
    _check_array(path, "rgb", seq.rgb, (F, None, None, 3), np.uint8)
    H, W = seq.rgb.shape[1:3]
    _check_array(path, "depth", seq.depth, (F, H, W), np.float32)
    _check(bool((seq.depth >= 0).all()), path, "depth", "negative depth values")
    if seq.person_mask is not None:
        _check_array(path, "person_mask", seq.person_mask, (F, H, W), np.bool_)
    if seq.actions is not None:
        _check_array(path, "actions", seq.actions, (T,), np.int8)
    _check(seq.split in SPLITS, path, "split", f"unknown split {seq.split!r}; expected one of {SPLITS}")
    _check(isinstance(seq.scene_id, str) and seq.scene_id != "", path, "scene_id", "must be a non-empty string")
    if seq.geometry is not None:
        g = seq.geometry
        _check_array(path, "room_size", g.room_size, (3,), np.float64)
        _check_array(path, "boxes", g.boxes, (None, 6), np.float64)
        _check_array(path, "box_class", g.box_class, (g.boxes.shape[0],), np.int16)
        _check(bool((g.boxes[:, 3:] > g.boxes[:, :3]).all()), path, "boxes", "every box needs max > min")
    return seq


# ---- I/O --------------------------------------------------------------------------------------
def _str(a: str) -> np.ndarray:
    return np.array(a, dtype=np.str_)


def sequence_to_arrays(seq: Sequence) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {
        "format_version": np.array(seq.version, dtype=np.int32),
        "name": _str(seq.name),
        "joints_world": seq.joints_world,
        "joint_set": _str(seq.joint_set),
        "fps": np.array(seq.fps, dtype=np.float64),
        "world2cam": seq.world2cam,
        "intrinsics": seq.intrinsics,
        "image_frames": seq.image_frames,
        "rgb": seq.rgb,
        "depth": seq.depth,
        "scene_id": _str(seq.scene_id),
        "split": _str(seq.split),
        "meta": _str(json.dumps(seq.meta, sort_keys=True)),
    }
    if seq.person_mask is not None:
        out["person_mask"] = seq.person_mask
    if seq.actions is not None:
        out["actions"] = seq.actions
    if seq.geometry is not None:
        out["room_size"] = seq.geometry.room_size
        out["boxes"] = seq.geometry.boxes
        out["box_class"] = seq.geometry.box_class
    if seq.camera is not None:
        c = seq.camera
        out["camera"] = np.array([*c.position, c.yaw_deg, c.pitch_deg, c.fov_deg], dtype=np.float64)
    return out


def save_sequence(seq: Sequence, path: str | os.PathLike) -> Path:
    """Validate and write ``seq`` to ``path`` (a ``.npz``), atomically (temp file + rename)."""
    path = Path(path)
    validate_sequence(seq, path)
    from sgm.atomic import atomic_file

    with atomic_file(path, "wb") as f:
        _write_npz(f, sequence_to_arrays(seq))
    return path


def _write_npz(f, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez_compressed`` but byte-reproducible: fixed entry order and timestamps."""
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as entry:
                np.lib.format.write_array(entry, np.asanyarray(arrays[name]), allow_pickle=False)


_REQUIRED = ("format_version", "name", "joints_world", "joint_set", "fps", "world2cam", "intrinsics",
             "image_frames", "rgb", "depth", "scene_id", "split")


def load_sequence(path: str | os.PathLike, *, images: bool = True) -> Sequence:
    """Read and validate a processed sequence; raise DataFormatError naming file and field.

    With ``images=False`` the RGB/depth/mask arrays are not read (they are replaced by empty
    placeholders of the right shape prefix) for fast scans of motion-only statistics.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, None, "file does not exist")
    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise DataFormatError(path, None, f"not a readable .npz file ({e})") from None
    with z:
        keys = set(z.files)
        for k in _REQUIRED:
            if k not in keys:
                raise DataFormatError(path, k, "missing")

        def get(k):
            try:
                return z[k]
            except (ValueError, OSError, zipfile.BadZipFile, EOFError, KeyError) as e:
                raise DataFormatError(path, k, f"unreadable ({e})") from None

        version = int(get("format_version"))
        if version != FORMAT_VERSION:
            raise DataFormatError(path, "format_version",
                                  f"unknown version {version} (this sgm reads version {FORMAT_VERSION})")
        image_frames = get("image_frames")
        if images:
            rgb, depth = get("rgb"), get("depth")
            mask = get("person_mask") if "person_mask" in keys else None
        else:
            F = image_frames.shape[0]
            rgb = np.zeros((F, 0, 0, 3), np.uint8)
            depth = np.zeros((F, 0, 0), np.float32)
            mask = None
        geometry = None
        if "boxes" in keys:
            for k in ("room_size", "box_class"):
                if k not in keys:
                    raise DataFormatError(path, k, "missing (required when 'boxes' is present)")
            geometry = SceneGeometry(get("room_size"), get("boxes"), get("box_class"))
        camera = None
        if "camera" in keys:
            c = get("camera")
            if c.shape != (6,):
                raise DataFormatError(path, "camera", f"expected shape (6,), got {c.shape}")
            camera = Camera(c[:3].copy(), float(c[3]), float(c[4]), float(c[5]))
        try:
            meta = json.loads(str(get("meta"))) if "meta" in keys else {}
        except json.JSONDecodeError as e:
            raise DataFormatError(path, "meta", f"not valid JSON ({e})") from None
        seq = Sequence(
            name=str(get("name")), joints_world=get("joints_world"), joint_set=str(get("joint_set")),
            fps=float(get("fps")), world2cam=get("world2cam"), intrinsics=get("intrinsics"),
            image_frames=image_frames, rgb=rgb, depth=depth, scene_id=str(get("scene_id")),
            split=str(get("split")), person_mask=mask,
            actions=get("actions") if "actions" in keys else None,
            geometry=geometry, camera=camera, meta=meta, version=version,
        )
    if images:
        return validate_sequence(seq, path)
    # Without images only the motion-side fields can be checked.
    J = JOINT_SETS[seq.joint_set].num_joints if seq.joint_set in JOINT_SETS else None
    _check(seq.joint_set in JOINT_SETS, path, "joint_set", f"unknown joint set {seq.joint_set!r}")
    _check_array(path, "joints_world", seq.joints_world, (None, J, 3), np.float32)
    return seq
