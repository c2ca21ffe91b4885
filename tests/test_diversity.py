import math

import numpy as np
import pytest
import torch

from sgm.metrics.diversity import ade_fde, apd, mean_speed_error, trajectory_std_over_time


def test_std_over_time_hand_values():
    # K = 2 samples, T = 2 steps: at t=0 identical, at t=1 they are (+-1, 0, 0) and (0, +-2, 0) apart
    trajs = np.array([
        [[0, 0, 0], [1, 2, 0]],
        [[0, 0, 0], [-1, -2, 0]],
    ], dtype=float)
    std = trajectory_std_over_time(trajs)
    assert std.shape == (2,) and std.dtype == torch.float64
    # at t=1 the mean is 0 and both samples are sqrt(5) away
    np.testing.assert_allclose(std.numpy(), [0.0, math.sqrt(5)])
    np.testing.assert_allclose(trajectory_std_over_time(trajs, unbiased=True).numpy(), [0.0, math.sqrt(10)])
    # equals sqrt of the summed per-coordinate population variances
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 7, 3))
    np.testing.assert_allclose(trajectory_std_over_time(torch.tensor(x)).numpy(), np.sqrt(x.var(axis=0).sum(-1)))


def test_deterministic_set_scores_zero():
    one = np.random.default_rng(1).normal(size=(10, 19, 3))
    same = np.stack([one] * 5)
    assert torch.all(trajectory_std_over_time(same[:, :, 0]) == 0)
    assert float(apd(same)) == 0.0
    assert float(apd(same[:1])) == 0.0


def test_apd_hand_value():
    s = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 8.0]])  # pair distances 5, 8, 5
    np.testing.assert_allclose(float(apd(s)), 6.0)
    x = torch.tensor(s).reshape(3, 1, 2, 1)  # flattening of trailing dims
    np.testing.assert_allclose(float(apd(x)), 6.0)


def test_ade_fde_root_and_joints():
    gt = np.zeros((3, 3))
    samples = np.stack([
        np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]]),  # errors 1, 1, 1 -> ade 1, fde 1
        np.array([[0.0, 0, 0], [0, 0, 0], [0, 3, 4]]),  # errors 0, 0, 5 -> ade 5/3, fde 5
        np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 0.5]]),  # errors 0, 0, .5 -> ade 1/6, fde .5
    ])
    ade, fde = ade_fde(samples, gt)
    np.testing.assert_allclose([float(ade), float(fde)], [1 / 6, 0.5])
    # joints: J = 2, second joint off by (0, 3, 4) in every frame of the only sample
    gtj = np.zeros((4, 2, 3))
    sj = gtj.copy()[None]
    sj[0, :, 1] = (0, 3, 4)
    ade, fde = ade_fde(torch.tensor(sj), gtj)
    np.testing.assert_allclose([float(ade), float(fde)], [2.5, 2.5])  # mean over joints
    ade, fde = ade_fde(sj, gtj, joint_reduction="flat")
    np.testing.assert_allclose([float(ade), float(fde)], [5.0, 5.0])
    with pytest.raises(ValueError):
        ade_fde(samples, np.zeros((4, 3)))


def test_mean_speed_error():
    fps = 10.0
    gt = np.stack([np.array([t * 0.1, 0, 0]) for t in range(5)])  # 1 m/s
    fast = np.stack([np.array([t * 0.2, 0, 0]) for t in range(5)])  # 2 m/s
    still = np.zeros((5, 3))  # 0 m/s
    err = mean_speed_error(np.stack([fast, still]), gt, fps)
    np.testing.assert_allclose(float(err), 1.0)  # |2-1| and |0-1|, averaged
    assert float(mean_speed_error(gt[None], gt, fps)) == 0.0
    # joints: per-joint speeds, averaged over joints
    gtj = np.stack([gt, gt], axis=1)
    sj = np.stack([fast, gt], axis=1)[None]
    np.testing.assert_allclose(float(mean_speed_error(sj, gtj, fps)), 0.5)
    with pytest.raises(ValueError):
        mean_speed_error(gt[None, :1], gt[:1], fps)


def test_fde_is_the_minimum_over_samples_on_its_own():
    """The best final error need not come from the sample with the best average error."""
    gt = np.zeros((3, 3))
    samples = np.stack([
        np.array([[0.0, 0, 0], [0, 0, 0], [2, 0, 0]]),  # errors 0, 0, 2 -> ade 2/3 (best), fde 2
        np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]]),  # errors 1, 1, 1 -> ade 1, fde 1 (best)
    ])
    ade, fde = ade_fde(samples, gt)
    np.testing.assert_allclose([float(ade), float(fde)], [2 / 3, 1.0])
