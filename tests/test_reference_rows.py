"""Scene-agnostic reference rows: deterministic, and each one is what its name says."""

import numpy as np
import pytest
import torch

from sgm.metrics.reference_rows import REFERENCE_ROWS, estimate_up, reference_motions
from sgm.metrics.scene_geometry import floor_plane_from_world2cam, heights_above_floor
from sgm.skeleton import GTA19
from helpers import W2C, standing, to_cam

FPS = 30.0
L = 65


def real_windows(n=6, seed=0):
    """n windows (n, L, J, 3), camera frame: a body walking a curved path at 0.6-1.4 m/s (the
    condition frame 0 included), with a bobbing, swaying pose."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = standing(L, xy=(rng.uniform(1, 4), rng.uniform(1, 4)), heading=rng.uniform(-np.pi, np.pi))
        t = np.arange(L) / FPS
        speed, turn = rng.uniform(0.6, 1.4), rng.uniform(-0.8, 0.8)
        h = rng.uniform(-np.pi, np.pi) + turn * t
        path = np.cumsum(np.stack([np.cos(h), np.sin(h), np.zeros(L)], 1) * speed / FPS, axis=0)
        w = w + path[:, None] + 0.02 * np.sin(7 * t)[:, None, None] * np.array([0.0, 0.0, 1.0])
        out.append(to_cam(w))
    return torch.stack(out)


def up_vectors(n):
    return floor_plane_from_world2cam(np.broadcast_to(W2C, (n, 4, 4)))[:, :3]


def test_deterministic_and_independent_of_batching():
    x = real_windows()
    ids = [3, 17, 4, 99, 5, 6]
    a = reference_motions(x, "GTA19", FPS, ids, seed=0, up=up_vectors(6))
    b = reference_motions(x, "GTA19", FPS, ids, seed=0, up=up_vectors(6))
    part = reference_motions(x[2:4], "GTA19", FPS, ids[2:4], seed=0, up=up_vectors(2))
    for r in REFERENCE_ROWS:
        assert a[r].shape == (6, L - 1, 19, 3)
        assert torch.equal(a[r], b[r]) and torch.equal(a[r][2:4], part[r])
    c = reference_motions(x, "GTA19", FPS, ids, seed=1, up=up_vectors(6))
    assert not torch.allclose(a["straight_walk"], c["straight_walk"])
    assert not torch.allclose(a["random_yaw"], c["random_yaw"])
    assert torch.equal(a["standing_still"], c["standing_still"])  # no randomness in it


def test_straight_walk_is_straight_horizontal_at_the_real_mean_speed():
    x = real_windows()
    up = up_vectors(6)
    ref = reference_motions(x, "GTA19", FPS, range(6), up=up)["straight_walk"]
    root = x[:, :, GTA19.root]
    step = root[:, 1:] - root[:, :-1]
    step = step - (step * up[:, None]).sum(-1, keepdim=True) * up[:, None]
    speed = step.norm(dim=-1).mean(1) * FPS  # the real mean horizontal speed
    assert (speed > 0.5).all()
    full = torch.cat([x[:, :1], ref], dim=1)  # frame 0 is the real condition frame
    d = full - x[:, :1]  # displacement of every joint from the condition pose
    # rigid translation: all joints move together
    assert (d - d[:, :, :1]).abs().max() < 1e-12
    v = d[:, 1:, 0] - d[:, :-1, 0]  # per-frame displacement (N, L-1, 3)
    np.testing.assert_allclose(v.norm(dim=-1).numpy() * FPS, speed[:, None].expand(-1, L - 1).numpy(), rtol=1e-9)
    assert (v - v[:, :1]).abs().max() < 1e-12  # one constant direction: a straight line
    assert (v * up[:, None]).sum(-1).abs().max() < 1e-12  # horizontal
    # heights above the floor stay those of the condition pose
    floor = floor_plane_from_world2cam(np.broadcast_to(W2C, (6, 4, 4)))
    h = heights_above_floor(full, floor)
    assert (h - h[:, :1]).abs().max() < 1e-9
    # directions are spread (random), not one fixed heading
    dirs = v[:, 0] / v[:, 0].norm(dim=-1, keepdim=True)
    assert (dirs @ dirs.T).min() < 0.5


def test_random_yaw_turns_about_the_vertical_through_the_start_root():
    x = real_windows()
    up = up_vectors(6)
    ref = reference_motions(x, "GTA19", FPS, range(6), up=up)["random_yaw"]
    r0 = x[:, 0, GTA19.root][:, None, None]
    rel, rel_ref = x[:, 1:] - r0, ref - r0

    def split(v):
        h = (v * up[:, None, None]).sum(-1)
        return h, (v - h[..., None] * up[:, None, None]).norm(dim=-1)

    h, rho = split(rel)
    h2, rho2 = split(rel_ref)
    assert (h - h2).abs().max() < 1e-9 and (rho - rho2).abs().max() < 1e-9  # heights and radii kept
    # one rotation per window: the pairwise joint distances of each frame are kept
    assert (torch.cdist(x[:, 1:].flatten(0, 1), x[:, 1:].flatten(0, 1))
            - torch.cdist(ref.flatten(0, 1), ref.flatten(0, 1))).abs().max() < 1e-9
    assert not torch.allclose(ref, x[:, 1:], atol=1e-3)  # but really turned


def test_standing_still_holds_the_initial_pose():
    x = real_windows()
    ref = reference_motions(x, "GTA19", FPS, range(6))["standing_still"]
    assert torch.equal(ref, x[:, :1].expand(-1, L - 1, -1, -1).double())


def test_up_estimated_without_a_floor():
    x = real_windows()
    est = estimate_up(x, "GTA19")
    cos = (est * up_vectors(6)).sum(-1)
    assert (cos > np.cos(np.deg2rad(5))).all()
    a = reference_motions(x, "GTA19", FPS, range(6), up=None)["straight_walk"]
    nan_up = torch.full((6, 3), float("nan"))
    b = reference_motions(x, "GTA19", FPS, range(6), up=nan_up)["straight_walk"]
    assert torch.equal(a, b)


def test_unknown_row_is_an_error():
    with pytest.raises(ValueError, match="unknown reference row"):
        reference_motions(real_windows(1), "GTA19", FPS, [0], rows=("moonwalk",))
