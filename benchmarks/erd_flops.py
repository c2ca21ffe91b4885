"""FLOPs of an ERD bundle's training against the same machine's matmul peak (issue 25, item 3).

    python benchmarks/erd_flops.py --bundle data/synth_views/erd/erd_bundle.pt [--steps 30]
                                   [--out docs/results/erd_flops.json]

The bundle's metadata says what its training did: per extractor the clip length L, the number of
clips, the batch size and the epochs (``sgm.metrics.erd.train_erd_bundle``). From it:

- FLOPs: one training step (forward of L - 1 teacher-forced frames, MSE, backward) counted by
  ``torch.utils.flop_counter``'s registry on a copy of the extractor whose LSTM is unrolled into
  ``nn.LSTMCell`` steps of the same shapes (the CPU's fused ``aten::lstm`` is not in the registry,
  so counting the real module would miss nine tenths of the work); times the steps of all epochs,
  plus the clean-loss probe's forward passes (once before training and once per epoch).
- Seconds: ``--steps`` real training steps of each extractor (the real ``nn.LSTM``, Adam with
  foreach, gradient clipping, float32) on one thread, the median step after two warm-ups.
- The peak: a 2048 x 2048 float32 matmul on one and on two threads, and the LSTM's own gate
  matmul shape (batch x (input + hidden)) @ ((input + hidden) x 4 hidden) on one thread.

It prints one JSON object: per extractor GFLOP, seconds per step, achieved GFLOP/s and its share
of the one-thread peak; for the bundle the GFLOP, the time predicted from the measured steps on
two one-thread workers (as ``erd.workers: 2`` trains), the time the bundle's own training took
(recorded in its metadata, on whatever machine trained it), and the lower bound at the two-thread
matmul peak: the time no float32 implementation of the same training can beat on this CPU.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
from train_flops import matmul_peak, matmul_rate  # noqa: E402

from sgm.metrics.erd import ERD, load_erd_bundle, torch_threads  # noqa: E402


class UnrolledLSTM(nn.Module):
    """``nn.LSTM(batch_first=True)`` with a zero initial state, as ``LSTMCell`` steps of its weights
    (the same function, tested; here for counting)."""

    def __init__(self, lstm: nn.LSTM):
        super().__init__()
        self.cells = nn.ModuleList(nn.LSTMCell(lstm.input_size if k == 0 else lstm.hidden_size, lstm.hidden_size)
                                   for k in range(lstm.num_layers))
        with torch.no_grad():
            for k, cell in enumerate(self.cells):
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
                    getattr(cell, name).copy_(getattr(lstm, f"{name}_l{k}"))

    def forward(self, x: torch.Tensor, _state=None) -> tuple[torch.Tensor, None]:
        h = [x.new_zeros(x.shape[0], c.hidden_size) for c in self.cells]
        c = [torch.zeros_like(v) for v in h]
        outs = []
        for t in range(x.shape[1]):
            inp = x[:, t]
            for k, cell in enumerate(self.cells):
                h[k], c[k] = cell(inp, (h[k], c[k]))
                inp = h[k]
            outs.append(inp)
        return torch.stack(outs, 1), None


def make_erd(widths: dict, in_dim: int) -> ERD:
    return ERD(in_dim, enc=widths["enc"], lstm=widths["lstm"], layers=widths["layers"], dec=widths["dec"])


def step_flops(widths: dict, in_dim: int, batch: int, clip_len: int, backward: bool = True) -> int:
    """FLOPs of one training step (or, ``backward=False``, one forward) on ``batch`` clips."""
    m = make_erd(widths, in_dim)
    m.lstm = UnrolledLSTM(m.lstm)
    x = torch.randn(batch, clip_len, in_dim)
    with FlopCounterMode(display=False) as fc:
        if backward:
            torch.nn.functional.mse_loss(m(x[:, :-1]), x[:, 1:]).backward()
        else:
            with torch.no_grad():
                m(x[:, :-1])
    return int(fc.get_total_flops())


def step_seconds(widths: dict, in_dim: int, batch: int, clip_len: int, steps: int) -> float:
    """Median seconds of a real training step (float32, one thread: the bundle's setting)."""
    m = make_erd(widths, in_dim)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3, foreach=True)
    x = torch.randn(batch, clip_len, in_dim)
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        loss = torch.nn.functional.mse_loss(m(x[:, :-1] + 0.1 * torch.randn_like(x[:, :-1])), x[:, 1:])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", required=True, help="an ERD bundle (its metadata says what its training did)")
    ap.add_argument("--steps", type=int, default=30, help="timed training steps per extractor")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if not Path(args.bundle).is_file():
        raise SystemExit(f"erd_flops.py: error: no ERD bundle at {args.bundle}")
    meta = load_erd_bundle(args.bundle).meta
    widths, train = meta["widths"], meta["training"]
    in_dim = 3 * int(meta["num_joints"]) + 3
    epochs = int(train["epochs"])
    with torch_threads(2):
        peak2 = matmul_peak(torch.float32)
    rows, total_flops, total_s = [], 0, 0.0
    with torch_threads(1):
        peak1 = matmul_peak(torch.float32)
        for L_key, h in sorted(train["history"].items(), key=lambda kv: int(kv[0])):
            L, n, bs = int(L_key), int(h["num_clips"]), int(h["batch_size"])
            steps = epochs * math.ceil(n / bs)
            full, last = divmod(n, bs)  # an epoch: full batches and one short one
            per_step = step_flops(widths, in_dim, bs, L)
            flops = epochs * (full * per_step + (step_flops(widths, in_dim, last, L) if last else 0))
            flops += (epochs + 1) * step_flops(widths, in_dim, min(256, n), L, backward=False)  # probe
            sec = step_seconds(widths, in_dim, bs, L, args.steps)
            gate = matmul_rate(bs, widths["lstm"] + widths["enc"], 4 * widths["lstm"], reps=200, warmup=5)
            rows.append({"clip_len": L, "clips": n, "batch": bs, "steps": steps, "gflop": round(flops / 1e9, 1),
                         "step_s": round(sec, 5), "gflop_per_s": round(per_step / sec / 1e9, 1),
                         "share_of_1thread_peak": round(per_step / sec / 1e9 / peak1, 3),
                         "gate_matmul_gflop_per_s": round(gate, 1), "recorded_train_s": round(float(h["time_s"]), 1)})
            total_flops += flops
            total_s += steps * sec
    res = {"bundle": str(args.bundle), "machine": platform.processor() or platform.machine(),
           "torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
           "peak_fp32_1thread_gflop_per_s": round(peak1, 1), "peak_fp32_2threads_gflop_per_s": round(peak2, 1),
           "extractors": rows, "bundle_gflop": round(total_flops / 1e9, 1),
           "predicted_s_two_workers": round(total_s / 2, 1),
           "recorded_bundle_s": round(float(train.get("time_s", float("nan"))), 1),
           "lower_bound_s_at_2thread_peak": round(total_flops / 1e9 / peak2, 1)}
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return res


if __name__ == "__main__":
    main()
