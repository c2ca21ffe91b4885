"""Does a trained critic score a real path above the same path turned into the furniture?
(sgm.eval.critic_check) Writes <out>.json and <out>.md with the command, revision and machine.

    python benchmarks/critic_sees_collisions.py --ckpt runs/main_job/checkpoints/final.ckpt \
        --data-root data/synth_default [--split train] [--windows 256] [--seed 0] \
        [--out docs/results/critic_check]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from sgm.atomic import write_json, write_text
from sgm.data.datamodule import WindowDataset
from sgm.eval import load_model, trained_window_spec
from sgm.eval.critic_check import critic_check
from sgm.provenance import run_record
from sgm.training.module import needs_bev


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ckpt", required=True)
    p.add_argument("--data-root", required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--windows", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="docs/results/critic_check")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    model = load_model(a.ckpt)
    spec = trained_window_spec(model)
    ds = WindowDataset(a.data_root, a.split, spec, bev=model.bev_spec if needs_bev(model.hparams.model) else None)
    res = critic_check(model, ds, a.windows, a.seed)
    res.update({**run_record(argv, t0), "ckpt": a.ckpt, "split": a.split})
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out.with_suffix(".json"), res, indent=1)
    lines = [f"# Can the critics see a collision? ({a.split}, {res['windows']} windows)", "",
             f"- command: `{res['command']}`", f"- revision {res['revision']}, machine {res['machine']}, "
             f"{res['seconds']} s", f"- the turned copy enters a box or a wall in {res['turned_colliding']} of "
             f"{res['windows']} pairs", "",
             "| critic | real scored higher | ... when the turned one collides | ... when it is free |",
             "|---|---|---|---|"]
    for name, c in res["critics"].items():
        lines.append(f"| {name} | {c['real_higher']:.2f} | {c['real_higher_colliding']:.2f} | "
                     f"{c['real_higher_free']:.2f} |")
    write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return res


if __name__ == "__main__":
    main()
