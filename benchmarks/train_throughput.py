"""Training throughput of SGM: Lightning vs the same step in a bare PyTorch loop; sampling speed.

    python benchmarks/train_throughput.py --root data/synth_default [--batches 12] [overrides ...]

Both loops run the module's own ``critic_objective`` / ``generator_objective`` (identical
maths), so the ratio measures Lightning's overhead. Timings skip warm-up batches; batches are
loaded before timing (the loader is measured by iterate_datamodule.py); the two loops alternate
``--rounds`` times and their medians are compared. Prints JSON:
windows/s for each loop, their ratio, sampling motions/s, and a per-component profile of one
training batch (encoder, generator, each critic with its gradient penalty).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import time

import lightning as L
import torch
from hydra import compose, initialize_config_dir

from sgm import CONFIG_DIR
from sgm.training.losses import gradient_penalty
from sgm.provenance import git_revision
from sgm.training.module import real_motion
from sgm.training.train import make_datamodule, make_module


def compose_cfg(root: str, overrides: list[str]):
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        return compose("train", overrides=[f"data.root={root}", "logger=none", *overrides])


def autocast(precision: str):
    if precision.startswith("bf16"):
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def batches(dm, n):
    it = iter(dm.train_dataloader())
    return [next(it) for _ in range(n)]


def bare_loop(module, data, precision: str, n_critic: int, warmup: int) -> float:
    gen_params = [p for n, p in module.named_parameters() if not n.startswith(("critics.", "ema."))]
    opt_g = torch.optim.Adam(gen_params, lr=2e-4, betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(module.critics.parameters(), lr=2e-4, betas=(0.5, 0.999))
    module.train()

    def requires(params, flag):
        for p in params:
            p.requires_grad_(flag)

    t0 = None
    for i, batch in enumerate(data):
        if i == warmup:
            t0 = time.perf_counter()
        with autocast(precision):
            real = real_motion(batch)
            enc = module.encoder(batch["rgb"])
            ctx = module._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())
            logs: dict = {}
            requires(gen_params, False)
            for _ in range(n_critic):
                loss = module.critic_objective(batch, ctx, real, logs)
                opt_d.zero_grad(set_to_none=True)
                loss.backward()
                opt_d.step()
            requires(gen_params, True)
            requires(module.critics.parameters(), False)
            loss = module.generator_objective(batch, enc, ctx, logs)
            opt_g.zero_grad(set_to_none=True)
            loss.backward()
            opt_g.step()
            module.batches_seen += 1
            module.update_ema()
            requires(module.critics.parameters(), True)
    return (len(data) - warmup) * data[0]["rgb"].shape[0] / (time.perf_counter() - t0)


class _Timer(L.Callback):
    def __init__(self, warmup: int):
        self.warmup, self.t0, self.t1, self.n = warmup, None, None, 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if batch_idx == self.warmup:
            self.t0 = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if batch_idx >= self.warmup:
            self.n += batch["rgb"].shape[0]
            self.t1 = time.perf_counter()


def lightning_loop(module, data, precision: str, n_critic: int, warmup: int) -> float:
    timer = _Timer(warmup)
    loader = torch.utils.data.DataLoader(data, batch_size=None, shuffle=False)
    trainer = L.Trainer(accelerator="cpu", devices=1, precision=precision, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, callbacks=[timer],
                        max_steps=len(data) * (n_critic + 1), limit_val_batches=0, enable_model_summary=False)
    trainer.fit(module, train_dataloaders=loader)
    return timer.n / (timer.t1 - timer.t0)


@torch.no_grad()
def sampling(module, data, precision: str, k: int = 4) -> float:
    module.eval()
    with autocast(precision):
        module.sample(data[0], k, seed=0)
        t0 = time.perf_counter()
        n = 0
        for b in data[1:]:
            n += module.sample(b, k, seed=0)["motion"].shape[0] * k
    module.train()
    return n / (time.perf_counter() - t0)


def profile(module, batch, precision: str, reps: int = 2) -> dict[str, float]:
    """Seconds per call of the pieces of one batch (forward + backward where training needs it)."""
    def timed(fn):
        fn()
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        return (time.perf_counter() - t0) / reps

    out = {}
    with autocast(precision):
        out["encoder_fwd_bwd"] = timed(lambda: module.encoder(batch["rgb"]).feature.float().sum().backward())
        enc = module.encoder(batch["rgb"])
        ctx = module._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())
        with torch.no_grad():
            out["generate_no_grad"] = timed(lambda: module.generate(ctx.feature, batch["init_pose"]))
            fake = module.generate(ctx.feature, batch["init_pose"])
        real = real_motion(batch)
        for name, D in module.critics.items():
            fn = D.penalty_fn(ctx)
            r, f = D.inputs(real), D.inputs(fake)
            out[f"critic_{name}_fwd_bwd"] = timed(lambda: (fn(*r).float().mean() - fn(*f).float().mean()).backward())
            out[f"critic_{name}_gp"] = timed(lambda: gradient_penalty(fn, r, f).backward())
        out["generator_step_fwd_bwd"] = timed(
            lambda: module.generator_objective(batch, module.encoder(batch["rgb"]), ctx, {}).backward())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True)
    ap.add_argument("--batches", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="alternate bare / Lightning this many times")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. ablation=md data.crop_size=96")
    a = ap.parse_args()
    cfg = compose_cfg(a.root, a.overrides)
    L.seed_everything(0)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    data = batches(dm, a.batches)
    precision = str(cfg.trainer.precision)
    n_critic = int(cfg.model.optim.n_critic)
    prof = profile(make_module(cfg, dm, None), data[0], precision)
    # alternate the two loops so that a noisy neighbour hits both alike; compare medians
    bares, lights = [], []
    for _ in range(a.rounds):
        bares.append(bare_loop(make_module(cfg, dm, None), data, precision, n_critic, a.warmup))
        lights.append(lightning_loop(make_module(cfg, dm, None), data, precision, n_critic, a.warmup))
    bare, light = statistics.median(bares), statistics.median(lights)
    samp = sampling(make_module(cfg, dm, None), data[: min(6, len(data))], precision)
    rev = git_revision()
    print(json.dumps({
        "revision": rev, "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "ablation": cfg.ablation.name, "batch_size": int(cfg.data.batch_size), "crop_size": int(cfg.data.crop_size),
        "precision": precision, "n_critic": n_critic, "batches_timed": a.batches - a.warmup,
        "bare_windows_per_s": round(bare, 2), "lightning_windows_per_s": round(light, 2),
        "rounds": {"bare": [round(x, 2) for x in bares], "lightning": [round(x, 2) for x in lights]},
        "lightning_overhead": round(bare / light - 1.0, 4), "sampling_motions_per_s": round(samp, 1),
        "profile_s": {k: round(v, 4) for k, v in prof.items()},
    }, indent=1))


if __name__ == "__main__":
    main()
