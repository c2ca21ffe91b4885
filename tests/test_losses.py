"""WGAN-GP losses and berHu against hand computations."""

import pytest
import torch

from sgm.training.losses import berhu_loss, critic_loss, generator_loss, gradient_penalty, interpolate


def test_gradient_penalty_linear_critic_matches_formula():
    torch.manual_seed(0)
    w = torch.randn(5, 3)
    real, fake = torch.randn(4, 5, 3), torch.randn(4, 5, 3)
    critic = lambda x: (x * w).sum(dim=(1, 2))  # gradient = w everywhere, norm ||w||
    n = w.norm().item()
    gp = gradient_penalty(critic, real, fake, weight=10.0, target=0.1)
    assert gp.item() == pytest.approx(10.0 / 0.1**2 * (n - 0.1) ** 2, rel=1e-5)
    gp2 = gradient_penalty(critic, real, fake, weight=10.0, target=0.1, scale_by_target=False)
    assert gp2.item() == pytest.approx(10.0 * (n - 0.1) ** 2, rel=1e-5)


def test_gradient_penalty_tuple_inputs_joint_norm_and_shared_eps():
    torch.manual_seed(1)
    w1, w2 = torch.randn(6), torch.randn(2, 3)
    ra, rb, fa, fb = torch.randn(3, 6), torch.randn(3, 2, 3), torch.randn(3, 6), torch.randn(3, 2, 3)
    critic = lambda a, b: (a * w1).sum(1) + (b * w2).sum(dim=(1, 2))
    n = torch.sqrt(w1.pow(2).sum() + w2.pow(2).sum()).item()
    gp, norms = gradient_penalty(critic, (ra, rb), (fa, fb), weight=2.0, target=0.5, return_norm=True)
    assert gp.item() == pytest.approx(2.0 / 0.25 * (n - 0.5) ** 2, rel=1e-5)
    assert torch.allclose(norms, torch.full((3,), n), rtol=1e-5)
    eps = torch.tensor([0.0, 0.5, 1.0])
    xa, xb = interpolate((ra, rb), (fa, fb), eps=eps)
    assert torch.allclose(xa[0], fa[0]) and torch.allclose(xb[2], rb[2])
    assert torch.allclose(xb[1], 0.5 * (rb[1] + fb[1]))


def test_gradient_penalty_quadratic_critic_and_backprop_to_params():
    real, fake = torch.randn(4, 3), torch.randn(4, 3)
    eps = torch.rand(4)
    scale = torch.tensor(2.0, requires_grad=True)
    critic = lambda x: scale * 0.5 * x.pow(2).sum(1)  # gradient = scale * xhat
    gp = gradient_penalty(critic, real, fake, weight=1.0, target=1.0, eps=eps)
    xhat = eps[:, None] * real + (1 - eps[:, None]) * fake
    expect = ((2.0 * xhat.norm(dim=1) - 1.0) ** 2).mean()
    assert gp.item() == pytest.approx(expect.item(), rel=1e-5)
    gp.backward()  # create_graph=True: the penalty trains the critic's parameters
    assert scale.grad is not None and scale.grad.abs() > 0


def test_wgan_losses():
    r, f = torch.tensor([1.0, 3.0]), torch.tensor([0.0, -2.0])
    assert critic_loss(r, f).item() == pytest.approx(-1.0 - 2.0)
    assert critic_loss(r, f, drift=0.1).item() == pytest.approx(-3.0 + 0.1 * 5.0)
    assert generator_loss(f).item() == pytest.approx(1.0)


def test_berhu_piecewise_and_mask():
    target = torch.tensor([[1.0, 2.0, 3.0, 0.0, 4.0]])
    pred = torch.tensor([[1.5, 2.0, 8.0, 9.0, 4.2]], requires_grad=True)
    err = torch.tensor([0.5, 0.0, 5.0, 0.2])  # the 0-target pixel is excluded
    c = 0.2 * 5.0
    expect = torch.where(err <= c, err, (err**2 + c**2) / (2 * c)).mean()
    loss = berhu_loss(pred, target)
    assert loss.item() == pytest.approx(expect.item(), rel=1e-6)
    loss.backward()
    assert pred.grad[0, 3] == 0 and pred.grad[0, 2] != 0
    mask = torch.tensor([[True, True, False, True, True]])
    err_m = torch.tensor([0.5, 0.0, 0.2])
    c = 0.2 * 0.5
    expect = torch.where(err_m <= c, err_m, (err_m**2 + c**2) / (2 * c)).mean()
    assert berhu_loss(pred.detach(), target, mask).item() == pytest.approx(expect.item(), rel=1e-6)
    assert berhu_loss(pred.detach(), torch.zeros_like(target)).item() == 0.0
    with pytest.raises(ValueError):
        berhu_loss(pred, target[:, :3])
