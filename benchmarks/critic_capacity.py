"""Can a scene critic learn to see a collision when it is told directly? Critic-only training.

From a checkpoint, the scene critics (projection, context) are trained alone, the encoder and
the generators frozen and no generated motion drawn: each step scores real training windows
against the same windows turned about the start root by a yaw of 90-180 degrees
(``sgm.training.scene_terms.turned_negatives``), with the checkpoint's WGAN-GP loss (penalty on
real-turned interpolates). Every ``--every`` steps the critic check (``sgm.eval.critic_check``,
uniform yaws, so about half the pairs are turned by less than 90 degrees) is read on the
validation split (``--check-split``). A critic that does not pass it here, where the
supervision is given, cannot learn it from the GAN game either: its inputs do not show the
collision. ``--true-depth`` feeds
the stored depth maps instead of the encoder's estimate (is the estimate what hides the scene?).

    python benchmarks/critic_capacity.py --ckpt runs/probes/A_paper/checkpoints/last.ckpt \
        --data-root data/synth_default --steps 300 --every 100 [--true-depth] \
        --out docs/results/scene_probes/critic_capacity_A

``--save PATH`` writes the checkpoint again with the trained scene critics in it, for a GAN run
that starts from critics that can see a collision: ``sgm-train init_from=PATH ...`` (a
fine-tune: init_from takes the weights, not the optimisers or counters).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from sgm.atomic import save_torch, write_json, write_text
from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.eval import load_model, trained_window_spec
from sgm.eval.critic_check import critic_check
from sgm.provenance import run_record
from sgm.safe_load import load as safe_load
from sgm.training.losses import critic_loss, gradient_penalty
from sgm.training.module import SCENE_CRITICS, SGMModule, needs_bev, real_motion
from sgm.training.scene_terms import turned_negatives


def train_scene_critics(model: SGMModule, loader, names: list[str], steps: int, lr: float, true_depth: bool = False,
                        seed: int = 0, every: int = 0, on_check=None) -> list[dict[str, float]]:
    """``steps`` Adam steps on the critics ``names`` alone (real vs turned, the checkpoint's
    WGAN-GP loss); ``on_check(step)`` after every ``every`` steps. Returns, per step, each
    critic's mean score of the real rows minus their turned copies (before the step)."""
    o, lc = model.hparams.optim, model.hparams.loss
    opt = torch.optim.Adam([q for n in names for q in model.critics[n].parameters()], lr=lr, betas=tuple(o["betas"]))
    noise = torch.Generator().manual_seed(seed + 1)
    model.eval()  # throughout: the frozen encoder's batch norm stays as trained
    gaps: list[dict[str, float]] = []
    while len(gaps) < steps:
        for batch in loader:
            if len(gaps) >= steps:
                break
            real = real_motion(batch)
            with torch.no_grad():
                enc = model.encoder(batch["rgb"])
                cond = model._context(batch, model.scene_feature(enc.feature, batch),
                                      batch["depth"] if true_depth else enc.depth)
                cond = cond._replace(frames=model._context_frames())
                neg = turned_negatives(real, batch["floor"], model.js.name, 90.0, noise)
            total, gap = torch.zeros(()), {}
            for n in names:
                D = model.critics[n]
                fn = D.penalty_fn(cond)
                r_in, f_in = D.inputs(real), D.inputs(neg)
                s_r, s_f = fn(*r_in), fn(*f_in)
                total = total + critic_loss(s_r, s_f, drift=float(lc["drift"])) + gradient_penalty(
                    fn, r_in, f_in, weight=float(lc["gp_weight"]), target=float(lc["gp_target"]),
                    scale_by_target=bool(lc["gp_scale_by_target"]), generator=noise)
                gap[n] = float((s_r - s_f).detach().mean())
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
            gaps.append(gap)
            if every and len(gaps) % every == 0 and on_check is not None:
                on_check(len(gaps))
                model.eval()
    return gaps


def save_with_critics(model: SGMModule, ckpt: str | Path, names: list[str], path: str | Path) -> Path:
    """``ckpt`` written again to ``path`` (atomically) with the weights of ``model``'s critics
    ``names`` in place of its own; everything else (the other weights, hparams, optimiser
    states) as it was."""
    ck = safe_load(ckpt)
    sd = ck["state_dict"]
    for n in names:
        for k, v in model.critics[n].state_dict().items():
            key = f"critics.{n}.{k}"
            if key not in sd:
                raise KeyError(f"{ckpt}: no tensor {key} to replace")
            sd[key] = v.detach().clone()
    return save_torch(ck, path)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ckpt", required=True)
    p.add_argument("--data-root", required=True)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--every", type=int, default=100)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=None, help="default: the checkpoint's critic learning rate")
    p.add_argument("--windows", type=int, default=256, help="windows of the critic check")
    p.add_argument("--check-split", default="val", help="the split the critic check reads (never test for choices)")
    p.add_argument("--true-depth", action="store_true")
    p.add_argument("--context-window-m", type=float, default=None,
                   help="the context critic's window as a physical width at the person's depth (metres), "
                        "instead of the checkpoint's; the weights keep their shapes")
    p.add_argument("--reinit", action="store_true", help="start the scene critics from fresh weights")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="docs/results/critic_capacity")
    p.add_argument("--save", default=None, help="write the checkpoint with the trained scene critics here")
    a = p.parse_args(argv)
    torch.manual_seed(a.seed)
    t0 = time.time()
    model = load_model(a.ckpt)
    hp = model.hparams
    names = [n for n in SCENE_CRITICS if n in model.critics]
    if not names:
        sys.exit(f"{a.ckpt}: the model has no scene critic (projection or context)")
    if a.context_window_m is not None:
        if "context" not in model.critics or a.context_window_m <= 0:
            sys.exit(f"--context-window-m {a.context_window_m}: needs a context critic and a width > 0")
        model.critics["context"].window_m = float(a.context_window_m)
    if a.reinit:
        for n in names:
            for mod in model.critics[n].modules():
                if hasattr(mod, "reset_parameters"):
                    mod.reset_parameters()
    spec = trained_window_spec(model)
    bev = model.bev_spec if needs_bev(hp.model) else None
    train, val = (WindowDataset(a.data_root, s, spec, bev=bev) for s in ("train", a.check_split))
    o = hp.optim
    lr = float(a.lr or o["lr_critic"] or o["lr"])
    loader = torch.utils.data.DataLoader(train, batch_size=a.batch_size, shuffle=True, drop_last=True,
                                         collate_fn=collate_windows, generator=torch.Generator().manual_seed(a.seed))

    def check(step: int) -> dict:
        res = critic_check(model, val, a.windows, a.seed, true_depth=a.true_depth)
        row = {"step": step, **{n: res["critics"][n] for n in names}}
        print(json.dumps(row), flush=True)
        history.append(row)
        return row

    history: list[dict] = []
    check(0)
    gaps = train_scene_critics(model, loader, names, a.steps, lr, a.true_depth, a.seed, a.every, check)
    if a.save:
        save_with_critics(model, a.ckpt, names, a.save)
    last = gaps[-20:]
    res = {**run_record(argv, t0), "ckpt": a.ckpt,
           "lr": lr, "true_depth": a.true_depth,
           "context_window_m": getattr(model.critics["context"], "window_m", None) if "context" in model.critics else None,
           "reinit": a.reinit, "saved": a.save, "check_split": a.check_split, "history": history,
           "train_gap_last20": {n: sum(g[n] for g in last) / max(1, len(last)) for n in names}}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out.with_suffix(".json"), res, indent=1)
    lines = [f"# Scene critics trained alone on real vs turned ({'stored' if a.true_depth else 'estimated'} depth)",
             "", f"- command: `{res['command']}`", f"- revision {res['revision']}, machine {res['machine']}, "
             f"{res['seconds']} s, critic lr {lr:g}, context window "
             f"{str(res['context_window_m']) + ' m' if res['context_window_m'] else 'as trained'}, "
             f"{'fresh' if a.reinit else 'trained'} critics", "",
             f"Critic check on {a.check_split} (share of pairs where the real path scores higher; "
             "colliding pairs in brackets):", "",
             "| step | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for h in history:
        lines.append(f"| {h['step']} | " + " | ".join(f"{h[n]['real_higher']:.2f} ({h[n]['real_higher_colliding']:.2f})"
                                                    for n in names) + " |")
    write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return res


if __name__ == "__main__":
    main()
