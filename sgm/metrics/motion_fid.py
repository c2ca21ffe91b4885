"""Motion FID (paper sec. 4.3): Fréchet distances between ERD features of real and generated clips.

Protocol
--------
Motions are (B, T, J, 3) camera-frame joints in metres (``sgm.metrics.erd``: normally the 64
generated frames 1..64 of a window, and the same frames of the real windows). For every clip
length c in ``clip_lengths`` (2, 4, 8, 16, 32, 64) each motion is cut into ``T // c``
non-overlapping clips aligned to its last frame (a 64-frame motion gives 64 / c clips; a 65-frame
motion drops its condition frame 0). For every extractor e of the ``ERDBundle`` (trained on 16, 32,
64 frames) and every c, the ERD features (final LSTM hidden state, D = the LSTM width) of the real
and the generated clips are summarised by float64 running sums ``sum x``, ``sum x x^T`` and ``n``
(torchmetrics states, ``dist_reduce_fx="sum"``, so DDP and ``merge_state`` just add them), and

    fid[e, c] = |mu_r - mu_g|^2 + tr S_r + tr S_g - 2 tr sqrt(S_r S_g)

(``sgm.metrics.frechet.frechet_distance`` on ``gaussian_from_sums``). Summaries: ``per_clip_len``
(mean over extractors), ``short`` (clip lengths 2, 4), ``mid`` (8, 16), ``long`` (32, 64) and
``ave`` (all (e, c) pairs); the group means are over the (e, c) pairs that have a value.

Clip lengths longer than the motions of an update are skipped for that update (noted in
``compute()['notes']``); a pair with fewer than 2 clips on either side has no value (noted too).
A pair is ``rank_deficient`` when either side has no more clips than feature dimensions: its
covariance estimate is singular (the distance stays finite but is biased; report the counts).
"""

from __future__ import annotations

import logging
import time
import warnings
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import torch
from torchmetrics import Metric

from sgm.metrics.erd import ERDBundle, motion_frame_features, torch_threads
from sgm.precision import bf16_is_fast
from sgm.metrics.frechet import frechet_distance, gaussian_from_features, gaussian_from_sums
from sgm.safe_load import load as safe_load

log = logging.getLogger(__name__)

__all__ = [
    "CLIP_LENGTHS",
    "GROUPS",
    "MotionFID",
    "pair_key",
    "extract_clip_features",
    "motion_fid_from_features",
    "motion_fid",
    "flatten_motion_fid",
    "select_motions",
    "reference_fid",
    "reference_cache_path",
    "AMP_MODES",
]

#: The paper's clip lengths.
CLIP_LENGTHS = (2, 4, 8, 16, 32, 64)
#: The paper's groups of clip lengths.
GROUPS: dict[str, tuple[int, ...]] = {"short": (2, 4), "mid": (8, 16), "long": (32, 64)}
#: Frames per ERD forward pass chunk in ``update`` (bounds memory).
CHUNK_FRAMES = 1 << 17


def pair_key(extractor_len: int, clip_len: int) -> str:
    """Flat key of an (extractor, clip length) pair: ``"erd16/clip8"``."""
    return f"erd{int(extractor_len)}/clip{int(clip_len)}"


def _check_clip_lengths(clip_lengths: Iterable[int]) -> tuple[int, ...]:
    cl = tuple(sorted({int(c) for c in clip_lengths}))
    if not cl or cl[0] < 2:
        raise ValueError(f"clip lengths must be >= 2 (and not empty), got {list(clip_lengths)}")
    return cl


def _check_motions(motions, num_joints: int | None) -> torch.Tensor:
    x = torch.as_tensor(motions)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"motions must be (B, T, J, 3), got shape {tuple(x.shape)}")
    if num_joints is not None and x.shape[2] != num_joints:
        raise ValueError(f"motions have {x.shape[2]} joints, the ERD bundle's joint set has {num_joints}")
    return x


def _clip_plan(T: int, clip_lengths: Sequence[int]) -> tuple[dict[int, int], dict[int, list[tuple[int, tuple[int, ...]]]]]:
    """Which LSTM runs give every clip of a T-frame motion.

    The feature of the clip ``[s, s + c)`` is the hidden state after c steps of a run started
    at s (zero state; the first frame's velocity zeroed), so one run from s of the longest
    clip length that starts at s serves all the shorter ones starting there too. Returns the
    offset ``T - (T // c) c`` of every usable clip length and ``{run length: [(start, clip
    lengths read), ...]}``. For T = 64 and 2, 4, ..., 64 this runs 224 frames per motion instead
    of 384.
    """
    need: dict[int, list[int]] = {}
    offsets: dict[int, int] = {}
    for c in clip_lengths:
        if c > T:
            continue
        n = T // c
        offsets[c] = T - n * c
        for k in range(n):
            need.setdefault(offsets[c] + k * c, []).append(c)
    groups: dict[int, list[tuple[int, tuple[int, ...]]]] = {}
    for s, cs in sorted(need.items()):
        groups.setdefault(max(cs), []).append((s, tuple(sorted(cs))))
    return offsets, groups


@torch.no_grad()
def _pair_features(bundle: ERDBundle, x: torch.Tensor, clip_lengths: Sequence[int],
                   extractors: Sequence[int]) -> dict[tuple[int, int], torch.Tensor]:
    """``{(e, c): (B * (T // c), D)}`` features of motions x (B, T, J, 3) (float32, on the
    extractors' device), clips motion-major in time order, as ``bundle.features(x, e, c)``."""
    B, T = x.shape[:2]
    offsets, groups = _clip_plan(T, clip_lengths)
    raw = motion_frame_features(x, bundle.root)  # (B, T, F); velocity of frame 0 is 0
    out: dict[tuple[int, int], torch.Tensor] = {}
    for e in extractors:
        model, norm = bundle.models[e], bundle.norms[e]
        z = norm(raw)
        v0 = norm(torch.zeros_like(raw[0, 0]))[-3:]  # a clip's first frame has zero velocity
        per: dict[int, list[torch.Tensor | None]] = {c: [None] * (T // c) for c in offsets}
        for run, items in groups.items():
            read = sorted({c for _, cs in items for c in cs})
            seg = torch.stack([z[:, s:s + run] for s, _ in items], dim=1)  # (B, G, run, F)
            seg[:, :, 0, -3:] = v0
            seg = seg.reshape(B * len(items), run, seg.shape[-1])
            step = max(1, CHUNK_FRAMES // run)
            pos = torch.tensor([c - 1 for c in read], device=seg.device)
            hs = torch.cat([model.hidden_states(seg[i:i + step]).index_select(1, pos)
                            for i in range(0, seg.shape[0], step)], dim=0)
            hs = hs.reshape(B, len(items), len(read), -1)
            for g, (s, cs) in enumerate(items):
                for c in cs:
                    per[c][(s - offsets[c]) // c] = hs[:, g, read.index(c)]
        for c, feats in per.items():
            out[(e, c)] = torch.stack(feats, dim=1).reshape(B * len(feats), -1)  # type: ignore[arg-type]
    return out


#: ``amp`` values of the feature extraction: None (float32) or "bf16" (LSTM and linear layers under
#: bf16 autocast, features returned in float32; half the time on CPUs with AVX512-BF16 or AMX, and
#: Motion FID within 0.1 % of float32 on the default benchmark, tests/test_eval_speed.py), or
#: "auto": bf16 where oneDNN runs it natively, else float32 (on an AVX2-only CPU bf16 falls back to
#: a scalar dot product: 11x slower than float32 for the ERD features, measured on a 2-core EPYC).
AMP_MODES = (None, "bf16", "auto")


def _check_amp(amp: str | None) -> str | None:
    """The mode the features run in: None (float32) or "bf16" ("auto" resolved for this CPU)."""
    amp = None if amp in (None, "none", "fp32", "float32", False) else str(amp)
    if amp not in AMP_MODES:
        raise ValueError(f"amp must be one of none, bf16, auto; got {amp!r}")
    if amp == "auto":
        return "bf16" if bf16_is_fast() else None
    return amp


def _features_amp(bundle: ERDBundle, x: torch.Tensor, clip_lengths: Sequence[int], extractors: Sequence[int],
                  amp: str | None) -> dict[tuple[int, int], torch.Tensor]:
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=amp == "bf16"):
        feats = _pair_features(bundle, x, clip_lengths, extractors)
    return {k: v.float() for k, v in feats.items()}


@torch.no_grad()
def extract_clip_features(bundle: ERDBundle, motions, clip_lengths: Sequence[int] = CLIP_LENGTHS,
                          extractor_lengths: Sequence[int] | None = None, num_threads: int | None = 1,
                          amp: str | None = None) -> dict[tuple[int, int], torch.Tensor]:
    """ERD features of motions (B, T, J, 3) for every (extractor, clip length) pair.

    Returns ``{(e, c): (B * (T // c), D_e) float32}`` (the same values as
    ``bundle.features(motions, e, c)``, computed with shared LSTM runs); clip lengths > T are
    left out. ``num_threads``: torch CPU threads meanwhile (``sgm.metrics.erd.torch_threads``);
    ``amp``: None or "bf16" (``AMP_MODES``).
    """
    x = _check_motions(motions, bundle.num_joints)
    ext = tuple(bundle.lengths if extractor_lengths is None else (int(e) for e in extractor_lengths))
    dev = next(bundle.models[ext[0]].parameters()).device
    with torch_threads(num_threads if dev.type == "cpu" else None):
        return _features_amp(bundle, x.to(dev, torch.float32), _check_clip_lengths(clip_lengths), ext,
                             _check_amp(amp))


def _nan() -> torch.Tensor:
    return torch.tensor(float("nan"), dtype=torch.float64)


def _mean(vals: list[torch.Tensor]) -> torch.Tensor:
    return torch.stack(vals).mean() if vals else _nan()


def _summarise(fids: Mapping[tuple[int, int], torch.Tensor], counts: Mapping[tuple[int, int], tuple[int, int]],
               dims: Mapping[int, int], extractors: Sequence[int], clip_lengths: Sequence[int],
               notes: list[str]) -> dict[str, Any]:
    """The result dict of ``MotionFID.compute`` from per-pair values and (n_real, n_fake)."""
    res: dict[str, Any] = {"fid": {}, "n_real": {}, "n_fake": {}, "rank_deficient": {}}
    for e in extractors:
        for c in clip_lengths:
            k = pair_key(e, c)
            nr, nf = counts.get((e, c), (0, 0))
            res["n_real"][k], res["n_fake"][k] = int(nr), int(nf)
            res["rank_deficient"][k] = bool(min(nr, nf) <= dims[e])
            if (e, c) in fids:
                res["fid"][k] = fids[(e, c)]
    res["per_clip_len"] = {f"clip{c}": _mean([fids[(e, c)] for e in extractors if (e, c) in fids])
                           for c in clip_lengths}
    for g, lens in GROUPS.items():
        res[g] = _mean([v for (e, c), v in fids.items() if c in lens])
    res["ave"] = _mean(list(fids.values()))
    used = [k for k in res["fid"]]
    res["any_rank_deficient"] = any(res["rank_deficient"][k] for k in used)
    res["feature_dim"] = {f"erd{e}": int(dims[e]) for e in extractors}
    res["notes"] = list(notes)
    if res["any_rank_deficient"]:
        bad = [k for k in used if res["rank_deficient"][k]]
        warnings.warn(f"Motion FID: {len(bad)} of {len(used)} (extractor, clip) pairs have no more clips than "
                      f"feature dimensions (rank-deficient covariances), e.g. {bad[0]}: "
                      f"n_real={res['n_real'][bad[0]]}, n_fake={res['n_fake'][bad[0]]}", RuntimeWarning,
                      stacklevel=3)
    return res


def motion_fid_from_features(real: Mapping[tuple[int, int], torch.Tensor],
                             fake: Mapping[tuple[int, int], torch.Tensor], eps: float = 1e-6) -> dict[str, Any]:
    """Motion FID computed directly from feature sets ``{(e, c): (N, D)}`` of both sides
    (two-pass means/covariances, ``gaussian_from_features``); same result dict as ``compute``."""
    pairs = sorted(set(real) | set(fake))
    extractors = sorted({e for e, _ in pairs})
    clip_lengths = sorted({c for _, c in pairs})
    dims: dict[int, int] = {}
    fids, counts, notes = {}, {}, []
    for p in pairs:
        r, f = real.get(p), fake.get(p)
        d = int((r if r is not None else f).shape[1])
        dims[p[0]] = d
        nr = 0 if r is None else int(r.shape[0])
        nf = 0 if f is None else int(f.shape[0])
        counts[p] = (nr, nf)
        if min(nr, nf) < 2:
            notes.append(f"{pair_key(*p)}: no value ({nr} real, {nf} generated clips; need >= 2 each)")
            continue
        mu1, s1 = gaussian_from_features(r)
        mu2, s2 = gaussian_from_features(f)
        fids[p] = frechet_distance(mu1, s1, mu2, s2, eps=eps)
    return _summarise(fids, counts, dims, extractors, clip_lengths, notes)


def motion_fid(bundle: ERDBundle, real_motions, fake_motions, clip_lengths: Sequence[int] = CLIP_LENGTHS,
               extractor_lengths: Sequence[int] | None = None) -> dict[str, Any]:
    """One-shot Motion FID of two motion sets (B, T, J, 3) (features held in memory)."""
    return motion_fid_from_features(extract_clip_features(bundle, real_motions, clip_lengths, extractor_lengths),
                                    extract_clip_features(bundle, fake_motions, clip_lengths, extractor_lengths))


def flatten_motion_fid(result: Mapping[str, Any], prefix: str = "motion_fid") -> dict[str, float]:
    """Scalars of a result dict for ``log_dict``: ``{prefix}/short``, ``{prefix}/erd16/clip8``, ..."""
    out = {f"{prefix}/{g}": float(result[g]) for g in ("short", "mid", "long", "ave")}
    out.update({f"{prefix}/{k}": float(v) for k, v in result["per_clip_len"].items()})
    out.update({f"{prefix}/{k}": float(v) for k, v in result["fid"].items()})
    return out


def select_motions(feats: dict, motions) -> dict:
    """The features (``MotionFID.features`` output) of a subset of its motions: ``motions`` is an
    index (list / 1-D tensor) into the B motions, e.g. ``range(0, B * K, K)`` for the first of
    K samples per window."""
    B, T = int(feats["num_motions"]), int(feats["num_frames"])
    idx = torch.as_tensor(list(motions) if not isinstance(motions, torch.Tensor) else motions, dtype=torch.long)
    out: dict = {"num_motions": int(idx.numel()), "num_frames": T}
    for k, f in feats.items():
        if isinstance(k, tuple):
            n = T // k[1]
            out[k] = f.reshape(B, n, f.shape[-1])[idx.to(f.device)].reshape(-1, f.shape[-1])
    return out


class MotionFID(Metric):
    """Motion FID over (extractor, clip length) pairs, with float64 running-sum states.

    ``MotionFID(bundle, clip_lengths=(2, 4, 8, 16, 32, 64), extractor_lengths=None,
    num_threads=1, amp=None)``: the bundle's modules are copied, frozen and kept in eval mode; they
    are not submodules (not in ``state_dict``, not touched by ``.train()``) and follow the metric's
    device lazily. On the CPU, ``update`` and ``compute`` run with ``num_threads`` torch threads
    (restored afterwards; None = as set): on the 2-core machines one thread was 4-5x faster while
    another process used a core (two threads of one ``eigh`` or LSTM wait on each other at every
    step when a neighbour holds a core). ``amp="bf16"`` runs the extractors under bf16 autocast
    (``AMP_MODES``). ``workers`` > 1 splits each batch over that many Python threads with one torch
    thread each (same features; for a lone metric on an otherwise idle machine).

    ``update(motions, real)``: motions (B, T, J, 3), ``real=True`` for real motions, False for
    generated ones (see the module docstring for the clip cutting). ``compute()`` returns a dict:
    ``fid`` {"erd16/clip8": float64 0-d tensor, ...} for the pairs with >= 2 clips on both sides;
    ``per_clip_len`` {"clip8": mean over extractors}; ``short`` / ``mid`` / ``long`` / ``ave``;
    ``n_real`` / ``n_fake`` / ``rank_deficient`` {key: ...} for every pair; ``any_rank_deficient``;
    ``feature_dim`` {"erd16": D}; ``notes`` (skipped clip lengths and pairs without a value).
    ``flatten_motion_fid(result)`` gives the scalars for logging.
    """

    full_state_update = False
    higher_is_better = False
    is_differentiable = False

    def __init__(self, bundle: ERDBundle, clip_lengths: Sequence[int] = CLIP_LENGTHS,
                 extractor_lengths: Sequence[int] | None = None, num_threads: int | None = 1,
                 amp: str | None = None, workers: int = 1, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.amp = _check_amp(amp)
        if int(workers) < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = int(workers)
        if not isinstance(bundle, ERDBundle):
            raise TypeError(f"MotionFID needs an ERDBundle, got {type(bundle).__name__}")
        ext = bundle.lengths if extractor_lengths is None else tuple(sorted({int(e) for e in extractor_lengths}))
        missing = [e for e in ext if e not in bundle.models]
        if missing:
            raise ValueError(f"the ERD bundle has no extractors for lengths {missing} (has {list(bundle.lengths)})")
        # a plain (non-Module) attribute: the extractors stay out of state_dict / .train()
        self._bundle = ERDBundle({e: bundle.models[e] for e in ext}, {e: bundle.norms[e] for e in ext},
                                 dict(bundle.meta)).copy()
        self.extractor_lengths: tuple[int, ...] = ext
        self.clip_lengths: tuple[int, ...] = _check_clip_lengths(clip_lengths)
        self.joint_set = bundle.joint_set
        self.num_threads = num_threads
        self._dims = {e: self._bundle.feature_dim(e) for e in ext}
        for c in self.clip_lengths:  # motions too short for clip length c (a count, for the notes)
            self.add_state(f"skipped_c{c}", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        for e in ext:
            D = self._dims[e]
            for c in self.clip_lengths:
                for side in ("real", "fake"):
                    self.add_state(self._state(side, "sum", e, c), torch.zeros(D, dtype=torch.float64),
                                   dist_reduce_fx="sum")
                    self.add_state(self._state(side, "sumsq", e, c), torch.zeros(D, D, dtype=torch.float64),
                                   dist_reduce_fx="sum")
                    self.add_state(self._state(side, "n", e, c), torch.tensor(0, dtype=torch.long),
                                   dist_reduce_fx="sum")

    @staticmethod
    def _state(side: str, what: str, e: int, c: int) -> str:
        return f"{side}_{what}_e{e}_c{c}"

    @property
    def bundle(self) -> ERDBundle:
        return self._bundle

    def _models_to(self, device: torch.device) -> None:
        m = self._bundle.models[self.extractor_lengths[0]]
        if next(m.parameters()).device != device:
            self._bundle.to(device)

    @torch.no_grad()
    def update(self, motions, real: bool) -> None:  # type: ignore[override]
        self.update_features(self.features(motions), real)

    @torch.no_grad()
    def features(self, motions) -> dict:
        """``{(e, c): (B * (T // c), D)}`` clip features of motions (B, T, J, 3) (clips
        motion-major in time order), as ``update`` computes them; feed them to
        ``update_features`` (of this metric or of a clone) to share one ERD pass."""
        x = _check_motions(motions, self._bundle.num_joints)
        dev = self.device
        self._models_to(dev)
        x = x.detach().to(dev, torch.float32)
        with torch_threads(self.num_threads if dev.type == "cpu" else None):
            if self.workers > 1 and dev.type == "cpu" and x.shape[0] >= 2 * self.workers:
                # independent one-thread streams over parts of the batch (the LSTM kernels release the
                # GIL): the cores are used without the barrier stalls of one multi-threaded LSTM
                from concurrent.futures import ThreadPoolExecutor

                parts = torch.tensor_split(x, self.workers)
                with ThreadPoolExecutor(max_workers=self.workers) as pool:
                    done = list(pool.map(lambda part: _features_amp(self._bundle, part, self.clip_lengths,
                                                                    self.extractor_lengths, self.amp), parts))
                feats = {k: torch.cat([d[k] for d in done]) for k in done[0]}  # motion-major, in order
            else:
                feats = _features_amp(self._bundle, x, self.clip_lengths, self.extractor_lengths, self.amp)
        feats["num_motions"] = x.shape[0]  # type: ignore[assignment]
        feats["num_frames"] = x.shape[1]  # type: ignore[assignment]
        return feats

    @torch.no_grad()
    def update_features(self, feats: dict, real: bool) -> None:
        """Add the output of ``features`` (optionally ``select_motions``-ed) to one side."""
        side = "real" if real else "fake"
        B, T = int(feats["num_motions"]), int(feats["num_frames"])
        for c in self.clip_lengths:
            if c > T:
                setattr(self, f"skipped_c{c}", getattr(self, f"skipped_c{c}") + B)
        for (e, c), f in ((k, v) for k, v in feats.items() if isinstance(k, tuple)):
            f = f.double()
            s = self._state(side, "sum", e, c)
            setattr(self, s, getattr(self, s) + f.sum(dim=0))
            s = self._state(side, "sumsq", e, c)
            setattr(self, s, getattr(self, s) + f.T @ f)
            s = self._state(side, "n", e, c)
            setattr(self, s, getattr(self, s) + f.shape[0])

    def compute(self) -> dict[str, Any]:
        with torch_threads(self.num_threads if self.device.type == "cpu" else None):
            return self._compute()

    def _compute(self) -> dict[str, Any]:
        notes = [f"clip{c}: skipped for {int(getattr(self, f'skipped_c{c}'))} motion(s) shorter than {c} frames"
                 for c in self.clip_lengths if int(getattr(self, f"skipped_c{c}"))]
        fids, counts = {}, {}
        for e in self.extractor_lengths:
            for c in self.clip_lengths:
                nr = int(getattr(self, self._state("real", "n", e, c)))
                nf = int(getattr(self, self._state("fake", "n", e, c)))
                counts[(e, c)] = (nr, nf)
                if min(nr, nf) < 2:
                    notes.append(f"{pair_key(e, c)}: no value ({nr} real, {nf} generated clips; need >= 2 each)")
                    continue
                mu1, s1 = gaussian_from_sums(getattr(self, self._state("real", "sum", e, c)),
                                             getattr(self, self._state("real", "sumsq", e, c)), nr)
                mu2, s2 = gaussian_from_sums(getattr(self, self._state("fake", "sum", e, c)),
                                             getattr(self, self._state("fake", "sumsq", e, c)), nf)
                fids[(e, c)] = frechet_distance(mu1, s1, mu2, s2)
        return _summarise(fids, counts, self._dims, self.extractor_lengths, self.clip_lengths, notes)


def reference_cache_path(bundle_path: str | Path, root: str | Path, spec, windows: int, seed: int,
                         amp: str | None = None) -> Path:
    """Where ``reference_fid`` keeps the statistics of a reference: beside the bundle, named by
    the data's index hash, the bundle file (size, mtime), the window spec, the count, the seed and
    the feature precision, so that a changed bundle, dataset or setting never reads stale sums."""
    from sgm.metrics.erd import index_hash

    bp = Path(bundle_path)
    st = bp.stat()
    key = f"{index_hash(root)}_{st.st_size}_{int(st.st_mtime)}_{spec.length}_{spec.step}"
    return bp.parent / f"fid_ref_{key}_n{int(windows)}_s{int(seed)}_{_check_amp(amp) or 'fp32'}.pt"


def reference_fid(bundle: ERDBundle, bundle_path: str | Path, root: str | Path, spec, windows: int, seed: int = 0,
                  *, amp: str | None = None, num_threads: int | None = 1, cache: bool = True,
                  progress: bool = False) -> tuple[MotionFID, dict[str, Any]]:
    """A ``MotionFID`` whose real side holds ``windows`` seeded training windows of ``root``.

    The real-side sums depend only on the bundle, the data, the windows and the precision, so
    they are cached (``reference_cache_path``; weights-only reads, atomic writes) and every later
    evaluation or validation on the same data skips the ERD pass over the reference. Returns the
    metric and an info dict: ``windows`` (the count used), ``cached`` (read from the cache),
    ``path``, ``seconds``.
    """
    from sgm.metrics.erd import load_window_motions

    t0 = time.perf_counter()
    fid = MotionFID(bundle, num_threads=num_threads, amp=amp)
    path = reference_cache_path(bundle_path, root, spec, windows, seed, amp) if cache else None
    if path is not None:  # a read-only bundle folder keeps its cache in the cache home (sgm.atomic)
        from sgm.atomic import cache_candidates

        path = next((c / path.name for c in cache_candidates(path.parent) if (c / path.name).is_file()), path)
    if path is not None and path.is_file():
        try:
            states = safe_load(path)  # weights only (sgm.safe_load): a cache from elsewhere runs no code
            if isinstance(states, dict) and set(states) == set(fid._defaults):
                for k, v in states.items():
                    setattr(fid, k, v.to(fid.device))
                fid._update_count += 1  # states set directly: compute() has data
                c = fid.clip_lengths[-1]
                n = int(getattr(fid, MotionFID._state("real", "n", fid.extractor_lengths[0], c)))
                return fid, {"windows": n // max(1, (spec.length - 1) // c), "cached": True, "path": str(path),
                             "seconds": time.perf_counter() - t0}
        except Exception as e:  # an unreadable or corrupted cache is rebuilt, never trusted
            log.warning("Motion FID reference cache %s is unreadable (%s): rebuilding it", path,
                        str(e).splitlines()[0][:500] if str(e) else type(e).__name__)
        fid = MotionFID(bundle, num_threads=num_threads, amp=amp)
    ref, _ = load_window_motions(root, "train", spec, max_windows=int(windows), seed=int(seed))
    x = torch.from_numpy(ref)
    step = 512
    it = range(0, x.shape[0], step)
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(it, desc="Motion FID reference", leave=False)
    for s in it:
        fid.update(x[s:s + step], real=True)
    if path is not None:
        from sgm.atomic import save_torch, writable_folder

        folder = writable_folder(Path(bundle_path).parent, "Motion FID reference caches")
        path = save_torch({k: getattr(fid, k).cpu() for k in fid._defaults}, folder / path.name)
    return fid, {"windows": int(x.shape[0]), "cached": False, "path": None if path is None else str(path),
                 "seconds": time.perf_counter() - t0}
