"""Drawings: the validation GIF has one frame per drawn time step, plays in real time, and shows motion."""

import numpy as np
from PIL import Image

from sgm.viz import motion_gif


def test_motion_gif_frames_and_timing(tmp_path):
    T, J = 64, 19
    t = np.linspace(0, 1, T)[:, None, None]
    real = np.zeros((T, J, 3)) + np.array([0.0, 0.0, 3.0])
    real[..., 0] += t[..., 0] - 0.5  # walks left to right
    real[:, :, 1] += np.linspace(-0.8, 0.8, J)[None, :]  # a vertical "skeleton"
    fake = np.stack([real + [0, 0, 0.2 * k] for k in range(3)])
    K = np.array([[40.0, 0, 32], [0, 40.0, 32], [0, 0, 1]])
    rgb = np.full((3, 64, 64), 0.5)
    path = motion_gif(rgb, K, real, fake, "GTA19", tmp_path / "m.gif", frame_step=4, motion_fps=30.0)
    im = Image.open(path)
    assert im.n_frames == T // 4 and abs(im.info["duration"] - 1000 * 4 / 30) <= 10  # GIFs store centiseconds
    im.seek(0)
    first = np.asarray(im.convert("RGB")).astype(int)
    im.seek(im.n_frames - 1)
    last = np.asarray(im.convert("RGB")).astype(int)
    assert first.shape == (64 * 3, 2 * 64 * 3 + 3, 3)
    assert np.abs(first - last).sum() > 0  # the skeleton moved
    assert (last[..., 1] > 200).any()  # the ground truth is drawn in green
