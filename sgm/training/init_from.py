"""``init_from=<ckpt>``: start a training run from another run's weights (pre-train -> fine-tune).

The paper pre-trains on GTA-IM and fine-tunes on PROX (Sec. 4.1, Tables 3 and 4). Only the
weights are taken: the optimisers, the step counters and the noise generator start fresh, so
the fine-tuning run is a new run that happens to begin at the pre-trained weights.

* The file is read weights-only (``sgm.safe_load``): nothing in it can run code. A glob
  pattern naming exactly one file is accepted (the sweep's way to find a pre-training trial).
* Same joint set: every tensor is copied; a shape that differs (a different model config) is a
  one-line error naming the tensor.
* Another joint set whose joints are all in the checkpoint's (GTA19 -> PROX16: the paper trains
  PROX on the 16 joints both share): every per-joint axis is re-indexed onto the shared joints.
  A module whose tensors pack per-joint blocks beside other channels declares where they are
  (``joint_layout()``: tensor -> {axis: [blocks]}, a block being ``"J"``, ``"3J"`` or a number
  of channels kept as they are; the baselines' recurrent inputs and frame outputs); any other
  tensor is read by its shape: axes of size J, 3J joint-major, and scene+3J conditioning inputs
  (the per-edge weights of the graph convolutions J x J). The target's own graph structure
  (adjacency, part assignment, parents) is kept. A target joint the checkpoint lacks is a
  one-line error.
* Critics the checkpoint does not have (e.g. fine-tuning ``mdpc`` from an ``md`` run) start
  from their random initialisation and are listed; a missing generator or encoder tensor is an
  error. The EMA copy (if any) restarts from the loaded weights.
"""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

import torch

from sgm.safe_load import load as safe_load
from sgm.skeleton import get_joint_set

log = logging.getLogger(__name__)

#: Buffers that describe the target's own skeleton graph: never taken from the checkpoint.
_STRUCTURAL = ("adj", "assign", "parents", "fixed_weight")


class InitFromError(ValueError):
    """The checkpoint cannot initialise this model; the message is one line naming the cause."""


def resolve(path: str | Path) -> Path:
    """``path`` itself, or the one file a glob pattern (``*``, ``?``, ``[``) matches.

    A sweep points each fine-tuning trial at the pre-training trial of the same point, whose
    folder carries a trial number: ``runs/sweeps/prox_pretrain/trials/t*-mdpc-seed0/...``.
    """
    p = Path(str(path))
    if p.exists() or not any(c in str(p) for c in "*?["):
        return p
    import glob

    hits = sorted(glob.glob(str(p)))
    if len(hits) != 1:
        raise InitFromError(f"init_from={p} matches {len(hits)} files" + (f" ({', '.join(hits[:4])})" if hits else "")
                            + "; it must match exactly one checkpoint")
    return Path(hits[0])


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InitFromError(f"init_from={path} does not exist")
    try:
        ck = safe_load(path)  # weights only (sgm.safe_load): runs no code from the file
    except (pickle.UnpicklingError, RuntimeError, ValueError, EOFError, OSError, AttributeError) as e:
        raise InitFromError(f"init_from={path} is not a loadable SGM checkpoint "
                            f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(ck, dict) or not isinstance(ck.get("state_dict"), dict) or "sgm_state" not in ck:
        raise InitFromError(f"init_from={path} is not an SGM checkpoint (no 'state_dict' / 'sgm_state')")
    return ck


def joint_index(source: str, target: str) -> list[int]:
    """For each joint of ``target``, its index in ``source`` (by joint name)."""
    s, t = get_joint_set(source), get_joint_set(target)
    missing = [n for n in t.names if n not in s.names]
    if missing:
        raise InitFromError(f"init_from: the checkpoint's joint set {source} lacks joints {missing} of "
                            f"{target}; it cannot initialise this model")
    return [s.names.index(n) for n in t.names]


#: A per-axis layout: blocks in order, each "J" (one row per joint), "3J" (three per joint,
#: joint-major) or an int (that many channels that do not depend on the joints).
Layout = dict[int, list]


def joint_layouts(module: torch.nn.Module) -> dict[str, Layout]:
    """Every declared ``joint_layout()`` of ``module``'s submodules, keyed by full tensor name."""
    out: dict[str, Layout] = {}
    for prefix, sub in module.named_modules():
        fn = getattr(sub, "joint_layout", None)
        if callable(fn):
            out.update({(f"{prefix}.{k}" if prefix else k): v for k, v in fn().items()})
    return out


def _block_index(blocks: list, idx: list[int], J: int) -> tuple[torch.Tensor, int]:
    """(the source positions the target's axis takes, the source axis length) for ``blocks``."""
    j = torch.as_tensor(idx)
    sel, at = [], 0
    for b in blocks:
        if b == "J":
            sel.append(at + j)
            at += J
        elif b == "3J":
            sel.append(at + (3 * j[:, None] + torch.arange(3)[None]).reshape(-1))
            at += 3 * J
        elif isinstance(b, int) and not isinstance(b, bool) and b >= 0:
            sel.append(at + torch.arange(b))
            at += b
        else:
            raise ValueError(f"a joint_layout block is 'J', '3J' or a channel count, got {b!r}")
    return torch.cat(sel), at


def _remap_declared(name: str, src: torch.Tensor, tgt: torch.Tensor, layout: Layout, idx: list[int], Js: int,
                    path: Path) -> torch.Tensor:
    out = src
    for d, blocks in layout.items():
        sel, n_src = _block_index(blocks, idx, Js)
        if src.ndim <= d or src.shape[d] != n_src or tgt.shape[d] != len(sel):
            raise InitFromError(f"init_from={path}: tensor '{name}' has shape {tuple(src.shape)} in the checkpoint, "
                                f"{tuple(tgt.shape)} here, not its declared layout {blocks} on axis {d} "
                                f"(the model configs differ)")
        out = out.index_select(d, sel)
    if tuple(out.shape) != tuple(tgt.shape):
        raise InitFromError(f"init_from={path}: tensor '{name}' has shape {tuple(src.shape)} in the checkpoint, "
                            f"{tuple(tgt.shape)} here (the model configs differ beyond the joint set)")
    return out


def _remap(name: str, src: torch.Tensor, tgt: torch.Tensor, idx: list[int], Js: int, path: Path) -> torch.Tensor:
    """Re-index the per-joint axes of ``src`` onto the target's joints; error if shapes still differ."""
    Jt = len(idx)
    out = src
    if src.ndim != tgt.ndim:
        raise InitFromError(f"init_from={path}: tensor '{name}' has shape {tuple(src.shape)} in the checkpoint, "
                            f"{tuple(tgt.shape)} here (the model configs differ)")
    j = torch.as_tensor(idx)
    j3 = (3 * j[:, None] + torch.arange(3)[None]).reshape(-1)
    for d, (a, b) in enumerate(zip(src.shape, tgt.shape)):
        if a == b:
            continue
        if (a, b) == (Js, Jt):
            sel = j
        elif (a, b) == (3 * Js, 3 * Jt):
            sel = j3
        elif a - 3 * Js == b - 3 * Jt > 0:  # scene features, then the flattened initial pose
            F = a - 3 * Js
            sel = torch.cat([torch.arange(F), F + j3])
        else:
            raise InitFromError(f"init_from={path}: tensor '{name}' has shape {tuple(src.shape)} in the checkpoint, "
                                f"{tuple(tgt.shape)} here (the model configs differ beyond the joint set)")
        out = out.index_select(d, sel)
    return out


def init_from_checkpoint(module: torch.nn.Module, path: str | Path) -> dict[str, Any]:
    """Load the weights of checkpoint ``path`` into ``module`` (an ``SGMModule``); see the module doc.

    Returns a report: ``source_joint_set``, ``target_joint_set``, ``loaded``, ``remapped``,
    ``fresh`` (tensors left at their initialisation), ``ignored`` (checkpoint tensors unused).
    """
    path = resolve(path)
    ck = _read(path)
    src_sd: dict[str, torch.Tensor] = ck["state_dict"]
    state = ck["sgm_state"]
    source = str(state.get("joint_set") or ck.get("hyper_parameters", {}).get("joint_set"))
    target = module.js.name
    idx = joint_index(source, target)
    Js = get_joint_set(source).num_joints
    same = source == target
    tgt_sd = module.state_dict()
    layouts = {} if same else joint_layouts(module)
    new: dict[str, torch.Tensor] = {}
    loaded, remapped, fresh = [], [], []
    for name, t in tgt_sd.items():
        if name.startswith("ema."):
            continue  # restarts from the loaded live weights below
        leaf = name.rsplit(".", 1)[-1]
        if not same and leaf in _STRUCTURAL:
            continue
        if name not in src_sd:
            if name.startswith(("critics.", "judge.")):
                fresh.append(name)
                continue
            raise InitFromError(f"init_from={path}: the checkpoint has no '{name}' (it was trained with "
                                f"another ablation or model config: flags {state.get('flags')})")
        s = src_sd[name]
        if tuple(s.shape) == tuple(t.shape):
            new[name] = s.to(t.dtype)
            loaded.append(name)
        elif same:
            raise InitFromError(f"init_from={path}: tensor '{name}' has shape {tuple(s.shape)} in the checkpoint, "
                                f"{tuple(t.shape)} here (the model configs differ)")
        else:
            out = (_remap_declared(name, s, t, layouts[name], idx, Js, path) if name in layouts
                   else _remap(name, s, t, idx, Js, path))
            new[name] = out.to(t.dtype)
            remapped.append(name)
    module.load_state_dict(new, strict=False)
    if getattr(module, "ema", None) is not None:
        for n in module.generator_names:
            module.ema[n].load_state_dict(getattr(module, n).state_dict())
    ignored = sorted(k for k in src_sd if k not in tgt_sd and not k.startswith("ema."))
    report = {"init_from": str(path), "source_joint_set": source, "target_joint_set": target,
              "loaded": len(loaded), "remapped": len(remapped), "fresh": fresh, "ignored": ignored}
    log.info("init_from=%s: %s -> %s, %d tensors copied, %d re-indexed onto shared joints, %d fresh, %d ignored",
             path, source, target, len(loaded), len(remapped), len(fresh), len(ignored))
    return report


__all__ = ["InitFromError", "init_from_checkpoint", "joint_index", "joint_layouts"]
