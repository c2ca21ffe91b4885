"""FLOPs and seconds of one SGM training step, part by part, against the machine's matmul peak.

    python benchmarks/train_flops.py --root data/synth_default [--reps 5] [--md docs/results/train_flops.md]
                                     [overrides ...]      # default: experiment=cpu_budget (the main job)

The step is the one of ``SGMModule.training_step`` (critic steps, then the generator step), cut
into parts that run in the same order on the same tensors: the encoder forward (its ResNet trunk
and the depth decoder apart), the critic step's no-grad sampling, per critic its forward on real
and fake, its gradient penalty (the forward of the interpolates and the inner
``autograd.grad(create_graph=True)``) and its backward (with the penalty's double backward), the
optimiser steps, the generator step's sampling with grad, the critics' scores and losses, its
backward (through critics, generators and encoder) and the EMA update.

FLOPs: the matmul / convolution / attention ops of ``torch.utils.flop_counter``'s registry
(``FlopCounterMode`` counts the same ops; it cannot run over the penalty because its module
tracker hooks the backward, so a plain dispatch mode does the counting), forward and backward.
Element-wise ops, norms and optimiser updates are not counted: their parts show 0 GFLOP and their
seconds are what they cost. The counts of the parts are checked against one real
``critic_objective`` + ``generator_objective`` + backward, counted whole (``check``).

Seconds: the median of ``--reps`` repetitions of the whole sequence after ``--warmup`` ones,
``time.perf_counter`` between parts. The penalty runs every ``loss.gp_every``-th critic step
(lazy regularisation): the step totals weight its parts by ``1 / gp_every`` and multiply the
critic parts by ``n_critic``, as training does. The peak: a 2048 x 2048 float32 matmul (and a
bfloat16 one, for the trunk under ``trunk_bf16``, where the CPU runs bf16 natively) on the same
threads, in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import lightning as L
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_throughput import autocast, batches, compose_cfg  # noqa: E402

from sgm.provenance import git_revision  # noqa: E402
from sgm.training.losses import critic_loss, gradient_penalty  # noqa: E402
from sgm.training.module import real_motion  # noqa: E402
from sgm.training.train import make_datamodule, make_module  # noqa: E402


class CountFlops(TorchDispatchMode):
    """FLOPs of the registry's ops run under it (forward and backward), by op name."""

    def __init__(self) -> None:
        super().__init__()
        self.by_op: dict[str, int] = defaultdict(int)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        fn = flop_registry.get(func._overloadpacket)
        if fn is not None:
            self.by_op[str(func._overloadpacket)] += int(fn(*args, **kwargs, out_val=out))
        return out

    @property
    def total(self) -> int:
        return sum(self.by_op.values())


def matmul_rate(m: int, k: int, n: int, dtype: torch.dtype = torch.float32, reps: int = 10,
                warmup: int = 2) -> float:
    """GFLOP/s of an (m x k) @ (k x n) matmul: the best of ``reps`` after ``warmup``."""
    a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
    for _ in range(warmup):
        a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * m * k * n / best / 1e9


def matmul_peak(dtype: torch.dtype, n: int = 2048, reps: int = 10) -> float:
    """GFLOP/s of an n x n matmul (the best of ``reps``)."""
    return matmul_rate(n, n, n, dtype, reps)


def _requires(params, flag: bool) -> None:
    for p in params:
        p.requires_grad_(flag)


class Recorder:
    """Named, possibly nested parts of a step, timed (``kind="time"``) or FLOP-counted
    (``"flops"``). Forward hooks on the encoder's depth decoder, the generators and the critics
    record their forwards as sub-parts ``<part> / <module>`` of the part that runs them
    (backward passes stay whole: module backward hooks do not work under ``autograd.grad``)."""

    SUB = " / "

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.values: dict[str, float] = defaultdict(float)
        self.stack: list[tuple[str, object]] = []

    def _enter(self, name: str) -> None:
        if self.kind == "time":
            self.stack.append((name, time.perf_counter()))
        else:
            c = CountFlops()
            c.__enter__()
            self.stack.append((name, c))

    def _exit(self) -> None:
        name, h = self.stack.pop()
        if self.kind == "time":
            self.values[name] += time.perf_counter() - h
        else:
            h.__exit__(None, None, None)
            self.values[name] += h.total / 1e9

    @contextlib.contextmanager
    def part(self, name: str):
        self._enter(name)
        try:
            yield
        finally:
            self._exit()

    def hook(self, modules: dict[str, torch.nn.Module]) -> list:
        """Sub-parts for the forwards of ``modules`` while a part is open."""
        handles = []
        for label, mod in modules.items():
            def pre(_m, _a, label=label):
                if self.stack:
                    self._enter(self.stack[-1][0].split(self.SUB)[0] + self.SUB + label)

            def post(_m, _a, _o):
                if self.stack and self.SUB in self.stack[-1][0]:
                    self._exit()

            handles += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
        return handles


def hooked_modules(module) -> dict[str, torch.nn.Module]:
    out = {}  # the trunk runs through trunk.features, not forward: it is the encoder's rest
    if module.encoder.depth_decoder is not None:
        out["depth decoder"] = module.encoder.depth_decoder
    for name in module.generator_names[1:]:
        out[name] = getattr(module, name)
    out.update({f"critic {n}": D for n, D in module.critics.items()})
    return out


def one_step(module, batch, opts, precision: str, rec: Recorder) -> None:
    """The training step of ``SGMModule.training_step`` (adversarial, n_critic critic steps each
    with the penalty) as the named parts of ``rec``."""
    opt_g, opt_d = opts
    part = rec.part
    lcfg = module.hparams.loss
    gen_params = [p for n, p in module.named_parameters() if not n.startswith(("critics.", "ema."))]
    with autocast(precision):
        real = real_motion(batch)
        with part("encoder forward"):
            enc = module.encoder(batch["rgb"])
            enc = enc._replace(feature=module.scene_feature(enc.feature, batch))
        cond = module._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())

        _requires(gen_params, False)
        for _ in range(int(module.hparams.optim["n_critic"])):
            with part("critic step: sample fakes (no grad)"), torch.no_grad():
                fake = module.generate(cond.feature, batch["init_pose"], ground=batch.get("ground"))
            ccond = cond._replace(frames=module._context_frames())
            opt_d.zero_grad(set_to_none=True)
            for name, D in module.critics.items():
                fn = D.penalty_fn(ccond)
                r_in, f_in = D.inputs(real), D.inputs(fake)
                with part(f"critic {name}: forward real + fake"):
                    lc = critic_loss(fn(*r_in).float(), fn(*f_in).float(), drift=float(lcfg["drift"]))
                with part(f"critic {name}: backward"):
                    lc.backward()
                with part(f"critic {name}: penalty forward + autograd.grad"):
                    gp = gradient_penalty(fn, tuple(x.float() for x in r_in), tuple(x.float() for x in f_in),
                                          weight=float(lcfg["gp_weight"]), target=float(lcfg["gp_target"]),
                                          scale_by_target=bool(lcfg["gp_scale_by_target"]), generator=module.noise)
                with part(f"critic {name}: penalty double backward"):
                    gp.backward()
            with part("critic optimiser step"):
                opt_d.step()
        _requires(gen_params, True)

        _requires(module.critics.parameters(), False)
        opt_g.zero_grad(set_to_none=True)
        with part("generator step: objective forward"):
            g_total = module.generator_objective(batch, enc, cond, {})
        with part("generator step: backward"):
            g_total.backward()
        with part("generator optimiser step"):
            opt_g.step()
        module.batches_seen += 1
        with part("EMA update"):
            module.update_ema()
        _requires(module.critics.parameters(), True)


def whole_step_flops(module, batch, precision: str) -> float:
    """GFLOP of one real step through the module's own objectives, the penalty in every critic
    step (the check of the parts)."""
    counter = CountFlops()
    gen_params = [p for n, p in module.named_parameters() if not n.startswith(("critics.", "ema."))]
    with autocast(precision), counter:
        real = real_motion(batch)
        enc = module.encoder(batch["rgb"])
        enc = enc._replace(feature=module.scene_feature(enc.feature, batch))
        cond = module._context(batch, enc.feature.detach(), None if enc.depth is None else enc.depth.detach())
        _requires(gen_params, False)  # as Lightning's toggle_optimizer does
        for _ in range(int(module.hparams.optim["n_critic"])):
            module._critic_steps = 0  # critic_objective adds the penalty when this is a multiple of gp_every
            module.critic_objective(batch, cond, real, {}).backward()
        _requires(gen_params, True)
        _requires(module.critics.parameters(), False)
        module.generator_objective(batch, enc, cond, {}).backward()
        _requires(module.critics.parameters(), True)
    module.zero_grad(set_to_none=True)
    return counter.total / 1e9


def measure(module, batch, opts, precision: str, reps: int, warmup: int) -> tuple[dict, dict]:
    """(GFLOP per part, median seconds per part)."""
    mods = hooked_modules(module)
    flops = Recorder("flops")
    handles = flops.hook(mods)
    one_step(module, batch, opts, precision, flops)
    for h in handles:
        h.remove()
    seconds: dict[str, list[float]] = defaultdict(list)
    for i in range(warmup + reps):
        rec = Recorder("time")
        handles = rec.hook(mods)
        one_step(module, batch, opts, precision, rec)
        for h in handles:
            h.remove()
        if i >= warmup:
            for k, v in rec.values.items():
                seconds[k].append(v)
    return dict(flops.values), {k: statistics.median(v) for k, v in seconds.items()}


def table(gflop: dict, sec: dict, peak: float, every: int) -> tuple[list[dict], dict]:
    """Rows per part and the step totals (penalty parts weighted by 1 / gp_every)."""
    rows = []
    for name in sec:
        g, s = gflop.get(name, 0.0), sec[name]
        rows.append({"part": name, "gflop": round(g, 3), "seconds": round(s, 4),
                     "gflop_per_s": round(g / s, 1) if s > 0 else None,
                     "share_of_peak": round(g / s / peak, 3) if s > 0 else None})
    # sub-parts (forwards of modules inside a part) are already in their part's numbers
    w = {r["part"]: 0.0 if Recorder.SUB in r["part"] else (1.0 / every if "penalty" in r["part"] else 1.0)
         for r in rows}
    step_s = sum(sec[k] * w[k] for k in sec)
    step_g = sum(gflop.get(k, 0.0) * w[k] for k in sec)
    for r in rows:
        weight = w[r["part"]] or (1.0 / every if "penalty" in r["part"] else 1.0)
        r["share_of_step_time"] = round(sec[r["part"]] * weight / step_s, 3)
    return rows, {"gflop": round(step_g, 2), "seconds": round(step_s, 3), "gflop_per_s": round(step_g / step_s, 1),
                  "share_of_peak": round(step_g / step_s / peak, 3)}


def markdown(res: dict) -> str:
    lines = [f"# FLOPs of one training step, part by part ({res['overrides']})", "",
             f"Command: `{res['command']}`  ",
             f"Revision {res['revision']}; {res['machine']}; {res['when']}; {res['note']}  ",
             f"Batch {res['batch_size']}, crop {res['crop_size']}, n_critic {res['n_critic']}, gp_every "
             f"{res['gp_every']}, precision {res['precision']}; medians of {res['reps']} steps.  ",
             f"Matmul peak (2048 x 2048): float32 {res['peak_fp32_gflop_per_s']} GFLOP/s, bfloat16 "
             + (f"{res['peak_bf16_gflop_per_s']} GFLOP/s" if res['peak_bf16_gflop_per_s'] is not None
                else "not measured (this CPU has no native bf16)")
             + ". Shares of peak are of the float32 peak.", "",
             "| part | GFLOP | seconds | GFLOP/s | share of fp32 peak | share of step time |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in res["parts"]:
        name = r["part"].replace(Recorder.SUB, " / of which: ")
        lines.append(f"| {name} | {r['gflop']} | {r['seconds']} | {r['gflop_per_s']} | {r['share_of_peak']} | "
                     f"{r['share_of_step_time']} |")
    s = res["step"]
    lines += [f"| **step** (penalty parts x 1/{res['gp_every']}) | {s['gflop']} | {s['seconds']} | {s['gflop_per_s']}"
              f" | {s['share_of_peak']} | 1 |", "",
              f"Check: the parts' FLOPs with the penalty in every critic step, {res['check']['parts_gflop']} GFLOP; "
              f"one real step through `critic_objective` + `generator_objective` counted whole, "
              f"{res['check']['whole_step_gflop']} GFLOP.", ""]
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--md", default=None, help="also write the table as Markdown here (and the JSON beside it)")
    ap.add_argument("--note", default="nothing else running", help="what else ran on the machine (for the record)")
    ap.add_argument("overrides", nargs="*", default=None, help="Hydra overrides (default: experiment=cpu_budget)")
    a = ap.parse_args(argv)
    overrides = a.overrides or ["experiment=cpu_budget"]
    cfg = compose_cfg(a.root, overrides)
    L.seed_everything(0)
    dm = make_datamodule(cfg)
    dm.setup("fit")
    batch = batches(dm, 1)[0]
    precision = str(cfg.trainer.precision)
    module = make_module(cfg, dm, None)
    module.train()
    if not module.adversarial:
        raise SystemExit("train_flops: the model has no critics (an adversarial ablation is needed)")
    opts = module.configure_optimizers()
    from sgm.precision import bf16_is_fast

    # on a CPU without native bf16 the bf16 matmul is a scalar fallback (minutes for this size),
    # and no part of the step runs in bf16 there (trunk_bf16: auto): not measured
    peak32, peak16 = matmul_peak(torch.float32), (matmul_peak(torch.bfloat16) if bf16_is_fast() else None)
    gflop, sec = measure(module, batch, opts, precision, a.reps, a.warmup)
    every = max(1, int(cfg.model.loss.gp_every))
    rows, step = table(gflop, sec, peak32, every)
    res = {
        "command": "python benchmarks/train_flops.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "overrides": " ".join(overrides), "revision": git_revision(),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads",
        "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "note": a.note,
        "batch_size": int(cfg.data.batch_size), "crop_size": int(cfg.data.crop_size),
        "n_critic": int(cfg.model.optim.n_critic), "gp_every": every, "precision": precision, "reps": a.reps,
        "peak_fp32_gflop_per_s": round(peak32, 1),
        "peak_bf16_gflop_per_s": None if peak16 is None else round(peak16, 1),
        "parts": rows, "step": step,
        "check": {"parts_gflop": round(sum(v for k, v in gflop.items() if Recorder.SUB not in k), 2),
                  "whole_step_gflop": round(whole_step_flops(module, batch, precision), 2)},
    }
    print(json.dumps(res, indent=1))
    if a.md:
        md = Path(a.md)
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(markdown(res))
        md.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    main()
