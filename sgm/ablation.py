"""The name of an ablation row follows its flags, so that a flag toggled by hand renames the run.

``ablation=md ablation.context=true`` trains M+D+C: its ``ablation.name`` (and with it the run
name, ``run_dir``, the wandb name and tag, the checkpoint's hyper-parameters and the sweep report's
row) is ``mdc``, not ``md``. Every ``configs/ablation/*.yaml`` sets ``name: ${ablation_name:}``, an
OmegaConf resolver (registered when ``sgm`` is imported) that reads the sibling flags when the
name is resolved, i.e. after every override. A name given by hand that contradicts the flags is
refused (``check_name``); a run's free label is ``name=...``.

The rule: SGM rows (``arch: sgm``) start from ``m`` (separate trajectory + pose generators) or,
with one joint generator, ``csgn`` (one critic over the whole sequence, ``motion_critic``) or
``csgn_split`` (the trajectory + pose critic pair); then the letters of depth supervision (d),
the projection critic (p) and the context critic (c) in that order: ``m md mdp mdc mdpc`` as in
the paper's Table 1, ``csgn+d`` for a joint generator with depth. A baseline row is its ``arch``
(``hp_gan two_stage deterministic``) with ``+<letters>`` for what was added. A sequence critic
added to a row without one, or removed from a baseline that has one, reads ``+seq`` / ``-seq``.
"""

from __future__ import annotations

from typing import Any, Mapping

FLAGS = ("separate", "depth", "projection", "context", "motion_critic")
#: the baselines' own sequence critic (their YAML rows), against which ``+seq`` / ``-seq`` is read
BASELINE_SEQ = {"hp_gan": True, "two_stage": True, "deterministic": False}


def row_name(ablation: Mapping[str, Any]) -> str:
    """The row name of an ablation's flags (see the module docstring)."""
    arch = str(ablation.get("arch", "sgm") or "sgm")
    sep, depth, proj, ctx, seq = (bool(ablation.get(k, False)) for k in FLAGS)
    letters = "".join(ch for ch, on in (("d", depth), ("p", proj), ("c", ctx)) if on)
    if arch == "sgm":
        if sep:
            return "m" + letters + ("+seq" if seq else "")
        return ("csgn" if seq else "csgn_split") + (f"+{letters}" if letters else "")
    name = arch + ("+m" if sep else "") + (f"+{letters}" if letters else "")
    canonical = BASELINE_SEQ.get(arch, False)
    return name + ("" if seq == canonical else ("+seq" if seq else "-seq"))


def resolve_name(*, _parent_) -> str:
    """The ``${ablation_name:}`` resolver: the row name of the node that holds it."""
    return row_name({k: _parent_.get(k) for k in ("arch", *FLAGS)})


def register_resolver() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("ablation_name"):
        OmegaConf.register_new_resolver("ablation_name", resolve_name)


def check_name(ablation: Mapping[str, Any]) -> None:
    """A hand-set ``ablation.name`` must be the flags' row name (ConfigError otherwise)."""
    from sgm.errors import ConfigError

    want = row_name(ablation)
    got = ablation.get("name")
    if got != want:
        flags = ", ".join(f"{k}={str(bool(ablation.get(k))).lower()}" for k in FLAGS)
        raise ConfigError(f"ablation.name={got} contradicts the row's flags ({flags}: that row is {want}); the name "
                          f"follows the flags: leave ablation.name out (label a run with name=...)")
