"""Torch dataset of windows and the Lightning DataModule over a processed root.

A processed root is ``<root>/index.json`` + ``<root>/sequences/*.npz`` (``sgm.data.io``) and,
once computed, ``<root>/stats.json`` (``sgm.data.stats``). Each split's sequences are loaded once
(images included) and kept as loaded: a sequence with one static image holds that one image,
shared by all of its windows. Samples are cut on the fly by ``sgm.data.windows.extract_window``.
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any, Sequence as TypingSequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, default_collate, get_worker_info

from sgm.data.format import Sequence, load_sequence
from sgm.data.root import DataRoot
from sgm.data.stats import compute_stats, load_stats, save_stats, stats_match
from sgm.data.windows import (
    WindowSpec,
    build_window_index,
    extract_window,
    format_skips,
    split_entries,
)
from sgm.data.ground import BevSpec, ground_basis, mirror_floor, obstacle_field
from sgm.geometry import depth_to_points
from sgm.metrics.scene_geometry import floor_plane_from_world2cam
from sgm.skeleton import get_joint_set

log = logging.getLogger(__name__)


class EpochShuffleSampler(Sampler[int]):
    """A shuffle that is a function of (seed, epoch) only, so that a run resumed from a
    checkpoint at an epoch boundary sees the same order as an uninterrupted one. Lightning
    calls ``set_epoch`` at the start of every epoch (and wraps it for DDP)."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = int(n), int(seed), 0
        self._resume: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume_at(self, epoch: int, start: int) -> None:
        """The next iteration over ``epoch`` starts at its ``start``-th index (a run resumed
        mid-epoch: those windows were trained before the checkpoint); once, then every epoch is
        whole again. ``__len__`` stays the whole epoch's (Lightning counts the batches so)."""
        self.epoch, self._resume = int(epoch), (int(epoch), int(start))

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        g = torch.Generator()
        g.manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.n, generator=g).tolist()
        resume, self._resume = self._resume, None
        if resume is not None and resume[0] == self.epoch:
            order = order[resume[1]:]
        return iter(order)


class ResumableLoader(DataLoader):
    """The training loader: Lightning keeps its ``state_dict()`` in every checkpoint (the sampler's
    epoch and how many of its batches were trained, read from the trainer through ``position``)
    and hands it back to ``load_state_dict()`` on resume, where the sampler skips those batches, so
    that a run resumed mid-epoch trains on the batches an uninterrupted run would."""

    position = None  #: callable -> batches of the current epoch trained so far (set by the datamodule)

    def state_dict(self) -> dict[str, Any]:
        s = self.sampler
        if not isinstance(s, EpochShuffleSampler) or self.position is None:
            return {}
        return {"epoch": int(s.epoch), "batches": int(self.position()), "batch_size": int(self.batch_size),
                "windows": len(s)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        s = self.sampler
        if not state or not isinstance(s, EpochShuffleSampler):
            return
        if int(state["windows"]) != len(s) or int(state["batch_size"]) != int(self.batch_size):
            log.warning("the checkpoint's training loader had %s windows in batches of %s, this one %d in batches "
                        "of %d: the resumed epoch starts from its beginning", state["windows"], state["batch_size"],
                        len(s), self.batch_size)
            return
        s.resume_at(int(state["epoch"]), int(state["batches"]) * int(self.batch_size))


class FixedShuffleSampler(EpochShuffleSampler):
    """One seeded permutation for every epoch (validation: the same windows each time)."""

    def set_epoch(self, epoch: int) -> None:
        pass


class EmptySplitError(ValueError):
    """A split has no sequences or no valid windows (the message says which and why)."""


def _scene_pixel_intrinsics(K: np.ndarray, stride: int) -> np.ndarray:
    """Intrinsics of ``depth[::stride, ::stride]`` with its pixel centres kept at the source
    centres: u_sub + 0.5 = (u_src + 0.5 - 0.5) / stride + 0.5 for sampled pixels."""
    Ks = np.array(K, dtype=np.float64, copy=True)
    Ks[0, 0] /= stride
    Ks[1, 1] /= stride
    Ks[0, 2] = (Ks[0, 2] - 0.5) / stride + 0.5
    Ks[1, 2] = (Ks[1, 2] - 0.5) / stride + 0.5
    return Ks


def collate_windows(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Batch window samples: same result as ``default_collate`` (a dict of stacked tensors).

    In the main process the stacking is done by numpy: torch's multi-threaded ``stack`` of
    small tensors can be 100x slower when the CPU cores are oversubscribed. Worker processes
    (one torch thread each) use ``default_collate``, which writes into shared memory directly.
    """
    if get_worker_info() is not None or not items or not all(
            isinstance(v, torch.Tensor) and v.device.type == "cpu" for v in items[0].values()):
        return default_collate(items)
    return {k: torch.from_numpy(np.stack([it[k].numpy() for it in items])) for k in items[0]}


class WindowDataset(Dataset):
    """Windows of one split of a processed root, as dicts of torch tensors.

    ``sequences``: already loaded sequences to use as they are (no split filtering; ``root``
    may then be None). ``scene_names``: the scene list whose positions are the ``scene_id``
    codes (default: the sorted scene ids of the whole index, so codes agree across splits).
    """

    def __init__(self, root: str | os.PathLike | None, split: str, spec: WindowSpec = WindowSpec(),
                 sequences: TypingSequence[Sequence] | None = None,
                 scene_names: TypingSequence[str] | None = None, flip: bool = False,
                 bev: BevSpec | None = None):
        self.root = None if root is None else Path(root)
        self.flip = bool(flip)  # windows len..2 len-1: the mirror images of 0..len-1 (mirror_window)
        self.bev = bev  # also give each window its bird's-eye obstacle field (sgm.data.ground)
        self.data: DataRoot | None = None  # the opened root (None for given sequences)
        self.split = split
        self.spec = spec
        if sequences is None:
            if root is None:
                raise ValueError("WindowDataset needs a root or sequences")
            data = self.data = DataRoot.open(root)
            entries = data.entries(split)
            if not entries:
                present = sorted({e.get("split") for e in data.index["sequences"]})
                raise EmptySplitError(f"{root}: split {split!r} has no sequences (splits present: {present})")
            sequences = [load_sequence(data.sequence_path(e)) for e in entries]
            all_scenes = list(data.scene_names)
        else:
            sequences = list(sequences)
            all_scenes = sorted({s.scene_id for s in sequences})
        self.sequences: list[Sequence] = sequences
        self.scene_names: tuple[str, ...] = tuple(scene_names) if scene_names is not None else tuple(all_scenes)
        code = {n: i for i, n in enumerate(self.scene_names)}
        missing = sorted({s.scene_id for s in sequences} - set(code))
        if missing:
            raise ValueError(f"scene ids {missing} are not in scene_names {list(self.scene_names)}")
        self._scene_code = np.array([code[s.scene_id] for s in sequences], dtype=np.int64)
        joint_sets = sorted({s.joint_set for s in sequences})
        if len(joint_sets) > 1:
            raise ValueError(f"{self._where()}: split {split!r} mixes joint sets {joint_sets}")
        self.index, self.skipped = build_window_index(sequences, spec)
        if len(self.index) == 0:
            raise EmptySplitError(
                f"{self._where()}: split {split!r} has no valid windows of {spec.length} frames "
                f"(step {spec.step}) in {len(sequences)} sequences; skipped: {format_skips(self.skipped)}")
        self._points_cache: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._field_cache: dict[tuple[int, int, bool], tuple[np.ndarray, np.ndarray]] = {}

    def _where(self) -> str:
        return str(self.root) if self.root is not None else "<given sequences>"

    # ---- properties ------------------------------------------------------------------------
    @property
    def joint_set(self) -> str:
        return self.sequences[0].joint_set

    @property
    def num_joints(self) -> int:
        return get_joint_set(self.joint_set).num_joints

    def __len__(self) -> int:
        return int(len(self.index)) * (2 if self.flip else 1)

    def window(self, i: int) -> tuple[int, int]:
        """(sequence index, start frame) of window ``i`` (of the window it mirrors, with ``flip``)."""
        s, t = self.index[i % len(self.index)]
        return int(s), int(t)

    def sequence(self, i: int) -> Sequence:
        return self.sequences[self.window(i)[0]]

    def scene_name(self, i: int) -> str:
        return self.sequences[self.window(i)[0]].scene_id

    def sequence_name(self, i: int) -> str:
        return self.sequences[self.window(i)[0]].name

    # ---- samples ---------------------------------------------------------------------------
    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if i < 0:
            i += len(self)
        s, t = self.window(i)
        w = extract_window(self.sequences[s], t, self.spec, seq_idx=s)
        if i >= len(self.index):
            seq = self.sequences[s]
            w = mirror_window(w, self.joint_set, seq.rgb.shape[2])
        out = {k: torch.from_numpy(np.asarray(v)) for k, v in w.items()}
        out.update({k: torch.from_numpy(v) for k, v in self.ground(i).items()})
        out["scene_id"] = torch.tensor(int(self._scene_code[s]), dtype=torch.int64)
        out["index"] = torch.tensor(int(i), dtype=torch.int64)
        return out

    def ground(self, i: int) -> dict[str, np.ndarray]:
        """Window ``i``'s ``floor`` plane (4,) and gravity-aligned ``ground`` basis (3, 3) in its
        camera frame (NaN without scene geometry), and with ``bev`` its obstacle field ``bev``
        (size, size) and the field's ``bev_origin`` (2,) (``sgm.data.ground``)."""
        s, t = self.window(i)
        seq, mirrored = self.sequences[s], i >= len(self.index)
        if seq.geometry is None:
            floor = np.full(4, np.nan, dtype=np.float32)
        else:
            floor = floor_plane_from_world2cam(seq.world2cam_at(t)).numpy().astype(np.float32)
        if mirrored:
            floor = mirror_floor(floor)
        basis = ground_basis(floor)
        out = {"floor": floor, "ground": basis}
        if self.bev is not None:
            key = (s, seq.image_index(t), mirrored)
            if key not in self._field_cache:  # one per condition image (and its mirror image)
                pts = self.scene_points(i, stride=2)
                if mirrored:
                    pts = pts * np.array([-1.0, 1.0, 1.0], dtype=np.float32)
                self._field_cache[key] = obstacle_field(pts, floor, basis, self.bev)
            out["bev"], out["bev_origin"] = self._field_cache[key]
        return out

    def scene_points(self, i: int, stride: int = 1) -> np.ndarray:
        """(N, 3) float32 camera-frame points (camera of the window's condition frame) of the
        full condition depth map, person pixels and pixels without depth removed.

        ``stride`` > 1 keeps every stride-th pixel in each direction (exact pixel centres).
        """
        s, t = self.window(i)
        seq = self.sequences[s]
        img = seq.image_index(t)
        key = (s, img, int(stride))
        pts = self._points_cache.get(key)
        if pts is None:
            st = int(stride)
            depth = seq.depth[img][::st, ::st]
            mask = None if seq.person_mask is None else seq.person_mask[img][::st, ::st]
            K = seq.intrinsics if st == 1 else _scene_pixel_intrinsics(seq.intrinsics, st)
            pts = depth_to_points(depth, K, mask)
            pts.setflags(write=False)
            self._points_cache[key] = pts
            while len(self._points_cache) > 4:
                self._points_cache.popitem(last=False)
        else:
            self._points_cache.move_to_end(key)
        return pts


def _other_side(name: str) -> str:
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def mirror_window(w: dict[str, np.ndarray], joint_set: str, image_width: int) -> dict[str, np.ndarray]:
    """The mirror image of a window (flip augmentation): the crop and its depth flipped left to
    right, camera-frame x -> -x for every joint, left and right joints swapped, and the principal
    points moved so that projection still holds (u -> W - u with pixel i covering [i, i + 1))."""
    js = get_joint_set(joint_set)
    swap = [js.index(_other_side(n)) for n in js.names]
    out = dict(w)
    out["rgb"] = np.ascontiguousarray(w["rgb"][..., ::-1])
    out["depth"] = np.ascontiguousarray(w["depth"][..., ::-1])
    S = w["rgb"].shape[-1]
    K = w["intrinsics"].copy()
    K[0, 2] = S - K[0, 2]
    out["intrinsics"] = K
    F = w["full_intrinsics"].copy()
    F[0, 2] = image_width - F[0, 2]
    out["full_intrinsics"] = F
    c = S * float(w["full_intrinsics"][0, 0]) / float(w["intrinsics"][0, 0])  # the crop's side in image pixels
    out["crop_origin"] = np.array([int(round(image_width - w["crop_origin"][0] - c)), int(w["crop_origin"][1])],
                                  dtype=np.int64)
    neg = np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    out["start_root"] = w["start_root"] * neg
    out["traj"] = w["traj"] * neg
    out["init_pose"] = np.ascontiguousarray(w["init_pose"][swap] * neg)
    out["poses"] = np.ascontiguousarray(w["poses"][:, swap] * neg)
    return out


class SceneMotionDataModule(L.LightningDataModule):
    """Train / val / test loaders of windows over one processed root.

    ``stats`` (sgm.data.stats) are loaded from ``<root>/stats.json``; when absent they are
    computed from the training split and saved; when present but computed for another window
    length/step they are recomputed in memory (the file is left alone) with a warning.
    ``seed`` fixes the training shuffle (None: the global torch RNG, e.g. ``seed_everything``).
    """

    def __init__(self, root: str | os.PathLike, batch_size: int = 32, num_workers: int = 0,
                 window_length: int = 65, window_step: int = 5, crop_px: int | None = None,
                 crop_size: int = 128, train_split: str = "train", val_split: str | None = "val",
                 test_splits: TypingSequence[str] = ("test", "test_view"), pin_memory: bool = False,
                 seed: int | None = None, flip: bool = False, bev: dict[str, Any] | None = None):
        super().__init__()
        self.save_hyperparameters()  # plain values only: checkpoints are read weights-only
        self.bev = None if bev is None else BevSpec.from_config(bev)  # the windows' obstacle fields
        self.root = Path(root)
        self.flip = bool(flip)  # the training set also holds every window's mirror image
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.spec = WindowSpec(int(window_length), int(window_step),
                               None if crop_px is None else int(crop_px), int(crop_size))
        self.train_split = train_split
        self.val_split = val_split
        self.test_splits = tuple(test_splits)
        self.pin_memory = bool(pin_memory)
        self.seed = seed
        self.train_set: WindowDataset | None = None
        self.val_set: WindowDataset | None = None
        self.test_sets: dict[str, WindowDataset] = {}
        self.stats: dict[str, Any] | None = None
        self._data: DataRoot | None = None
        self._tests_built = False
        self._val_built = False

    # ---- index-level facts (available before setup) ------------------------------------------
    @property
    def data(self) -> DataRoot:
        """The opened root (checked and its index read once, then handed to every dataset)."""
        if self._data is None:
            self._data = DataRoot.open(self.root)
        return self._data

    @property
    def index(self) -> dict[str, Any]:
        return self.data.index

    @property
    def scene_names(self) -> tuple[str, ...]:
        return self.data.scene_names

    def _split_present(self, split: str | None) -> bool:
        return split is not None and bool(split_entries(self.index, split))

    @property
    def joint_set(self) -> str:
        names = sorted({e["joint_set"] for e in self.index["sequences"]})
        if len(names) != 1:
            raise ValueError(f"{self.root}: the index mixes joint sets {names}")
        return names[0]

    @property
    def num_joints(self) -> int:
        return get_joint_set(self.joint_set).num_joints

    @property
    def fps(self) -> float:
        rates = sorted({float(e["fps"]) for e in self.index["sequences"]})
        if len(rates) != 1:
            raise ValueError(f"{self.root}: the index mixes frame rates {rates}")
        return rates[0]

    # ---- setup -----------------------------------------------------------------------------------
    def _dataset(self, split: str) -> WindowDataset:
        return WindowDataset(self.data, split, self.spec, scene_names=self.scene_names,
                             flip=self.flip and split == self.train_split, bev=self.bev)

    def setup(self, stage: str | None = None) -> None:
        _ = self.data.index  # the folder checked (one line when missing) and its index read, once
        if stage in (None, "fit") and self.train_set is None:
            self.train_set = self._dataset(self.train_split)
        if stage in (None, "fit", "validate") and not self._val_built:
            if self._split_present(self.val_split):
                self.val_set = self._dataset(self.val_split)
            else:
                log.info("%s: no %r split; validation disabled", self.root, self.val_split)
            self._val_built = True
        if stage in (None, "test") and not self._tests_built:
            for split in self.test_splits:
                if self._split_present(split):
                    self.test_sets[split] = self._dataset(split)
                else:
                    log.info("%s: no %r split; skipping it for testing", self.root, split)
            self._tests_built = True
        if self.stats is None:
            self.stats = self._load_or_compute_stats()

    def _load_or_compute_stats(self) -> dict[str, Any]:
        train_seqs = self.train_set.sequences if self.train_set is not None else None
        try:
            stats = load_stats(self.root)
        except FileNotFoundError:
            stats = None
        except ValueError as e:  # a cache: a corrupted or unreadable one is rebuilt
            log.warning("%s; recomputing it", e)
            stats = None
        if stats is not None and stats_match(stats, self.spec, self.joint_set) and stats.get("split") == self.train_split:
            return stats
        fresh = compute_stats(self.root, self.spec, sequences=train_seqs, split=self.train_split)
        if stats is None:
            path = save_stats(self.root, fresh)
            log.info("%s: computed and saved %s (%d training windows)", self.root, path, fresh["num_windows"])
        else:
            log.warning("%s: stats.json was computed for other windows (%s, split %r); using statistics "
                        "recomputed in memory for length %d step %d", self.root, stats.get("window"),
                        stats.get("split"), self.spec.length, self.spec.step)
        return fresh

    # ---- loaders -------------------------------------------------------------------------------
    def _loader(self, ds: Dataset, train: bool, spread: bool = False) -> DataLoader:
        sampler = EpochShuffleSampler(len(ds), int(self.seed)) if train and self.seed is not None else None
        if spread:  # one fixed shuffle: a few val batches then cover many sequences, not one
            sampler = FixedShuffleSampler(len(ds), 12345 if self.seed is None else int(self.seed))
        cls = ResumableLoader if isinstance(sampler, EpochShuffleSampler) and train else DataLoader
        loader = cls(ds, batch_size=self.batch_size, shuffle=train and sampler is None, drop_last=train,
                     sampler=sampler, num_workers=self.num_workers, pin_memory=self.pin_memory,
                     persistent_workers=self.num_workers > 0, collate_fn=collate_windows)
        if cls is ResumableLoader:
            loader.position = self._trained_batches
        return loader

    def _trained_batches(self) -> int:
        """Batches of the current epoch that finished their training step (Lightning's count)."""
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 0
        return int(trainer.fit_loop.epoch_loop.batch_progress.current.processed)

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            self.setup("fit")
        if len(self.train_set) < self.batch_size:
            log.warning("%s: %d training windows < batch size %d: drop_last leaves no batch",
                        self.root, len(self.train_set), self.batch_size)
        return self._loader(self.train_set, train=True)

    def val_dataloader(self) -> DataLoader | list:
        if not self._val_built:
            self.setup("validate")
        return [] if self.val_set is None else self._loader(self.val_set, train=False, spread=True)

    def test_dataloader(self) -> list[DataLoader]:
        """One loader per present test split, in the order of ``test_split_names``."""
        if not self._tests_built:
            self.setup("test")
        return [self._loader(ds, train=False, spread=True) for ds in self.test_sets.values()]

    @property
    def test_split_names(self) -> list[str]:
        return list(self.test_sets)
