"""ERD motion feature extractors for Motion FID (paper sec. 4.3; Fragkiadaki et al. 2015).

Motion representation
---------------------
A *motion* is a float tensor (B, T, J, 3) of joint positions in metres, in the camera frame of
its condition image: ``X = poses + start_root + traj`` of a window (``sgm.data.windows``). The
generated (and the matching real) frames are the window's frames 1..64 (T = 64); frame 0, the
condition frame, may be included (T = 65, see "Clips" below).

Per-frame features (``motion_frame_features``), computed per *clip*:
  * the clip is translated so that its first-frame root is at the origin (translation
    invariance; orientation is kept, it is the condition camera's);
  * frame t is ``[root-relative pose (J*3, flattened, joint-major), root velocity (3)]`` with
    ``v_t = r_t - r_{t-1}`` in metres/frame and ``v_0 = 0`` (the first frame's root relative
    to the clip origin): a vector of ``J*3 + 3`` numbers (60 for GTA19);
  * then z-normalised with the per-dimension mean/std of the extractor's training clips
    (``MotionNorm``, saved with the extractor; std floored at ``STD_FLOOR`` because the root's
    own row of the root-relative pose is identically 0).

Clips
-----
For a clip length L, a motion of T frames is cut into ``T // L`` non-overlapping clips aligned
to its LAST frame (clip k covers frames ``[T - (n - k) L, T - (n - k - 1) L)``), so a 64-frame
motion gives exactly 64 / L clips and a 65-frame motion (condition frame included) drops its
frame 0. ERD training clips are cut the same way from the frames 1..64 of every valid training
window (windows of ``WindowSpec()``, 65 frames with step 5, as the generator sees them).

The ERD (``ERD``)
-----------------
Encoder FC(enc) -> ReLU -> FC(enc); ``layers`` LSTM layers of ``lstm`` units; decoder
FC(dec[0]) -> ReLU -> FC(dec[1]) -> ReLU -> linear to the frame vector. Paper widths: enc 500,
lstm 1000, 2 layers, dec (500, 100) (``PAPER_WIDTHS``, the class defaults). On a CPU we use
enc 128, lstm 256, 2 layers, dec (128, 64) (``CPU_WIDTHS``, the defaults of ``train_erd`` /
``train_erd_bundle``), giving 256-d features. Training: next-frame regression with teacher
forcing (input frames 0..L-2 predict frames 1..L-1, MSE in normalised units), Adam, gradient
norm clipped at 1, Gaussian input noise whose std grows over the epochs (Fragkiadaki et al.'s
curriculum; default linear 0.01 -> 0.2 normalised units, clean targets), bf16 autocast where
supported (``amp="auto"``; weights, loss and features stay float32), one CPU thread by default
(``torch_threads``). Features
(``ERD.features``) are the final hidden state of the last LSTM layer after the clip's last
frame, with a zero initial state, in eval mode, without gradients; an ERD accepts clips of any
length T >= 2 (the LSTM just runs T steps), so each of the three extractors (trained on 16, 32,
64 frames) is evaluated on clips of 2, 4, ..., 64 frames (``sgm.metrics.motion_fid``).

Bundles
-------
``train_erd_bundle`` trains one ERD per length (16, 32, 64) with the CPU widths, 10 epochs over a
seeded random subset of ``256000 // L`` training clips (the default benchmark's windows overlap
13-fold), batches of ``2048 // L`` clips, lr 1e-3.

``ERDBundle`` = the extractors (one per training length) + their ``MotionNorm`` + metadata
(joint set, root joint, fps, widths, clip lengths, training data root and index hash, training
settings, version). ``save_erd_bundle`` writes ``torch.save`` of state dicts and plain metadata
atomically; the default location is ``<root>/erd/erd_bundle.pt``, beside the processed data.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np
import torch
from torch import nn

from sgm.atomic import CorruptFileError
from sgm.precision import bf16_is_fast
from sgm.safe_load import load as safe_load

__all__ = [
    "PAPER_WIDTHS",
    "CPU_WIDTHS",
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "ERD",
    "MotionNorm",
    "ERDBundle",
    "motion_frame_features",
    "cut_clips",
    "load_window_motions",
    "noise_curriculum",
    "fit_erd",
    "train_erd",
    "train_erd_bundle",
    "save_erd_bundle",
    "load_erd_bundle",
    "default_bundle_path",
    "index_hash",
    "torch_threads",
]

#: The paper's widths (Fragkiadaki et al.'s ERD): the defaults of the ``ERD`` class.
PAPER_WIDTHS: dict[str, Any] = {"enc": 500, "lstm": 1000, "layers": 2, "dec": (500, 100)}
#: Smaller widths used on a CPU: the defaults of ``train_erd`` and ``train_erd_bundle``.
CPU_WIDTHS: dict[str, Any] = {"enc": 128, "lstm": 256, "layers": 2, "dec": (128, 64)}

BUNDLE_FORMAT = "sgm.erd_bundle"
BUNDLE_VERSION = 1
BUNDLE_DIR = "erd"
BUNDLE_NAME = "erd_bundle.pt"
#: Held while an ERD's weights are drawn from the (process-global) torch RNG, so that extractors
#: trained in parallel threads get the weights of their own seed.
_INIT_LOCK = threading.Lock()
#: Floor of the normalisation std (metres, or metres/frame for the velocity).
STD_FLOOR = 1e-3

#: ``train_erd_bundle`` defaults, sized so that the default synthetic benchmark (~20k training
#: windows) trains all three extractors in a few minutes on 2 CPU cores.
BUNDLE_EPOCHS = 10
BUNDLE_MAX_FRAMES = 256_000  # training frames per extractor: max_clips = BUNDLE_MAX_FRAMES // L
BUNDLE_BATCH_FRAMES = 2048  # frames per batch: batch_size = BUNDLE_BATCH_FRAMES // L


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run a block with ``torch.set_num_threads(n)`` (restored afterwards); None: unchanged.

    The ERDs' many small sequential LSTM steps gain little from a second thread and slow down
    by up to 40x when another process holds one of the cores (OpenMP barriers wait for the
    descheduled thread; measured on the 2-core machines), so training and feature extraction
    default to one thread on the CPU.
    """
    old = torch.get_num_threads()
    if n is None or int(n) == old:
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)


# ------------------------------------------------------------------------------- features
def motion_frame_features(motions, root: int) -> torch.Tensor:
    """Per-frame vectors (B, T, J*3 + 3) of motions (B, T, J, 3), each taken as one clip.

    ``[root-relative joints flattened, root velocity]`` with ``v_0 = 0`` (module docstring).
    Keeps the input's floating dtype (float32 for anything else) and device.
    """
    x = torch.as_tensor(motions)
    if not x.is_floating_point():
        x = x.float()
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"motions must be (B, T, J, 3), got shape {tuple(x.shape)}")
    r = x[:, :, root]  # (B, T, 3)
    r = r - r[:, :1]  # clip origin at the first-frame root
    pose = (x - x[:, :, root:root + 1]).flatten(2)  # (B, T, J*3)
    vel = torch.zeros_like(r)
    vel[:, 1:] = r[:, 1:] - r[:, :-1]
    return torch.cat([pose, vel], dim=-1)


def cut_clips(motions, clip_len: int) -> torch.Tensor:
    """(B, T, J, 3) -> (B * (T // L), L, J, 3): non-overlapping clips aligned to the last frame.

    Clips of one motion are consecutive in the output (motion-major, time order).
    """
    x = torch.as_tensor(motions)
    L = int(clip_len)
    if L < 1:
        raise ValueError(f"clip length must be >= 1, got {L}")
    B, T = x.shape[:2]
    n = T // L
    if n == 0:
        return x[:, :0].reshape((0, L) + tuple(x.shape[2:]))
    return x[:, T - n * L:].reshape((B * n, L) + tuple(x.shape[2:]))


@dataclass
class MotionNorm:
    """Per-dimension z-normalisation of frame vectors: ``(f - mean) / std``."""

    mean: torch.Tensor  # (F,) float32
    std: torch.Tensor  # (F,) float32, >= STD_FLOOR

    @classmethod
    def fit(cls, frames, std_floor: float = STD_FLOOR) -> "MotionNorm":
        """Population mean/std over every frame of ``frames`` (..., F), in float64."""
        f = torch.as_tensor(frames).detach().to("cpu", torch.float64)
        f = f.reshape(-1, f.shape[-1])
        if f.shape[0] == 0:
            raise ValueError("MotionNorm.fit needs at least one frame")
        mean = f.mean(dim=0)
        std = f.std(dim=0, correction=0).clamp_min(std_floor)
        return cls(mean.float(), std.float())

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        m = self.mean.to(frames.device, frames.dtype)
        s = self.std.to(frames.device, frames.dtype)
        return (frames - m) / s

    @property
    def dim(self) -> int:
        return int(self.mean.numel())

    def to_dict(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean.detach().cpu().clone(), "std": self.std.detach().cpu().clone()}

    @classmethod
    def from_dict(cls, d: dict[str, torch.Tensor]) -> "MotionNorm":
        return cls(torch.as_tensor(d["mean"]).float(), torch.as_tensor(d["std"]).float())


# ------------------------------------------------------------------------------------ model
class ERD(nn.Module):
    """Encoder-Recurrent-Decoder (Fragkiadaki et al. 2015) over normalised frame vectors.

    Defaults are the paper's widths (``PAPER_WIDTHS``); the CPU training default is
    ``CPU_WIDTHS`` (enc 128, lstm 256, 2 layers, dec (128, 64)). ``dropout`` (between LSTM
    layers, training only) is 0 by default.
    """

    def __init__(self, in_dim: int, enc: int = 500, lstm: int = 1000, layers: int = 2,
                 dec: Sequence[int] = (500, 100), dropout: float = 0.0):
        super().__init__()
        self.in_dim, self.enc_dim, self.lstm_dim, self.num_layers = int(in_dim), int(enc), int(lstm), int(layers)
        self.dec_dims = tuple(int(d) for d in dec)
        self.dropout = float(dropout)
        if min(self.in_dim, self.enc_dim, self.lstm_dim, self.num_layers) < 1 or any(d < 1 for d in self.dec_dims):
            raise ValueError(f"ERD widths must be >= 1: {self.config}")
        self.encoder = nn.Sequential(nn.Linear(self.in_dim, self.enc_dim), nn.ReLU(),
                                     nn.Linear(self.enc_dim, self.enc_dim))
        self.lstm = nn.LSTM(self.enc_dim, self.lstm_dim, num_layers=self.num_layers, batch_first=True,
                            dropout=self.dropout if self.num_layers > 1 else 0.0)
        dec_layers: list[nn.Module] = []
        width = self.lstm_dim
        for d in self.dec_dims:
            dec_layers += [nn.Linear(width, d), nn.ReLU()]
            width = d
        dec_layers.append(nn.Linear(width, self.in_dim))
        self.decoder = nn.Sequential(*dec_layers)

    @property
    def config(self) -> dict[str, Any]:
        return {"in_dim": self.in_dim, "enc": self.enc_dim, "lstm": self.lstm_dim, "layers": self.num_layers,
                "dec": list(self.dec_dims), "dropout": self.dropout}

    @property
    def feature_dim(self) -> int:
        return self.lstm_dim

    def _zero_state(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = x.new_zeros(self.num_layers, x.shape[0], self.lstm_dim)
        return h, torch.zeros_like(h)

    def _check(self, x: torch.Tensor) -> None:
        if x.ndim != 3 or x.shape[-1] != self.in_dim:
            raise ValueError(f"ERD expects (B, T, {self.in_dim}) frame vectors, got shape {tuple(x.shape)}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Next-frame predictions (B, T, in_dim) for normalised frames x (B, T, in_dim)."""
        self._check(x)
        out, _ = self.lstm(self.encoder(x), self._zero_state(x))
        return self.decoder(out)

    @torch.no_grad()
    def hidden_states(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, lstm) last-layer hidden state after every frame of x (B, T, in_dim), zero
        initial state, eval mode: ``hidden_states(x)[:, t]`` is the feature of ``x[:, :t + 1]``."""
        self._check(x)
        was_training = self.training
        self.eval()
        try:
            out, _ = self.lstm(self.encoder(x), self._zero_state(x))
        finally:
            self.train(was_training)
        return out

    @torch.no_grad()
    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, lstm) final hidden state of the last LSTM layer after the last frame of x (B, T,
        in_dim), T >= 1, zero initial state; always in eval mode (the mode is restored)."""
        self._check(x)
        was_training = self.training
        self.eval()
        try:
            _, (h, _) = self.lstm(self.encoder(x), self._zero_state(x))
        finally:
            self.train(was_training)
        return h[-1]


# ------------------------------------------------------------------------------ data access
def index_hash(root: str | os.PathLike) -> str:
    """First 16 hex digits of the SHA-256 of ``<root>/index.json`` (identifies the data)."""
    return hashlib.sha256((Path(root) / "index.json").read_bytes()).hexdigest()[:16]


def load_window_motions(root: str | os.PathLike, split: str = "train", spec=None, *,
                        include_condition: bool = False, max_windows: int | None = None,
                        seed: int = 0) -> tuple[np.ndarray, dict[str, Any]]:
    """Motions of the valid windows of a split: (N, T, J, 3) float32 camera-frame joints.

    T = ``spec.length - 1`` (frames 1..64), or ``spec.length`` with ``include_condition``.
    ``max_windows`` keeps a random subset (seeded, in index order). The info dict has
    ``joint_set``, ``root`` (root joint index), ``fps`` (None when mixed), ``num_windows``
    (all valid windows), ``index_hash``, ``split``.
    """
    from sgm.data.stats import load_motion_only, single_joint_set
    from sgm.data.windows import WindowSpec, build_window_index, window_motion

    spec = WindowSpec() if spec is None else spec
    from sgm.data.root import DataRoot

    root = DataRoot.open(root)
    seqs, sizes = load_motion_only(root, split)
    js = single_joint_set(seqs, str(root), split)
    index, _ = build_window_index(seqs, spec, sizes)
    if len(index) == 0:
        raise ValueError(f"{root}: split {split!r} has no valid windows of {spec.length} frames")
    n_all = len(index)
    if max_windows is not None and max_windows < n_all:
        keep = np.sort(np.random.default_rng(seed).choice(n_all, size=int(max_windows), replace=False))
        index = index[keep]
    first = 0 if include_condition else 1
    T = spec.length - first
    out = np.empty((len(index), T, js.num_joints, 3), dtype=np.float32)
    row = 0
    for i, seq in enumerate(seqs):
        starts = index[index[:, 0] == i, 1]
        for c in range(0, len(starts), 512):
            start_root, traj, poses = window_motion(seq, starts[c:c + 512], spec.length)
            X = poses + traj[:, :, None, :] + start_root[:, None, None, :]
            out[row:row + len(X)] = X[:, first:]
            row += len(X)
    fps_set = sorted({float(s.fps) for s in seqs})
    info = {"joint_set": js.name, "root": js.root, "fps": fps_set[0] if len(fps_set) == 1 else None,
            "num_windows": int(n_all), "index_hash": index_hash(root), "split": split, "root_dir": str(root)}
    return out, info


# --------------------------------------------------------------------------------- training
def noise_curriculum(epochs: int, start: float = 0.01, end: float = 0.2) -> list[float]:
    """Input-noise std per epoch (normalised units): linear from ``start`` to ``end``."""
    if epochs <= 1:
        return [float(start)] * max(int(epochs), 0)
    return [float(start + (end - start) * e / (epochs - 1)) for e in range(int(epochs))]


def _noise_levels(schedule, epochs: int) -> list[float]:
    if schedule is None:
        return noise_curriculum(epochs)
    if callable(schedule):
        return [float(schedule(e, epochs)) for e in range(epochs)]
    if isinstance(schedule, (int, float)):
        return [float(schedule)] * epochs
    vals = [float(v) for v in schedule]
    if not vals:
        return [0.0] * epochs
    return [vals[min(e, len(vals) - 1)] for e in range(epochs)]


def _bf16_supported(device: torch.device) -> bool:
    """Whether bf16 autocast is worth using for training on ``device``."""
    try:
        if device.type == "cpu":
            return bf16_is_fast()
        if device.type == "cuda":
            return bool(torch.cuda.is_bf16_supported())
    except Exception:  # pragma: no cover - missing backend
        return False
    return False


def fit_erd(clips, root: int, *, epochs: int = 10, batch_size: int = 128, lr: float = 1e-3,
            noise_schedule: float | Sequence[float] | Callable[[int, int], float] | None = None,
            seed: int = 0, device: str | torch.device = "cpu", enc: int = CPU_WIDTHS["enc"],
            lstm: int = CPU_WIDTHS["lstm"], layers: int = CPU_WIDTHS["layers"],
            dec: Sequence[int] = CPU_WIDTHS["dec"], dropout: float = 0.0, grad_clip: float | None = 1.0,
            probe_clips: int = 256, amp: bool | str = "auto", num_threads: int | None = 1,
            progress: bool = True, desc: str = "ERD") -> tuple[ERD, MotionNorm, dict[str, Any]]:
    """Train one ERD on motion clips (N, L, J, 3) (L >= 2) by next-frame regression.

    ``noise_schedule``: input-noise std per epoch in normalised units: None (the default
    curriculum ``noise_curriculum(epochs)``), a float (constant), a sequence (one per epoch,
    the last one held) or ``f(epoch, epochs)``. Deterministic for a given seed (and device /
    thread count). History keys: ``loss`` (mean noisy training loss per epoch), ``clean_loss``
    (noise-free loss on a fixed probe subset of the clips, eval mode; entry 0 is before training,
    so it has ``epochs + 1`` entries), ``noise``, ``num_clips``, ``clip_len``, ``amp``, ``time_s``.

    ``amp``: bf16 autocast for the training forward pass (weights, the loss and the features
    stay float32); "auto" = on where bf16 is supported (``_bf16_supported``). On the 2-core Xeon
    (AVX-512, AMX) it trains the CPU-width ERD about 2.5x faster than float32 at the same loss.
    ``num_threads``: torch CPU threads while training (see ``torch_threads``; None = as set).
    """
    device = torch.device(device)
    with torch_threads(num_threads if device.type == "cpu" else None):
        return _run(_fit_erd_steps(clips, root, epochs=epochs, batch_size=batch_size, lr=lr,
                                   noise_schedule=noise_schedule, seed=seed, device=device, enc=enc, lstm=lstm,
                                   layers=layers, dec=dec, dropout=dropout, grad_clip=grad_clip,
                                   probe_clips=probe_clips, amp=amp, progress=progress, desc=desc))


def _run(steps: Iterator[None]) -> Any:
    """Drive a step generator to its end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _interleave(jobs: Sequence[Iterator[None]], workers: int) -> list[Any]:
    """Run step generators on ``workers`` threads, one step at a time in turn; their return values.

    A job's steps run one after another (never two at once), so each gives what it gives alone;
    more jobs than threads share them evenly instead of one job running alone at the end.
    """
    queue = list(range(len(jobs)))
    results: list[Any] = [None] * len(jobs)
    failed: list[BaseException] = []
    lock = threading.Lock()

    def work() -> None:
        while True:
            with lock:
                if failed or not queue:
                    return
                i = queue.pop(0)
            try:
                next(jobs[i])
            except StopIteration as done:
                results[i] = done.value
                continue
            except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
                with lock:
                    failed.append(e)
                return
            with lock:
                queue.append(i)

    threads = [threading.Thread(target=work, name=f"sgm-erd-{k}", daemon=True)
               for k in range(max(1, min(int(workers), len(jobs))))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failed:
        raise failed[0]
    return results


def _fit_erd_steps(clips, root: int, *, epochs, batch_size, lr, noise_schedule, seed, device, enc, lstm, layers,
                   dec, dropout, grad_clip, probe_clips, amp, progress, desc
                   ) -> Iterator[None]:
    """``fit_erd`` as a generator that yields after every optimiser step and returns
    ``(model, norm, history)``, so that several trainings can share threads (``_interleave``)."""
    t0 = time.perf_counter()
    device = torch.device(device)
    x = torch.as_tensor(clips)
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[1] < 2 or x.shape[0] < 1:
        raise ValueError(f"clips must be (N, L >= 2, J, 3) with N >= 1, got shape {tuple(x.shape)}")
    frames = motion_frame_features(x.to(torch.float64), root)
    norm = MotionNorm.fit(frames)
    data = norm(frames.float()).to(device)  # (N, L, F)
    N, L, F = data.shape
    levels = _noise_levels(noise_schedule, int(epochs))
    use_amp = _bf16_supported(device) if amp == "auto" else bool(amp)
    with _INIT_LOCK, torch.random.fork_rng(devices=[]):  # the global RNG: one thread at a time
        torch.manual_seed(seed)
        model = ERD(F, enc=enc, lstm=lstm, layers=layers, dec=dec, dropout=dropout)
    model.to(device)
    # foreach: each update op runs over the whole tensor list (1.7 ms a step instead of 3.9 on
    # the CPU), with the same arithmetic: the weights are bitwise those of foreach=False (tested)
    opt = torch.optim.Adam(model.parameters(), lr=lr, foreach=True)
    gen = torch.Generator(device="cpu").manual_seed(seed + 1)
    probe = data[torch.randperm(N, generator=gen)[:min(probe_clips, N)].to(device)]

    def clean_loss() -> float:
        model.eval()
        with torch.no_grad():
            return float(torch.nn.functional.mse_loss(model(probe[:, :-1]), probe[:, 1:]))

    history: dict[str, Any] = {"loss": [], "clean_loss": [clean_loss()], "noise": levels,
                               "num_clips": int(N), "clip_len": int(L), "amp": "bf16" if use_amp else None}
    bs = max(1, int(batch_size))
    epochs_iter: Iterable[int] = range(int(epochs))
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(epochs_iter, desc=f"{desc} L={L}", leave=False)
        epochs_iter = bar
    for e in epochs_iter:
        model.train()
        perm = torch.randperm(N, generator=gen).to(device)
        tot, cnt = 0.0, 0
        for b in range(0, N, bs):
            batch = data[perm[b:b + bs]]
            inp = batch[:, :-1]
            if levels[e] > 0:
                noise = torch.randn(inp.shape, generator=gen).to(device)
                inp = inp + levels[e] * noise
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_amp):
                pred = model(inp)
            loss = torch.nn.functional.mse_loss(pred.float(), batch[:, 1:])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            opt.step()
            tot += float(loss.detach()) * batch.shape[0]
            cnt += batch.shape[0]
            yield
        history["loss"].append(tot / max(cnt, 1))
        history["clean_loss"].append(clean_loss())
        if bar is not None:
            bar.set_postfix(loss=f"{history['loss'][-1]:.4f}", clean=f"{history['clean_loss'][-1]:.4f}",
                            noise=f"{levels[e]:.3f}")
    if bar is not None:
        bar.close()
    model.eval()
    model.requires_grad_(False)
    model.to("cpu")
    history["time_s"] = time.perf_counter() - t0
    return model, norm, history


def train_erd(root: str | os.PathLike, clip_len: int, *, epochs: int = 10, batch_size: int = 128,
              lr: float = 1e-3, noise_schedule=None, seed: int = 0, device: str | torch.device = "cpu",
              enc: int = CPU_WIDTHS["enc"], lstm: int = CPU_WIDTHS["lstm"], layers: int = CPU_WIDTHS["layers"],
              dec: Sequence[int] = CPU_WIDTHS["dec"], max_clips: int | None = None, progress: bool = True,
              split: str = "train", spec=None, dropout: float = 0.0, amp: bool | str = "auto",
              num_threads: int | None = 1) -> tuple[ERD, MotionNorm, dict[str, Any]]:
    """Train an ERD on real ``split`` (training) motions of processed root ``root``, cut into
    clips of ``clip_len`` frames (64 / clip_len clips from frames 1..64 of every valid window).

    ``max_clips`` keeps a seeded random subset of the clips. Returns ``(model, norm, history)``
    (see ``fit_erd``; history also has ``data``: joint set, fps, index hash, window counts).
    """
    with torch_threads(num_threads if torch.device(device).type == "cpu" else None):
        return _run(_train_erd_steps(root, clip_len, epochs=epochs, batch_size=batch_size, lr=lr,
                                     noise_schedule=noise_schedule, seed=seed, device=device, enc=enc, lstm=lstm,
                                     layers=layers, dec=dec, max_clips=max_clips, progress=progress, split=split,
                                     spec=spec, dropout=dropout, amp=amp))


def _train_erd_steps(root, clip_len, *, epochs, batch_size, lr, noise_schedule, seed, device, enc, lstm, layers,
                     dec, max_clips, progress, split, spec, dropout, amp) -> Iterator[None]:
    """``train_erd`` as a step generator (see ``_fit_erd_steps``); the data load is its first step."""
    from sgm.data.windows import WindowSpec

    spec = WindowSpec() if spec is None else spec
    L = int(clip_len)
    per_window = (spec.length - 1) // L
    if L < 2 or per_window < 1:
        raise ValueError(f"clip_len must be in [2, {spec.length - 1}], got {clip_len}")
    max_windows = None if max_clips is None else int(math.ceil(max_clips / per_window))
    motions, info = load_window_motions(root, split, spec, max_windows=max_windows, seed=seed)
    clips = cut_clips(torch.from_numpy(motions), L)
    if max_clips is not None and clips.shape[0] > max_clips:
        keep = torch.randperm(clips.shape[0], generator=torch.Generator().manual_seed(seed))[:int(max_clips)]
        clips = clips[keep.sort().values]
    yield
    model, norm, history = yield from _fit_erd_steps(
        clips, info["root"], epochs=epochs, batch_size=batch_size, lr=lr, noise_schedule=noise_schedule,
        seed=seed, device=device, enc=enc, lstm=lstm, layers=layers, dec=dec, dropout=dropout, grad_clip=1.0,
        probe_clips=256, amp=amp, progress=progress, desc="ERD")
    history["data"] = {**info, "windows_used": int(motions.shape[0]), "window": [spec.length, spec.step]}
    return model, norm, history


# ---------------------------------------------------------------------------------- bundles
@dataclass
class ERDBundle:
    """The Motion-FID extractors: ``models[L]`` / ``norms[L]`` for every training length L."""

    models: dict[int, ERD]
    norms: dict[int, MotionNorm]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.models = {int(k): v for k, v in self.models.items()}
        self.norms = {int(k): v for k, v in self.norms.items()}
        if set(self.models) != set(self.norms) or not self.models:
            raise ValueError(f"ERDBundle needs one norm per model, got models {sorted(self.models)} "
                             f"and norms {sorted(self.norms)}")
        for m in self.models.values():
            m.eval()
            m.requires_grad_(False)

    @property
    def lengths(self) -> tuple[int, ...]:
        return tuple(sorted(self.models))

    @property
    def joint_set(self) -> str | None:
        return self.meta.get("joint_set")

    @property
    def root(self) -> int:
        if "root" in self.meta:
            return int(self.meta["root"])
        from sgm.skeleton import get_joint_set
        return get_joint_set(self.meta["joint_set"]).root

    @property
    def num_joints(self) -> int | None:
        return self.meta.get("num_joints")

    @property
    def fps(self) -> float | None:
        return self.meta.get("fps")

    def feature_dim(self, length: int) -> int:
        return self.models[int(length)].feature_dim

    def copy(self) -> "ERDBundle":
        return ERDBundle({k: copy.deepcopy(m) for k, m in self.models.items()},
                         {k: MotionNorm(n.mean.clone(), n.std.clone()) for k, n in self.norms.items()},
                         copy.deepcopy(self.meta))

    def to(self, device) -> "ERDBundle":
        for m in self.models.values():
            m.to(device)
        return self

    @torch.no_grad()
    def clip_features(self, clips, length: int, num_threads: int | None = 1) -> torch.Tensor:
        """Features (N, D) of clips (N, L, J, 3) from the extractor trained on ``length`` frames
        (``num_threads`` torch CPU threads meanwhile, see ``torch_threads``)."""
        model, norm = self.models[int(length)], self.norms[int(length)]
        dev = next(model.parameters()).device
        x = torch.as_tensor(clips).to(dev, torch.float32)
        if x.shape[1] < 1:
            raise ValueError(f"clips need at least one frame, got shape {tuple(x.shape)}")
        with torch_threads(num_threads if dev.type == "cpu" else None):
            return model.features(norm(motion_frame_features(x, self.root)))

    @torch.no_grad()
    def features(self, motions, length: int, clip_len: int | None = None, num_threads: int | None = 1
                 ) -> torch.Tensor:
        """Features (B * (T // clip_len), D) of motions (B, T, J, 3) cut into last-frame-aligned
        clips of ``clip_len`` frames (the whole motion when None), by extractor ``length``."""
        x = torch.as_tensor(motions)
        clips = x if clip_len is None else cut_clips(x, clip_len)
        return self.clip_features(clips, length, num_threads)


def default_bundle_path(root: str | os.PathLike) -> Path:
    """``<root>/erd/erd_bundle.pt``: the bundle is saved beside the processed data."""
    return Path(root) / BUNDLE_DIR / BUNDLE_NAME


def _plain(v):
    """Metadata to plain Python types (a weights-only load, sgm.safe_load, reads them back)."""
    if isinstance(v, dict):
        return {str(k) if not isinstance(k, (int, str)) else k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.generic,)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def save_erd_bundle(bundle: ERDBundle, path: str | os.PathLike) -> Path:
    """Write a bundle with ``torch.save`` (state dicts, norms, plain metadata), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": BUNDLE_FORMAT,
        "version": BUNDLE_VERSION,
        "meta": _plain(bundle.meta),
        "models": {L: {"config": m.config, "state_dict": {k: v.detach().cpu().clone()
                                                         for k, v in m.state_dict().items()}}
                   for L, m in bundle.models.items()},
        "norms": {L: n.to_dict() for L, n in bundle.norms.items()},
    }
    from sgm.atomic import save_torch

    return save_torch(payload, path)  # beside the target, fsync'd, renamed; its CRC-32s verified on load


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    msg = s[0] if s else ""
    return f"{type(e).__name__}: {msg[:200]}" if msg else type(e).__name__


def load_erd_bundle(path: str | os.PathLike, joint_set: str | None = None,
                    map_location: str | torch.device = "cpu") -> ERDBundle:
    """Read a bundle written by ``save_erd_bundle``; the modules come back frozen, in eval mode.

    Raises FileNotFoundError when missing, ValueError (one line) when the file is not a
    readable ERD bundle or its joint set differs from ``joint_set``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ERD bundle (train one with sgm.metrics.erd.train_erd_bundle)")
    try:
        payload = safe_load(path, map_location=map_location)  # verified first (sgm.atomic.verify_torch_file)
    except CorruptFileError as e:
        raise ValueError(f"{path}: not a readable ERD bundle, {e.detail}: train it again with sgm-eval "
                         "task=train_erd") from None
    except Exception as e:  # corrupted / truncated / not a torch file
        raise ValueError(f"{path}: not a readable ERD bundle ({_one_line(e)})") from None
    if not isinstance(payload, dict) or payload.get("format") != BUNDLE_FORMAT:
        raise ValueError(f"{path}: not an ERD bundle (no {BUNDLE_FORMAT!r} format tag)")
    if payload.get("version") != BUNDLE_VERSION:
        raise ValueError(f"{path}: ERD bundle version {payload.get('version')!r}, expected {BUNDLE_VERSION}")
    meta = payload.get("meta") or {}
    if joint_set is not None and meta.get("joint_set") != joint_set:
        raise ValueError(f"{path}: ERD bundle was trained on joint set {meta.get('joint_set')!r}, "
                         f"not {joint_set!r}")
    try:
        models, norms = {}, {}
        for L, entry in payload["models"].items():
            cfg = dict(entry["config"])
            m = ERD(cfg.pop("in_dim"), **cfg)
            m.load_state_dict(entry["state_dict"], strict=True)
            models[int(L)] = m
            norms[int(L)] = MotionNorm.from_dict(payload["norms"][L])
            if norms[int(L)].dim != m.in_dim:
                raise ValueError(f"norm of dimension {norms[int(L)].dim} for an ERD of input {m.in_dim}")
    except Exception as e:
        raise ValueError(f"{path}: malformed ERD bundle ({_one_line(e)})") from None
    return ERDBundle(models, norms, meta)


def train_erd_bundle(root: str | os.PathLike, lengths: Sequence[int] = (16, 32, 64), *,
                     epochs: int = BUNDLE_EPOCHS, batch_size: int | None = None, lr: float = 1e-3,
                     noise_schedule=None, seed: int = 0, device: str | torch.device = "cpu",
                     enc: int = CPU_WIDTHS["enc"], lstm: int = CPU_WIDTHS["lstm"],
                     layers: int = CPU_WIDTHS["layers"], dec: Sequence[int] = CPU_WIDTHS["dec"],
                     max_clips: int | None | str = "auto", path: str | os.PathLike | None = None,
                     save: bool = True, amp: bool | str = "auto", num_threads: int | None = 1,
                     progress: bool = True, workers: int = 1) -> tuple[ERDBundle, Path | None]:
    """Train one ERD per length in ``lengths`` on the training split of ``root`` and save the
    bundle (default ``<root>/erd/erd_bundle.pt``). Returns ``(bundle, path or None)``.

    Defaults: CPU widths, ``BUNDLE_EPOCHS`` epochs, ``max_clips="auto"`` = a seeded random
    ``BUNDLE_MAX_FRAMES // L`` clips per extractor (the default synthetic benchmark's windows
    overlap 13-fold, so a subset loses little), ``batch_size`` None = ``BUNDLE_BATCH_FRAMES // L``
    clips (a constant number of frames per step). Extractor i uses seed ``seed + i``.
    ``workers`` > 1 trains the extractors on that many threads with one torch thread each
    (independent streams, so a neighbour on a core slows them down instead of stalling them),
    taking turns step by step: three extractors on two threads all progress at the same rate
    instead of the third running alone at the end. The weights are the same as with one worker.
    """
    from sgm.data.windows import WindowSpec

    spec = WindowSpec()
    models, norms, hist = {}, {}, {}
    info: dict[str, Any] = {}
    t0 = time.perf_counter()
    order = sorted(int(x) for x in lengths)
    parallel = int(workers) > 1 and len(order) > 1

    sizes = [max(8, BUNDLE_BATCH_FRAMES // L) if batch_size is None else int(batch_size) for L in order]
    jobs = [_train_erd_steps(root, L, epochs=epochs, batch_size=bs, lr=lr, noise_schedule=noise_schedule,
                             seed=seed + i, device=device, enc=enc, lstm=lstm, layers=layers, dec=dec,
                             max_clips=BUNDLE_MAX_FRAMES // L if max_clips == "auto" else max_clips,
                             progress=progress, split="train", spec=spec, dropout=0.0, amp=amp)
            for i, (L, bs) in enumerate(zip(order, sizes))]
    # torch's thread count is global: set once here, not from the worker threads
    cpu = torch.device(device).type == "cpu"
    with torch_threads((1 if parallel and num_threads is None else num_threads) if cpu else None):
        done = _interleave(jobs, int(workers)) if parallel else [_run(j) for j in jobs]
    for L, bs, (m, n, h) in zip(order, sizes, done):
        info = h.pop("data")
        models[L], norms[L] = m, n
        hist[L] = {"loss": h["loss"], "clean_loss": h["clean_loss"], "noise": h["noise"],
                   "num_clips": h["num_clips"], "batch_size": bs, "time_s": h["time_s"],
                   "windows_used": info["windows_used"], "amp": h["amp"]}
    from sgm.skeleton import get_joint_set

    js = get_joint_set(info["joint_set"])
    meta = {
        "version": BUNDLE_VERSION,
        "joint_set": js.name, "root": js.root, "num_joints": js.num_joints, "fps": info["fps"],
        "feature": "root-relative pose (J*3) + root velocity (3), per clip, z-normalised",
        "widths": {"enc": enc, "lstm": lstm, "layers": layers, "dec": list(dec)},
        "lengths": sorted(models),
        "data": {"root": str(Path(root).resolve()), "index_hash": info["index_hash"], "split": "train",
                 "num_windows": info["num_windows"], "window": info["window"]},
        "training": {"epochs": epochs, "lr": lr, "seed": seed, "noise_schedule": _plain(noise_schedule),
                     "max_clips": _plain(max_clips), "device": str(device), "num_threads": num_threads,
                     "history": hist,
                     "time_s": time.perf_counter() - t0},
    }
    bundle = ERDBundle(models, norms, meta)
    out = None
    if save:
        out = save_erd_bundle(bundle, default_bundle_path(root) if path is None else path)
    return bundle, out
