"""GTA-IM adapter: raw sequence folders -> the canonical processed format (``sgm.data.format``).

Raw layout (facts in ``shared/reference/datasets.md``, checked against the official
``gen_npz.py``): one folder per sequence, named by its capture timestamp, holding
``info_frames.npz`` (float64 ``joints_2d`` (T, 21, 2), ``joints_3d_cam`` and ``joints_3d_world``
(T, 21, 3), ``world2cam_trans`` (T, 4, 4) row-vector, ``intrinsics`` (T, 3, 3): one matrix per
frame; a single (3, 3) is accepted too), ``info_frames.pickle`` (per-frame dicts with the clip
planes), ``realtimeinfo.gz`` (a *plain* pickle: a dict with ``'frames'``, optionally with
``['setting']['room']``, or a plain list of per-frame dicts) and per frame ``{:05d}.jpg``
colour, ``{:05d}.png`` encoded depth and ``{:05d}_id.png`` instance ids.

What the conversion does, and the choices it makes where the paper and the dataset are silent:

* Camera matrix: the canonical format holds one per sequence. Per-frame matrices that agree
  (relative 1e-6) are that one; a sequence whose matrices differ (a zoom) is skipped with a
  one-line reason (our choice: GTA-IM captures keep the field of view fixed within a sequence,
  and carrying a matrix per frame would change the format every reader shares).
* Scene id: the room id in ``realtimeinfo.gz`` (``['setting']['room']``, an integer n written
  ``r%03d`` as the public GTA-IM tools name rooms), or the user mapping ``scenes``
  (sequence -> scene; it wins where it names a sequence). A sequence with neither stops the
  conversion with one line listing every such sequence, before anything is written.
* Frame rate: only the 30 fps release converts; ``fps`` other than 30 is refused, and a
  sequence whose median root speed exceeds 3 m/s at 30 fps (the 5 fps release read as 30 fps
  walks at about 6 m/s) is skipped with a reason naming the 5 fps release.
* Joints: the GTA19 subset of ``joints_3d_world`` (float32, metres). ``world2cam`` is the
  transpose of GTA-IM's row-vector ``world2cam_trans`` (float64, one per frame).
* Condition images are stored only for frames that can start a window: ``0, window_step,
  2 * window_step, ...`` up to ``T - min_frames`` (a window of ``min_frames`` frames fits after
  it), and only where the colour image exists (a missing ``.jpg`` just drops that start; a
  missing depth or id image next to an existing ``.jpg`` makes the sequence bad).
* Resolution: images are resized to ``height`` rows keeping the aspect ratio (width rounded),
  e.g. 1920x1080 -> 320x180. Resizing uses the pixel-area (corner-aligned) mapping, so the
  intrinsics scale as ``fx, cx *= w/W`` and ``fy, cy *= h/H`` (``sgm.geometry.scale_intrinsics``).
  Colour is box-filtered (Pillow ``BOX``; bilinear when upscaling). Depth is decoded at full
  resolution, then sampled by nearest neighbour at the output pixel centres (source pixel
  ``floor((i + 0.5) * H / h)``), which never blends a foreground and a background depth into a
  value that lies on neither surface. The instance-id map is sampled the same way.
* Person mask: the instance id at the head joint's ``joints_2d`` pixel (full resolution) marks the
  person; the mask is every pixel with that id. If the head pixel is outside the image (or not
  finite) the frame's mask is all False. The person's pixels are kept in the stored depth; the
  mask tells consumers to drop them. Id images are decoded like the official ``gta_utils``
  (3-channel PNG, ``B + 256 G + 65536 R``); single-channel id images are used as they are.
* Clip planes: per frame from ``info_frames.pickle`` (``cam_near_clip``; ``cam_far_clip`` which
  older captures lack, then 800 as in the official code). Without any near clip (no pickle, or
  no ``cam_near_clip``) the defaults near 0.15 m, far 800 m are used with one warning per
  sequence and ``meta["near_far"] = "default"``.
* Both pickles are read with :class:`RestrictedUnpickler` (builtins containers/numbers and
  numpy's array/dtype reconstructors only), never a bare ``pickle.load``.
* Bad sequences (missing or unreadable files or npz keys, truncated images, non-finite joints or
  transforms, fewer than ``min_frames`` frames, inconsistent image sizes) are skipped with a
  logged warning naming the file and the reason; the skips are counted in the summary and in
  ``index.json``. If nothing converts a one-line ``ValueError`` is raised and nothing is written.

Note on precision: GTA-IM's depth encoding is quantised in ``v = 50 / ndc``; with near 0.15 m
and far 800 m one step of ``v`` is about 0.06 % of the depth (about 3 mm at 5 m, 1.2 cm at
20 m). Decoding is exact; this quantisation is the format's own.
"""

from __future__ import annotations

import _compat_pickle
import logging
import math
import os
import pickle
import warnings
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from PIL import Image

from sgm.data.format import SPLITS, Sequence, save_sequence
from sgm.data.io import SEQUENCE_DIR, atomic_output_dir, conversion_summary, index_entry, write_index
from sgm.geometry import scale_intrinsics
from sgm.skeleton import gta21_to_gta19

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_NEAR", "DEFAULT_FAR", "RestrictedUnpickler", "UnsafePickleError", "safe_load_pickle",
    "read_depthmap", "read_id_map", "find_sequence_dirs", "convert_gta_im",
]

#: Clip planes used when a sequence records none (the official code's defaults).
DEFAULT_NEAR = 0.15
DEFAULT_FAR = 800.0

NPZ_NAME = "info_frames.npz"
PICKLE_NAME = "info_frames.pickle"
REALTIME_NAME = "realtimeinfo.gz"
_NPZ_KEYS = ("joints_2d", "joints_3d_world", "world2cam_trans", "intrinsics")
_HEAD = 0  # GTA-IM joint index of the head
_ROOT = 14  # spine4
_K_RTOL = 1e-6  # per-frame camera matrices closer than this (relative to fx) are one camera
#: The only frame rate converted: the paper's windows (65 frames, step 5) are defined at 30 fps.
RELEASE_FPS = 30.0
#: Median root speed above which a sequence is taken for the 5 fps release read at 30 fps
#: (indoor GTA-IM motion walks at about 1 m/s; read 6x too fast that is about 6 m/s).
_MAX_MEDIAN_SPEED = 3.0


# ---- restricted unpickling ---------------------------------------------------------------------
class UnsafePickleError(pickle.UnpicklingError):
    """A pickle referenced a global outside the allow-list; the message names file and global."""


_ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    [("builtins", n) for n in (
        "dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "bool", "str",
        "bytes", "bytearray", "slice", "range")]
    + [("collections", "OrderedDict"),
       # Protocol-2 pickles of numpy arrays carry their raw bytes as latin-1 text + encode().
       ("_codecs", "encode")]
    + [(m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray")
       for n in ("_reconstruct", "scalar")]
    + [(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")]
    + [("numpy", "ndarray"), ("numpy", "dtype")]
)


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that admits only plain containers, numbers, strings and numpy arrays/dtypes.

    Anything else (functions, arbitrary classes) raises :class:`UnsafePickleError` naming the
    file and the refused global, so loading a pickle never runs code it carries.
    """

    def __init__(self, file, *, source: str | os.PathLike = "<pickle>", **kwargs):
        super().__init__(file, **kwargs)
        self.source = str(source)

    def find_class(self, module: str, name: str):
        mod, nm = module, name
        # Python 2 names (``__builtin__.set``, ``copy_reg``...) map as pickle itself maps them.
        if (mod, nm) in _compat_pickle.NAME_MAPPING:
            mod, nm = _compat_pickle.NAME_MAPPING[(mod, nm)]
        elif mod in _compat_pickle.IMPORT_MAPPING:
            mod = _compat_pickle.IMPORT_MAPPING[mod]
        if (mod, nm) not in _ALLOWED_GLOBALS:
            raise UnsafePickleError(
                f"{self.source}: refused to unpickle global '{module}.{name}' "
                "(only builtins containers/numbers and numpy arrays/dtypes are allowed)")
        return super().find_class(module, name)


def safe_load_pickle(path: str | os.PathLike) -> Any:
    """Load a pickle file with :class:`RestrictedUnpickler` (latin-1 for Python 2 pickles)."""
    path = Path(path)
    with open(path, "rb") as f:
        return RestrictedUnpickler(f, source=path, encoding="latin1").load()


# ---- images ------------------------------------------------------------------------------------
def _read_rgb_u32(path: str | os.PathLike) -> np.ndarray:
    """An 8-bit image as ``R * 65536 + G * 256 + B`` (uint32), like cv2's BGR + zero byte view."""
    with Image.open(path) as im:
        im.load()
        rgb = np.asarray(im.convert("RGB"), dtype=np.uint32)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def read_depthmap(png_path: str | os.PathLike, near: float, far: float) -> np.ndarray:
    """Decode a GTA-IM depth PNG into z-depth in metres, float32 (H, W), as ``gta_utils``.

    ``v = B + 256 G + 65536 R``; ``ndc = 0.05 * 1000 / v``;
    ``depth = near * far / (near + ndc * (far - near))``. Pixels with ``v == 0`` get depth 0
    (no measurement), which is also the limit of the formula.
    """
    v = _read_rgb_u32(png_path)
    depth = np.zeros(v.shape, dtype=np.float64)
    hit = v > 0
    ndc = (0.05 * 1000.0) / v[hit].astype(np.float64)
    depth[hit] = near * far / (near + ndc * (far - near))
    return depth.astype(np.float32)


def read_id_map(png_path: str | os.PathLike) -> np.ndarray:
    """Instance-id image (H, W) int64: colour PNGs as ``B + 256 G + 65536 R``, else as stored."""
    with Image.open(png_path) as im:
        im.load()
        if im.mode in ("L", "I", "I;16", "I;16B", "I;16L", "I;16N"):
            return np.asarray(im).astype(np.int64)
        rgb = np.asarray(im.convert("RGB"), dtype=np.int64)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def _output_size(H: int, W: int, height: int | None) -> tuple[int, int]:
    if height is None or height == H:
        return H, W
    return int(height), max(1, int(round(W * height / H)))


def _centre_index(n_out: int, n_in: int) -> np.ndarray:
    """Source index of each output pixel centre under the corner-aligned mapping."""
    idx = np.floor((np.arange(n_out) + 0.5) * (n_in / n_out)).astype(np.int64)
    return np.clip(idx, 0, n_in - 1)


# ---- discovery ---------------------------------------------------------------------------------
def find_sequence_dirs(raw: str | os.PathLike) -> list[Path]:
    """The GTA-IM sequence folders in ``raw`` (``raw`` itself if it is one), sorted by name."""
    raw = Path(raw)
    if not raw.is_dir():
        raise FileNotFoundError(f"GTA-IM raw folder does not exist: {raw}")
    if (raw / NPZ_NAME).is_file():
        return [raw]
    dirs = sorted(p for p in raw.iterdir() if p.is_dir() and (p / NPZ_NAME).is_file())
    if not dirs:
        raise ValueError(f"not a GTA-IM raw folder: {raw} (no */{NPZ_NAME})")
    return dirs


# ---- one sequence ------------------------------------------------------------------------------
class _Skip(Exception):
    """This sequence cannot be converted; the message names the file and the reason."""


def _load_npz(seq_dir: Path) -> dict[str, np.ndarray]:
    path = seq_dir / NPZ_NAME
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any failure to open is a bad sequence
        raise _Skip(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    out = {}
    with z:
        for k in _NPZ_KEYS + ("joints_3d_cam",):
            if k not in z.files:
                if k == "joints_3d_cam":  # only used for a consistency check
                    continue
                raise _Skip(f"{path}: missing key '{k}'")
            try:
                out[k] = np.asarray(z[k])
            except Exception as e:  # noqa: BLE001
                raise _Skip(f"{path}: key '{k}' unreadable ({type(e).__name__}: {e})") from None
    return out


def _check_npz(path: Path, a: dict[str, np.ndarray], min_frames: int) -> int:
    jw = a["joints_3d_world"]
    if jw.ndim != 3 or jw.shape[1:] != (21, 3):
        raise _Skip(f"{path}: key 'joints_3d_world' has shape {jw.shape}, expected (T, 21, 3)")
    T = jw.shape[0]
    if T < min_frames:
        raise _Skip(f"{path}: sequence too short ({T} frames < min_frames={min_frames})")
    shapes = {"joints_2d": (T, 21, None), "world2cam_trans": (T, 4, 4)}
    for k, shp in shapes.items():
        s = a[k].shape
        if len(s) != len(shp) or any(e is not None and e != g for e, g in zip(shp, s)) or \
                (k == "joints_2d" and s[2] < 2):
            raise _Skip(f"{path}: key '{k}' has shape {s}, expected {shp} (None = any >= 2)")
    for k in ("joints_3d_world", "world2cam_trans", "intrinsics"):
        if a[k].dtype.kind not in "fiu":
            raise _Skip(f"{path}: key '{k}' has non-numeric dtype {a[k].dtype}")
    bad = ~np.isfinite(gta21_to_gta19(jw.astype(np.float64))).all(axis=(1, 2))
    if bad.any():
        raise _Skip(f"{path}: key 'joints_3d_world' has non-finite values ({int(bad.sum())} frames, "
                    f"first {int(np.argmax(bad))})")
    M = a["world2cam_trans"].astype(np.float64)
    if not np.isfinite(M).all():
        raise _Skip(f"{path}: key 'world2cam_trans' has non-finite values")
    if not np.allclose(M[:, :, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise _Skip(f"{path}: key 'world2cam_trans' is not a row-vector transform "
                    "(last column must be [0, 0, 0, 1])")
    a["intrinsics"] = _one_camera_matrix(path, a["intrinsics"], T)
    return T


def _one_camera_matrix(path: Path, K: np.ndarray, T: int) -> np.ndarray:
    """The sequence's (3, 3) camera matrix from ``intrinsics`` of shape (T, 3, 3) or (3, 3).

    ``gen_npz.py`` saves one matrix per frame (from each frame's ``cam_field_of_view``). The
    canonical format holds one matrix per sequence, so per-frame matrices must agree (relative
    1e-6); a sequence whose camera zooms is refused with the range of its focal lengths.
    """
    if K.shape not in ((3, 3), (T, 3, 3)):
        raise _Skip(f"{path}: key 'intrinsics' has shape {K.shape}, expected (T, 3, 3) (gen_npz.py) "
                    "or (3, 3)")
    K = K.astype(np.float64).reshape(-1, 3, 3)
    if not np.isfinite(K).all() or (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
        raise _Skip(f"{path}: key 'intrinsics' is not a valid camera matrix")
    spread = np.abs(K - K[0]).max(axis=0)
    if (spread > _K_RTOL * K[0, 0, 0]).any():
        fx = K[:, 0, 0]
        raise _Skip(f"{path}: key 'intrinsics' changes over the sequence (fx {fx.min():.6g} .. "
                    f"{fx.max():.6g} px, a zoom); the canonical format holds one camera matrix per "
                    "sequence, so zooming sequences are not converted")
    return K[0]


def _clip_planes(seq_dir: Path, T: int) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-frame (near, far) arrays and where they came from ("pickle" or "default")."""
    path = seq_dir / PICKLE_NAME
    if not path.is_file():
        warnings.warn(f"{path}: missing; using default clip planes near {DEFAULT_NEAR} m, "
                      f"far {DEFAULT_FAR} m", stacklevel=3)
        return np.full(T, DEFAULT_NEAR), np.full(T, DEFAULT_FAR), "default"
    try:
        info = safe_load_pickle(path)
    except Exception as e:  # noqa: BLE001 - refused globals included
        raise _Skip(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(info, (list, tuple)):
        raise _Skip(f"{path}: expected a list of per-frame dicts, got {type(info).__name__}")
    near = np.full(T, np.nan)
    far = np.full(T, DEFAULT_FAR)
    for t in range(min(T, len(info))):
        d = info[t]
        if not isinstance(d, Mapping):
            continue
        if d.get("cam_near_clip") is not None:
            near[t] = float(d["cam_near_clip"])
        if d.get("cam_far_clip") is not None:
            far[t] = float(d["cam_far_clip"])
    source = "pickle"
    if np.isnan(near).any():
        warnings.warn(f"{path}: no cam_near_clip for {int(np.isnan(near).sum())} of {T} frames; "
                      f"using default clip planes near {DEFAULT_NEAR} m, far {DEFAULT_FAR} m there",
                      stacklevel=3)
        miss = np.isnan(near)
        near[miss], far[miss] = DEFAULT_NEAR, DEFAULT_FAR
        source = "default"
    bad = ~(np.isfinite(near) & np.isfinite(far) & (near > 0) & (far > near))
    if bad.any():
        t = int(np.argmax(bad))
        raise _Skip(f"{path}: invalid clip planes at frame {t} (near {near[t]}, far {far[t]})")
    return near, far, source


def scene_key(x: Any) -> str:
    """A room id as a scene id: integers (and digit strings) as ``r%03d`` like the public GTA-IM
    tools name rooms (``r001``); anything else as its text."""
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return f"r{int(x):03d}"
    x = str(x).strip()
    return f"r{int(x):03d}" if x.isdigit() else x


def read_room(seq_dir: Path) -> str | None:
    """The room id in ``realtimeinfo.gz``, or None where the file has none (or is absent).

    Forms read (the file is a plain pickle despite its name): a dict with ``'frames'`` as
    ``gen_npz.py`` reads it, with or without ``['setting']['room']``, and a plain list of
    per-frame dicts as the capture tools read it (no room id). A file that cannot be read, or
    holds anything else, makes the sequence bad.
    """
    path = seq_dir / REALTIME_NAME
    if not path.is_file():
        return None
    try:
        rt = safe_load_pickle(path)
    except Exception as e:  # noqa: BLE001 - refused globals included
        raise _Skip(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    if isinstance(rt, (list, tuple)):
        if not all(isinstance(d, Mapping) for d in rt):
            raise _Skip(f"{path}: a list, but not of per-frame dicts")
        return None
    if not isinstance(rt, Mapping) or not isinstance(rt.get("frames"), (list, tuple)):
        raise _Skip(f"{path}: expected a dict with 'frames' or a list of per-frame dicts, "
                    f"got {type(rt).__name__}" + (f" with keys {sorted(map(str, rt))[:6]}"
                                                  if isinstance(rt, Mapping) else ""))
    setting = rt.get("setting")
    room = setting.get("room") if isinstance(setting, Mapping) else None
    if room is None or str(room).strip() == "":
        return None
    return scene_key(room)


def load_scene_map(path: str | os.PathLike | None) -> dict[str, str]:
    """``gta_im.scenes``: a YAML/JSON file mapping sequence name -> scene id (empty if None)."""
    if path is None or str(path) == "":
        return {}
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"gta_im.scenes={path}: file does not exist")
    import yaml

    try:
        data = yaml.safe_load(path.read_text())  # JSON is YAML
    except yaml.YAMLError as e:
        raise ValueError(f"gta_im.scenes={path}: not YAML/JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(data, Mapping) or not data:
        raise ValueError(f"gta_im.scenes={path}: expected a non-empty mapping sequence -> scene id")
    out = {}
    for k, v in data.items():
        if v is None or str(v).strip() == "":
            raise ValueError(f"gta_im.scenes={path}: sequence {k!r} has an empty scene id")
        out[str(k)] = scene_key(v)
    return out


def resolve_scene_ids(seq_dirs: list[Path], scene_map: Mapping[str, str], skipped: dict[str, str]
                      ) -> dict[str, tuple[str, str]]:
    """name -> (scene id, where it came from) for every readable sequence.

    The user mapping wins where it names a sequence; otherwise the room id of ``realtimeinfo.gz``.
    Sequences with an unreadable ``realtimeinfo.gz`` go to ``skipped``. If any sequence is left
    without a scene id a one-line ValueError lists them (never a silent per-sequence scene).
    """
    out: dict[str, tuple[str, str]] = {}
    missing = []
    for d in seq_dirs:
        try:
            room = read_room(d)
        except _Skip as e:
            skipped[d.name] = str(e)
            log.warning("skipping GTA-IM sequence %s: %s", d.name, e)
            continue
        if d.name in scene_map:
            out[d.name] = (scene_map[d.name], "mapping")
        elif room is not None:
            out[d.name] = (room, "realtimeinfo")
        else:
            missing.append(d.name)
    if missing:
        shown = ", ".join(missing[:10]) + (f" and {len(missing) - 10} more" if len(missing) > 10 else "")
        raise ValueError(f"no scene id for {len(missing)} GTA-IM sequence(s) ({shown}): their "
                         f"{REALTIME_NAME} has no ['setting']['room'] and gta_im.scenes does not name "
                         "them; give gta_im.scenes=<yaml/json mapping sequence -> scene id>")
    return out


def _read_image(kind: str, path: Path, *args):
    if not path.is_file():
        raise _Skip(f"{path}: missing {kind} image")
    try:
        if kind == "colour":
            with Image.open(path) as im:
                im.load()
                return im.convert("RGB")
        if kind == "depth":
            return read_depthmap(path, *args)
        return read_id_map(path)
    except Exception as e:  # noqa: BLE001 - truncated/corrupt images of any kind
        raise _Skip(f"{path}: unreadable {kind} image ({type(e).__name__}: {e})") from None


class _SplitRule:
    def __init__(self, splits: Mapping[str, Iterable] | None, default_split: str):
        if default_split not in SPLITS:
            raise ValueError(f"unknown default_split {default_split!r}; expected one of {SPLITS}")
        self.default = default_split
        self.lookup: dict[str, str] = {}
        for split, items in (splits or {}).items():
            if split not in SPLITS:
                raise ValueError(f"unknown split {split!r} in splits; expected one of {SPLITS}")
            if isinstance(items, (str, int)):
                items = [items]
            for it in items:
                key = scene_key(it)
                if self.lookup.get(key, split) != split:
                    raise ValueError(f"{key!r} is listed in splits {self.lookup[key]!r} and {split!r}")
                self.lookup[key] = split

    def __call__(self, name: str, scene_id: str) -> str:
        """A sequence-name entry wins over a room-id entry; unlisted -> the default split."""
        return self.lookup.get(name, self.lookup.get(scene_id, self.default))


def split_from_file(path: str | os.PathLike, scenes: Mapping[str, str], label: str = "gta_im.split_file"
                    ) -> dict[str, list[str]]:
    """Apply a split file (``gta_im.split_file``, e.g. ``splits/gta_im_paper.yaml``).

    The file names scenes by role: ``train_scenes``, ``test_scenes`` (exclusive: every sequence
    -> ``test``) and ``test_view.scenes`` (training scenes whose last ``test_view.fraction`` of
    sequences, by name i.e. capture time, rounded up, are held out as ``test_view``: the same
    room seen from other viewpoints). ``sequences`` (split -> names) overrides per sequence.
    Returns split -> sequence names for ``convert_gta_im(splits=...)``; a sequence whose scene
    the file does not place is a one-line ValueError listing them. ``label`` names the setting
    in messages.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{label}={path}: file does not exist")
    try:
        spec = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{label}={path}: not YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(spec, Mapping):
        raise ValueError(f"{label}={path}: expected a mapping")
    known = {"protocol", "train_scenes", "test_scenes", "test_view", "sequences"}
    extra = sorted(set(map(str, spec)) - known)
    if extra:
        raise ValueError(f"{label}={path}: unknown key(s) {extra}; expected {sorted(known)}")
    tv = spec.get("test_view") or {}
    train = {scene_key(x) for x in spec.get("train_scenes") or []}
    test = {scene_key(x) for x in spec.get("test_scenes") or []}
    view = {scene_key(x) for x in tv.get("scenes") or []}
    frac = float(tv.get("fraction", 0.5))
    if not train:
        raise ValueError(f"{label}={path}: train_scenes is empty")
    if train & test:
        raise ValueError(f"{label}={path}: scene(s) {sorted(train & test)} in both "
                         "train_scenes and test_scenes (test scenes are exclusive)")
    if not view <= train:
        raise ValueError(f"{label}={path}: test_view.scenes {sorted(view - train)} are not "
                         "training scenes (test_view holds out other views of training scenes)")
    if not 0.0 < frac < 1.0:
        raise ValueError(f"{label}={path}: test_view.fraction must lie in (0, 1), got {frac}")
    override: dict[str, str] = {}
    for split, names in (spec.get("sequences") or {}).items():
        if split not in SPLITS:
            raise ValueError(f"{label}={path}: unknown split {split!r} under sequences")
        for n in names or []:
            override[str(n)] = split
    out: dict[str, list[str]] = {k: [] for k in SPLITS}
    unplaced = []
    by_scene: dict[str, list[str]] = {}
    for name in sorted(scenes):
        by_scene.setdefault(scenes[name], []).append(name)
    for scene, names in by_scene.items():
        held = set(names[len(names) - math.ceil(frac * len(names)):]) if scene in view else set()
        for name in names:
            if name in override:
                out[override[name]].append(name)
            elif scene in test:
                out["test"].append(name)
            elif name in held:
                out["test_view"].append(name)
            elif scene in train:
                out["train"].append(name)
            else:
                unplaced.append(f"{name} ({scene})")
    if unplaced:
        raise ValueError(f"{label}={path}: {len(unplaced)} sequence(s) in scenes the file does "
                         f"not place: {', '.join(unplaced[:10])}" + (" ..." if len(unplaced) > 10 else ""))
    absent = sorted((train | test) - set(by_scene))
    if absent:
        log.warning("%s: scene(s) %s named in the split file have no converted sequence", path, absent)
    return {k: v for k, v in out.items() if v}


def _check_frame_rate(path: Path, joints21: np.ndarray, fps: float) -> None:
    """Refuse a sequence whose root moves implausibly fast at ``fps`` (the 5 fps release)."""
    step = np.linalg.norm(np.diff(joints21[:, _ROOT], axis=0), axis=-1)
    speed = float(np.median(step)) * fps if step.size else 0.0
    if speed > _MAX_MEDIAN_SPEED:
        raise _Skip(f"{path}: median root speed {speed:.1f} m/s at {fps:g} fps (indoor motion walks at "
                    "about 1 m/s): this looks like the 5 fps release; convert the 30 fps release")


def _convert_one(seq_dir: Path, *, height: int | None, window_step: int, fps: float,
                 min_frames: int, split_of: _SplitRule, scene: tuple[str, str]) -> Sequence:
    name = seq_dir.name
    npz_path = seq_dir / NPZ_NAME
    a = _load_npz(seq_dir)
    T = _check_npz(npz_path, a, min_frames)
    joints21 = a["joints_3d_world"].astype(np.float64)
    world2cam = np.ascontiguousarray(np.transpose(a["world2cam_trans"].astype(np.float64), (0, 2, 1)))
    if "joints_3d_cam" in a and a["joints_3d_cam"].shape == joints21.shape:
        cam = np.einsum("tij,tkj->tki", world2cam[:, :3, :3], joints21) + world2cam[:, None, :3, 3]
        err = np.abs(cam - a["joints_3d_cam"].astype(np.float64))
        err = np.nanmax(err) if np.isfinite(err).any() else 0.0
        if err > 1e-2:
            log.warning("%s: joints_3d_cam differs from world2cam_trans applied to joints_3d_world "
                        "by up to %.3g m; the world joints and transforms are used", npz_path, err)
    _check_frame_rate(npz_path, joints21, fps)
    near, far, clip_source = _clip_planes(seq_dir, T)
    scene_id, scene_source = scene
    joints2d = a["joints_2d"].astype(np.float64)

    starts = [s for s in range(0, T - min_frames + 1, window_step)
              if (seq_dir / f"{s:05d}.jpg").is_file()]
    if not starts:
        raise _Skip(f"{seq_dir}: no colour image ({{:05d}}.jpg) at any window start "
                    f"(0, {window_step}, ... <= {T - min_frames})")

    rgbs, depths, masks = [], [], []
    full_size = out_size = rows = cols = None
    for s in starts:
        jpg = seq_dir / f"{s:05d}.jpg"
        img = _read_image("colour", jpg)
        W, H = img.size
        if full_size is None:
            full_size = (H, W)
            out_size = _output_size(H, W, height)
            rows, cols = _centre_index(out_size[0], H), _centre_index(out_size[1], W)
        elif (H, W) != full_size:
            raise _Skip(f"{jpg}: size {W}x{H} differs from the sequence's {full_size[1]}x{full_size[0]}")
        h, w = out_size
        if (h, w) != (H, W):
            method = Image.Resampling.BOX if h <= H and w <= W else Image.Resampling.BILINEAR
            img = img.resize((w, h), resample=method)
        rgbs.append(np.asarray(img, dtype=np.uint8))
        del img

        png = seq_dir / f"{s:05d}.png"
        depth = _read_image("depth", png, float(near[s]), float(far[s]))
        if depth.shape != full_size:
            raise _Skip(f"{png}: size {depth.shape[1]}x{depth.shape[0]} differs from the colour image's")
        depths.append(np.ascontiguousarray(depth[rows][:, cols]))
        del depth

        idp = seq_dir / f"{s:05d}_id.png"
        ids = _read_image("id", idp)
        if ids.shape != full_size:
            raise _Skip(f"{idp}: size {ids.shape[1]}x{ids.shape[0]} differs from the colour image's")
        u, v = joints2d[s, _HEAD, 0], joints2d[s, _HEAD, 1]
        if np.isfinite(u) and np.isfinite(v) and 0 <= u < W and 0 <= v < H:
            person = ids[int(math.floor(v)), int(math.floor(u))]
            masks.append(ids[rows][:, cols] == person)
        else:
            masks.append(np.zeros(out_size, dtype=bool))
        del ids

    H, W = full_size
    h, w = out_size
    K = scale_intrinsics(a["intrinsics"].astype(np.float64), w / W, h / H)
    return Sequence(
        name=name,
        joints_world=gta21_to_gta19(joints21).astype(np.float32),
        joint_set="GTA19",
        fps=float(fps),
        world2cam=world2cam,
        intrinsics=K,
        image_frames=np.asarray(starts, dtype=np.int32),
        rgb=np.stack(rgbs),
        depth=np.stack(depths).astype(np.float32),
        scene_id=scene_id,
        split=split_of(name, scene_id),
        person_mask=np.stack(masks).astype(bool),
        meta={"source": "gta_im", "raw_sequence": name, "near_far": clip_source,
              "scene_from": scene_source},
    )


# ---- the converter -----------------------------------------------------------------------------
def convert_gta_im(raw: str | os.PathLike, out: str | os.PathLike, *, height: int | None = 180,
                   window_step: int = 5, splits: Mapping[str, Iterable] | None = None,
                   default_split: str = "train", overwrite: bool = False, progress: bool = True,
                   fps: float = RELEASE_FPS, min_frames: int = 65,
                   scenes: str | os.PathLike | Mapping[str, Any] | None = None,
                   split_file: str | os.PathLike | None = None) -> dict[str, Any]:
    """Convert GTA-IM raw sequences in ``raw`` into a processed root at ``out``.

    ``raw`` is a folder of sequence folders, or one sequence folder. ``splits`` maps a split name
    (``sgm.data.format.SPLITS``) to room ids and/or sequence names; unlisted sequences get
    ``default_split``. ``split_file`` (exclusive with ``splits``) is a split file such as the
    committed ``splits/gta_im_paper.yaml`` (:func:`split_from_file`). ``scenes``
    maps sequence name -> scene id (a YAML/JSON path or a mapping) for releases whose
    ``realtimeinfo.gz`` holds no room id. ``height=None`` keeps the native resolution. Only the
    30 fps release converts. Returns a summary dict (``converted``, ``skipped``,
    ``skip_reasons``, ``splits``, ``scenes``, ``out``).
    """
    if height is not None and (int(height) != height or height < 1):
        raise ValueError(f"height must be a positive integer or None, got {height!r}")
    if int(window_step) != window_step or window_step < 1:
        raise ValueError(f"window_step must be a positive integer, got {window_step!r}")
    if int(min_frames) != min_frames or min_frames < 1:
        raise ValueError(f"min_frames must be a positive integer, got {min_frames!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps!r}")
    if fps != RELEASE_FPS:
        raise ValueError(f"gta_im.fps={fps:g}: only the {RELEASE_FPS:g} fps release converts (the paper's "
                         f"windows, 65 frames with step 5, are defined at {RELEASE_FPS:g} fps; at 5 fps "
                         "they would span 13 s and step 1 s); convert the 30 fps release")
    if splits and split_file:
        raise ValueError("give gta_im.splits or gta_im.split_file, not both")
    raw_path = Path(raw).resolve()
    seq_dirs = find_sequence_dirs(raw_path)
    scene_map = dict(scenes) if isinstance(scenes, Mapping) else load_scene_map(scenes)
    scene_map = {str(k): scene_key(v) for k, v in scene_map.items()}
    skipped: dict[str, str] = {}
    scene_of = resolve_scene_ids(seq_dirs, scene_map, skipped)
    if split_file:
        splits = split_from_file(split_file, {n: s for n, (s, _) in scene_of.items()})
    split_of = _SplitRule(splits, default_split)

    from tqdm.auto import tqdm

    entries: list[dict[str, Any]] = []
    with atomic_output_dir(out, overwrite) as tmp:
        seq_root = tmp / SEQUENCE_DIR
        seq_root.mkdir()
        todo = [d for d in seq_dirs if d.name in scene_of]
        for seq_dir in tqdm(todo, desc="GTA-IM", unit="seq", disable=not progress):
            try:
                seq = _convert_one(seq_dir, height=height, window_step=int(window_step), fps=fps,
                                   min_frames=int(min_frames), split_of=split_of,
                                   scene=scene_of[seq_dir.name])
            except _Skip as e:
                skipped[seq_dir.name] = str(e)
                log.warning("skipping GTA-IM sequence %s: %s", seq_dir.name, e)
                continue
            rel = f"{SEQUENCE_DIR}/{seq.name}.npz"
            save_sequence(seq, tmp / rel)
            entries.append(index_entry(seq, rel))
            del seq
        if not entries:
            first = next(iter(skipped.items()))
            raise ValueError(f"no GTA-IM sequence converted from {raw_path}: all {len(skipped)} skipped "
                             f"(first: {first[0]}: {first[1]})".replace("\n", " "))
        info = {
            "raw": str(raw_path), "height": height, "window_step": int(window_step), "fps": float(fps),
            "min_frames": int(min_frames), "default_split": default_split,
            "split_file": None if not split_file else str(Path(split_file).resolve()),
            "scene_map": scene_map,
            "splits": {k: [str(i) for i in ([v] if isinstance(v, (str, int)) else v)]
                       for k, v in (splits or {}).items()},
            "num_converted": len(entries), "num_skipped": len(skipped), "skipped": skipped,
            "rgb_resize": "pillow box (bilinear when upscaling), corner-aligned",
            "depth_resize": "nearest at output pixel centres, decoded at full resolution",
            "mask_resize": "nearest at output pixel centres",
        }
        write_index(tmp, "gta_im", entries, info)
    return conversion_summary(out, "gta_im", entries, skipped)
