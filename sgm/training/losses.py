"""Losses: WGAN-GP critic / generator losses, the gradient penalty and the berHu depth loss.

Gradient penalty (paper Sec. 4.2: "the gradient penalty is 10 and the gradient regression
target is 0.1", following CSGN). We read "gradient regression target" as Progressive GAN's
``wgan_target`` gamma and implement, with lambda = ``weight`` and gamma = ``target``:

    scale_by_target=True:                    GP = lambda / gamma^2 * E_xhat[(||grad D(xhat)|| - gamma)^2]
    scale_by_target=False (config default):  GP = lambda           * E_xhat[(||grad D(xhat)|| - gamma)^2]

with xhat = eps * real + (1 - eps) * fake, eps ~ U[0, 1] one per sample (shared by all tensors
of a tuple input), and ||.|| the L2 norm over ALL input tensors of that sample jointly. The
scaled form is the plain WGAN-GP of D / gamma (a gamma-Lipschitz critic with the penalty strength
of lambda = 10 at gamma = 1); the literal form (``model.loss.gp_scale_by_target=false``, the
configs' default) penalises 100x more weakly at gamma = 0.1 and trained markedly better here
(README, "Evidence that it learns").
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import Tensor

Inputs = Tensor | Sequence[Tensor]


def _as_tuple(x: Inputs) -> tuple[Tensor, ...]:
    return (x,) if isinstance(x, Tensor) else tuple(x)


def interpolate(real: Inputs, fake: Inputs, generator: torch.Generator | None = None,
                eps: Tensor | None = None) -> tuple[Tensor, ...]:
    """Random interpolates eps * real + (1 - eps) * fake, requires_grad, one eps per sample."""
    r, f = _as_tuple(real), _as_tuple(fake)
    if len(r) != len(f):
        raise ValueError(f"real has {len(r)} tensors, fake {len(f)}")
    B = r[0].shape[0]
    for a, b in zip(r, f):
        if a.shape != b.shape or a.shape[0] != B:
            raise ValueError(f"real/fake shapes differ or batch sizes disagree: {tuple(a.shape)} vs {tuple(b.shape)}")
    if eps is None:
        gen_dev = generator.device if generator is not None else r[0].device
        eps = torch.rand(B, generator=generator, device=gen_dev, dtype=torch.float32).to(r[0].device)
    out = []
    for a, b in zip(r, f):
        e = eps.to(a.dtype).view((B,) + (1,) * (a.dim() - 1))
        out.append((e * a.detach() + (1.0 - e) * b.detach()).requires_grad_(True))
    return tuple(out)


def gradient_penalty(
    critic_fn: Callable[..., Tensor],
    real: Inputs,
    fake: Inputs,
    weight: float = 10.0,
    target: float = 0.1,
    scale_by_target: bool = True,
    generator: torch.Generator | None = None,
    eps: Tensor | None = None,
    return_norm: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """WGAN-GP penalty (formula in the module docstring).

    ``critic_fn(*xhat)`` must return per-sample scores (B,) (or any shape whose sum is taken);
    other critic inputs (scene feature, intrinsics, depth map) go in through a closure.
    ``real`` / ``fake``: a tensor or a tuple of tensors (e.g. (poses, traj) for the projection
    critic), interpolated with the same eps. ``eps`` (B,) overrides the random draw.
    With ``return_norm`` also returns the per-sample gradient norms (detached) for logging.
    """
    if target <= 0:
        raise ValueError(f"target must be > 0, got {target}")
    xhat = interpolate(real, fake, generator, eps)
    scores = critic_fn(*xhat)
    grads = torch.autograd.grad(scores.sum(), xhat, create_graph=True)
    sq = sum(g.flatten(1).pow(2).sum(1) for g in grads)
    norm = torch.sqrt(sq + 1e-12)
    coef = weight / target**2 if scale_by_target else weight
    gp = coef * (norm - target).pow(2).mean()
    return (gp, norm.detach()) if return_norm else gp


def critic_loss(real_scores: Tensor, fake_scores: Tensor, drift: float = 0.0) -> Tensor:
    """E[D(fake)] - E[D(real)] + drift * E[D(real)^2] (drift: ProGAN's epsilon, default off)."""
    loss = fake_scores.mean() - real_scores.mean()
    if drift:
        loss = loss + drift * real_scores.pow(2).mean()
    return loss


def generator_loss(fake_scores: Tensor) -> Tensor:
    """-E[D(fake)]."""
    return -fake_scores.mean()


def berhu_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None, c_ratio: float = 0.2) -> Tensor:
    """Reverse Huber (berHu) loss of Laina et al. 2016, averaged over valid pixels.

    err = |pred - target|; c = c_ratio * max(err) over the valid pixels of the whole batch
    (detached); B(err) = err for err <= c, (err^2 + c^2) / (2c) otherwise. Valid pixels: target
    > 0 (0 = no measurement) and finite, and ``mask`` (True = use) when given. Returns 0 (with a
    graph to ``pred``) when no pixel is valid or c = 0.
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must have the same shape")
    valid = (target > 0) & torch.isfinite(target)
    if mask is not None:
        valid = valid & mask.to(torch.bool)
    if not bool(valid.any()):
        return pred.sum() * 0.0
    err = (pred - torch.where(valid, target, pred.detach())).abs()[valid]
    c = c_ratio * err.detach().max()
    if float(c) <= 0.0:
        return err.mean()
    quad = (err.pow(2) + c.pow(2)) / (2.0 * c)
    return torch.where(err <= c, err, quad).mean()
