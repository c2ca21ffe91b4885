"""``build_study(cfg)``: a self-contained, blinded study folder.

Layout of ``<out>/``:
- ``study.json``  what the rating page may see: title, instructions, the two questions, the
  scale, and the clips in a shuffled order as ``{"id", "scene"}`` random tokens;
- ``clips/<id>.gif``  one motion over its scene (``sgm.viz.motion_clip``: one colour, no text);
- ``scenes/<token>.png``  the condition image alone (one per condition, shared by its clips);
- ``key.json``  never served: clip id -> method and condition, the windows, the checkpoints and
  a salt for the per-rater order;
- ``ratings.sqlite``  created by ``sgm-study serve``.

Blinding: ids are ``secrets`` tokens drawn after sampling, so neither they nor the order carry
the method; every method is drawn in the same colour over the same conditions; every clip has
the same number of frames and, padded (``sgm.gif``), the same size in bytes.
"""

from __future__ import annotations

import datetime as dt
import json
import random
import secrets
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sgm.provenance import git_revision

if TYPE_CHECKING:
    from omegaconf import DictConfig

#: The two scores of the paper's Table 5, in its column order.
SCORES = ("scene", "motion")
PUBLIC = "study.json"
KEY = "key.json"
DB = "ratings.sqlite"


def _token(used: set[str]) -> str:
    while True:
        t = secrets.token_hex(8)
        if t not in used:
            used.add(t)
            return t


def build_study(cfg: DictConfig) -> dict[str, Any]:
    """Sample, render, shuffle and blind as ``cfg`` (configs/study.yaml) says; returns a summary."""
    from omegaconf import OmegaConf
    from tqdm.auto import tqdm

    from sgm.eval.clips import GT, render_clips, sample_conditions, scene_png  # torch: not for the server
    from sgm.gif import pad_to_one_size
    if cfg.out is None:
        raise ValueError("out is required: the study folder to write")
    ckpts = [str(c) for c in (cfg.ckpts or [])]
    names = [str(x) for x in (cfg.names or [])]
    if not ckpts:
        raise ValueError("ckpts is required: ckpts=[a.ckpt,b.ckpt] (and names=[A,B])")
    scores = dict(cfg.scores)
    if tuple(scores) != SCORES:
        raise ValueError(f"scores: give exactly the keys {', '.join(SCORES)} (the questions' texts), got {list(scores)}")
    labels = [str(x) for x in cfg.scale_labels]
    if len(labels) != 5:
        raise ValueError(f"scale_labels: give 5 labels (scores 1 to 5), got {len(labels)}")
    out = Path(str(cfg.out))
    if out.exists() and not cfg.overwrite:
        raise FileExistsError(f"out={out} already exists (add overwrite=true to replace it)")
    if len(names) != len(ckpts):
        raise ValueError(f"names={names} must name each of the {len(ckpts)} ckpts")
    for c in ckpts:  # before any progress bar, so that the error is the only line
        if not Path(c).is_file():
            raise FileNotFoundError(f"ckpt={c} does not exist")
    bar = tqdm(total=len(ckpts), desc="sample", disable=not cfg.progress)
    cond = sample_conditions(ckpts, names, cfg.data.root, split=str(cfg.data.split), n=int(cfg.n), seed=int(cfg.seed),
                             window_step=int(cfg.data.window_step),
                             crop_px=None if cfg.data.crop_px is None else int(cfg.data.crop_px),
                             render_size=int(cfg.render_size), include_gt=bool(cfg.gt),
                             progress=lambda _: bar.update())
    bar.close()
    methods = names + ([GT] if cfg.gt else [])
    used: set[str] = set()
    clip_of = {(m, w): _token(used) for m in methods for w in range(len(cond.windows))}
    scene_of = [_token(used) for _ in cond.windows]
    tmp = out.parent / f".{out.name}.partial-{secrets.token_hex(4)}"
    try:
        (tmp / "clips").mkdir(parents=True)
        bar = tqdm(total=len(clip_of), desc="clips", disable=not cfg.progress)
        files = render_clips(cond, tmp / "clips", lambda m, w: f"{clip_of[(m, w)]}.gif", scale=int(cfg.clip.scale),
                             frame_step=int(cfg.clip.frame_step), progress=bar.update)
        bar.close()
        clip_bytes = pad_to_one_size(sorted(files.values()))  # a clip's size says nothing of its method
        for w, tok in enumerate(scene_of):
            scene_png(cond.rgb[w], tmp / "scenes" / f"{tok}.png", scale=int(cfg.clip.scale))
        order = list(clip_of.items())
        random.SystemRandom().shuffle(order)
        public = {"title": str(cfg.title), "instructions": str(cfg.instructions),
                  "scores": [{"key": k, "question": str(q)} for k, q in scores.items()], "scale_labels": labels,
                  "clips": [{"id": tok, "scene": scene_of[w]} for (_, w), tok in order]}
        key = {"methods": methods, "clips": {tok: {"method": m, "condition": w} for (m, w), tok in order},
               "conditions": [dict(c, scene_token=scene_of[w]) for w, c in enumerate(cond.windows)],
               "ckpts": dict(zip(names, ckpts)), "data_root": str(cfg.data.root), "split": cond.split,
               "n": len(cond.windows), "seed": int(cfg.seed), "salt": secrets.token_hex(16),
               "config": OmegaConf.to_container(cfg, resolve=True), "revision": git_revision(),
               "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}
        (tmp / PUBLIC).write_text(json.dumps(public, indent=1))
        (tmp / KEY).write_text(json.dumps(key, indent=1))
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": str(out), "clips": len(clip_of), "conditions": len(cond.windows), "methods": methods,
            "clip_bytes": clip_bytes}


def load_public(study: Path) -> dict[str, Any]:
    return json.loads((study / PUBLIC).read_text())


def load_key(study: Path) -> dict[str, Any]:
    return json.loads((study / KEY).read_text())


def check_study(path: str | Path) -> Path:
    """The study folder, or a one-line error saying what is missing."""
    p = Path(str(path))
    if not p.is_dir():
        raise FileNotFoundError(f"study {p} does not exist (write one with sgm-study build ... out={p})")
    for name in (PUBLIC, KEY):
        if not (p / name).is_file():
            raise FileNotFoundError(f"{p / name} is missing: {p} is not a study folder written by sgm-study build")
    return p
