"""The evaluation protocol's two conventions, written once for sgm-eval, Fig. 7, the clips and the
quick validation: which test windows are evaluated, and which seed each batch's samples use.

Both are part of what makes two evaluations comparable: the same seed picks the same windows and
draws the same latents for them, whatever the checkpoint.
"""

from __future__ import annotations

import torch

#: A prime step between the sample seeds of consecutive batches (seed * STEP + first window).
SEED_STEP = 7919


def pick_windows(total: int, n: int, generator: torch.Generator) -> list[int]:
    """``min(n, total)`` distinct window indices of ``range(total)``, drawn with ``generator``,
    in increasing order (a random subset, read in dataset order)."""
    return torch.randperm(total, generator=generator)[:min(n, total)].sort().values.tolist()


def sample_seed(seed: int, offset: int) -> int:
    """The latent seed of one batch of samples: ``offset`` is the position of the batch's first
    window among the evaluated ones (sgm-eval, Fig. 7) or the batch number (quick validation)."""
    return int(seed) * SEED_STEP + int(offset)
