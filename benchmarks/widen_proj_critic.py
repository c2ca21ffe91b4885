"""A checkpoint whose projection critic takes the depth cue's two input channels
(``model.critic.proj_depth``), scoring exactly as before: zero weights for the new channels.

The scene probes fine-tune every row from one trained checkpoint (``init_from``), which needs
tensors of the same shapes; this writes the widened copy so that a row with the depth cue can
start from the same weights as the rows without it, its critic learning to use the cue.

    python benchmarks/widen_proj_critic.py runs/probes/A_paper/checkpoints/last.ckpt runs/probes2/A_widened.ckpt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from sgm.atomic import save_torch
from sgm.safe_load import load as safe_load

#: Where the cue's channels enter the first graph block: after (u_n, v_n, s) of each joint
CUE_AT, CUE_CHANNELS = 3, 2
FIRST_BLOCK = ("critics.proj.body.blocks.0.gcn.conv.weight", "critics.proj.body.blocks.0.residual.weight")


def widen(state: dict) -> dict:
    """``state`` (a Lightning checkpoint) with the projection critic's first block widened."""
    sd = state["state_dict"]
    for name in FIRST_BLOCK:
        w = sd[name]
        zeros = w.new_zeros(w.shape[0], CUE_CHANNELS, *w.shape[2:])
        sd[name] = torch.cat([w[:, :CUE_AT], zeros, w[:, CUE_AT:]], dim=1)
    for group in state.get("optimizer_states", []) or []:  # init_from reads weights only
        group.clear()
    hp = state.get("hyper_parameters", {}).get("model")
    if isinstance(hp, dict) and isinstance(hp.get("critic"), dict):
        hp["critic"]["proj_depth"] = True
    return state


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt")
    p.add_argument("out")
    a = p.parse_args(argv)
    save_torch(widen(safe_load(Path(a.ckpt))), a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
