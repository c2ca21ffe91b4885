"""Windows: counts, skip reasons, camera-frame motion, crop intrinsics, resampling, padding."""

from __future__ import annotations

import numpy as np
import pytest

from seq_fixture import (
    circle_motion,
    default_camera,
    line_motion,
    make_sequence,
)
from sgm.data.windows import (
    MIN_START_DEPTH,
    WindowSpec,
    build_window_index,
    crop_origin,
    extract_window,
    valid_window_starts,
    window_starts,
)
from sgm.geometry import backproject, crop_intrinsics, pixel_centres, project, transform_points
from sgm.skeleton import GTA19

ROOT = GTA19.root


def bilinear(img: np.ndarray, u: float, v: float) -> np.ndarray:
    """Sample (H, W, C) at continuous pixel coordinate (u, v) (pixel centres at +0.5)."""
    x, y = u - 0.5, v - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    ax, ay = x - x0, y - y0
    p = img.astype(np.float64)
    return ((1 - ax) * (1 - ay) * p[y0, x0] + ax * (1 - ay) * p[y0, x0 + 1]
            + (1 - ax) * ay * p[y0 + 1, x0] + ax * ay * p[y0 + 1, x0 + 1])


def wave_image(h: int, w: int, period: float = 60.0) -> np.ndarray:
    """Smooth but steep pattern (slope up to ~12.6 levels per pixel: a half-pixel misalignment
    shows as ~6 levels, while antialiasing attenuates the wave by < 1 level)."""
    uv = pixel_centres(h, w)
    r = 127.5 + 120 * np.sin(2 * np.pi * uv[..., 0] / period)
    g = 127.5 + 120 * np.sin(2 * np.pi * uv[..., 1] / period)
    b = 127.5 + 120 * np.sin(2 * np.pi * (uv[..., 0] + uv[..., 1]) / (1.5 * period))
    return np.round(np.stack([r, g, b], -1)).astype(np.uint8)


# ---- counts ----------------------------------------------------------------------------------
@pytest.mark.parametrize("T,length,step,expected", [
    (80, 17, 4, 16), (65, 65, 5, 1), (64, 65, 5, 0), (100, 65, 5, 8), (70, 65, 5, 2), (69, 65, 5, 1),
])
def test_window_starts_count(T, length, step, expected):
    starts = window_starts(T, WindowSpec(length, step))
    assert len(starts) == expected
    np.testing.assert_array_equal(starts, np.arange(expected) * step)


def test_build_index_known_counts():
    spec = WindowSpec(17, 4, crop_size=16)
    seqs = [make_sequence("a", line_motion(80)), make_sequence("b", line_motion(40)),
            make_sequence("c", line_motion(10))]
    index, skipped = build_window_index(seqs, spec)
    assert index.dtype == np.int64 and index.shape == (16 + 6, 2)
    np.testing.assert_array_equal(index[:16], np.stack([np.zeros(16), np.arange(16) * 4], 1))
    np.testing.assert_array_equal(index[16:], np.stack([np.ones(6), np.arange(6) * 4], 1))
    assert skipped == {"no_image": 0, "behind_camera": 0, "out_of_image": 0, "short_sequence": 1}


def test_no_image_skips_exact():
    # images at frames 0, 3, 6, ...; starts 0, 2, ..., 32: only multiples of 6 have an image.
    seq = make_sequence("sparse", line_motion(41), image_frames=np.arange(0, 41, 3))
    starts, counts = valid_window_starts(seq, WindowSpec(9, 2))
    np.testing.assert_array_equal(starts, [0, 6, 12, 18, 24, 30])
    assert counts["no_image"] == 11 and counts["behind_camera"] == 0 and counts["out_of_image"] == 0


def _expected_reasons(seq, spec):
    """Direct per-start loop (independent of the vectorised implementation)."""
    K, (h, w) = seq.intrinsics, seq.image_size
    valid, behind, outside = [], 0, 0
    for s in range(0, seq.num_frames - spec.length + 1, spec.step):
        p = seq.world2cam_at(s) @ np.append(seq.joints_world[s, ROOT].astype(np.float64), 1.0)
        if p[2] <= MIN_START_DEPTH:
            behind += 1
            continue
        u = K[0, 0] * p[0] / p[2] + K[0, 2]
        v = K[1, 1] * p[1] / p[2] + K[1, 2]
        if not (0 <= u < w and 0 <= v < h):
            outside += 1
            continue
        valid.append(s)
    return valid, behind, outside


def test_skip_behind_camera_and_out_of_image():
    spec = WindowSpec(9, 3)
    cam = default_camera(position=(0.0, 0.0, 1.5))
    through = make_sequence("through", line_motion(90, (3.0, 0.0), (-3.0, 0.0)), world2cam=cam)
    sideways = make_sequence("sideways", line_motion(90, (3.0, -10.0), (3.0, 10.0)), world2cam=cam)
    for seq in (through, sideways):
        starts, counts = valid_window_starts(seq, spec)
        valid, behind, outside = _expected_reasons(seq, spec)
        np.testing.assert_array_equal(starts, valid)
        assert counts["behind_camera"] == behind and counts["out_of_image"] == outside
    assert valid_window_starts(through, spec)[1]["behind_camera"] > 5
    assert valid_window_starts(sideways, spec)[1]["out_of_image"] > 10
    index, skipped = build_window_index([through, sideways], spec)
    exp = [_expected_reasons(s, spec) for s in (through, sideways)]
    assert skipped["behind_camera"] == exp[0][1] + exp[1][1]
    assert skipped["out_of_image"] == exp[0][2] + exp[1][2]
    expected_index = [(i, s) for i, e in enumerate(exp) for s in e[0]]
    np.testing.assert_array_equal(index, np.array(expected_index).reshape(-1, 2))


def test_extract_rejects_start_behind_camera():
    seq = make_sequence("behind", line_motion(20, (-3.0, 0.0), (-2.0, 0.0)))
    with pytest.raises(ValueError, match="behind the camera"):
        extract_window(seq, 0, WindowSpec(9, 3, crop_size=8))


def test_spec_validation():
    for kw in ({"length": 1}, {"step": 0}, {"crop_px": 0}, {"crop_size": 0}):
        with pytest.raises(ValueError):
            WindowSpec(**kw)
    assert WindowSpec().length == 65 and WindowSpec().step == 5 and WindowSpec().num_generated == 64


# ---- motion ----------------------------------------------------------------------------------
def test_traj_and_poses_static_camera():
    seq = make_sequence("circle", circle_motion(60))
    spec = WindowSpec(17, 5, crop_size=16)
    jc = seq.joints_cam().astype(np.float64)
    for s in (0, 10, 40):
        w = extract_window(seq, s, spec, seq_idx=3)
        assert w["traj"].shape == (17, 3) and w["poses"].shape == (17, 19, 3) and w["init_pose"].shape == (19, 3)
        assert np.all(w["traj"][0] == 0)
        assert np.all(w["poses"][:, ROOT] == 0)
        np.testing.assert_allclose(w["start_root"], jc[s, ROOT], atol=1e-5)
        np.testing.assert_allclose(w["traj"], jc[s:s + 17, ROOT] - jc[s, ROOT], atol=1e-5)
        np.testing.assert_allclose(w["poses"], jc[s:s + 17] - jc[s:s + 17, ROOT:ROOT + 1], atol=1e-5)
        np.testing.assert_array_equal(w["init_pose"], w["poses"][0])
        recon = w["poses"] + w["traj"][:, None] + w["start_root"]
        np.testing.assert_allclose(recon, jc[s:s + 17], atol=1e-5)
        assert int(w["seq_idx"]) == 3 and int(w["start"]) == s
        for k in ("rgb", "depth", "intrinsics", "start_root", "traj", "poses", "init_pose"):
            assert w[k].dtype == np.float32, k


def test_motion_uses_camera_of_start_frame():
    T = 40
    moving = np.stack([default_camera(position=(0.0, 0.05 * t, 1.5), yaw_deg=1.0 * t) for t in range(T)])
    seq = make_sequence("moving", line_motion(T), world2cam=moving, image_frames=np.arange(T))
    s, L = 8, 17
    w = extract_window(seq, s, WindowSpec(L, 4, crop_size=16))
    pts = transform_points(moving[s], seq.joints_world[s:s + L].astype(np.float64))
    np.testing.assert_allclose(w["start_root"], pts[0, ROOT], atol=1e-5)
    np.testing.assert_allclose(w["traj"], pts[:, ROOT] - pts[0, ROOT], atol=1e-5)
    np.testing.assert_allclose(w["poses"], pts - pts[:, ROOT:ROOT + 1], atol=1e-5)
    # Per-frame cameras would give a different trajectory: the test discriminates.
    per_frame = seq.joints_cam()[s:s + L, ROOT].astype(np.float64)
    assert np.abs((per_frame - per_frame[0]) - w["traj"]).max() > 0.05


# ---- crops -----------------------------------------------------------------------------------
def _person_in_view(h, w, T=20):
    """A sequence whose root stays well inside an (h, w) image."""
    return make_sequence("view", line_motion(T, (3.0, -0.3), (3.5, 0.3)), h=h, w=w, with_mask=False)


@pytest.mark.parametrize("crop_px,size", [(None, 32), (50, 32), (45, 32), (30, 64), (37, 20), (60, 60)])
def test_crop_intrinsics_exact(crop_px, size):
    seq = _person_in_view(60, 80)
    spec = WindowSpec(9, 3, crop_px=crop_px, crop_size=size)
    c = spec.source_crop(60)
    for s in (0, 6, 11):
        w = extract_window(seq, s, spec)
        uv = project(seq.intrinsics, w["start_root"].astype(np.float64))
        u0, v0 = crop_origin(uv, c)
        np.testing.assert_array_equal(w["crop_origin"], [u0, v0])
        assert abs(u0 + c / 2 - uv[0]) <= 0.5 and abs(v0 + c / 2 - uv[1]) <= 0.5
        Kc = np.array(seq.intrinsics, dtype=np.float64)
        Kc[0, 2] -= u0
        Kc[1, 2] -= v0
        Kc[:2] *= size / c
        np.testing.assert_allclose(w["intrinsics"], Kc, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(w["intrinsics"], crop_intrinsics(seq.intrinsics, u0, v0, size / c), rtol=1e-6)
        centre = project(w["intrinsics"].astype(np.float64), w["start_root"].astype(np.float64))
        assert np.all(np.abs(centre - size / 2) <= 0.5 * size / c + 1e-4)


@pytest.mark.parametrize("crop_px,size", [(60, 32), (90, 32), (45, 64), (72, 72)])
def test_crop_rgb_matches_full_image(crop_px, size):
    h, w = 120, 160
    seq = _person_in_view(h, w)
    seq.rgb = wave_image(h, w)[None]
    spec = WindowSpec(9, 3, crop_px=crop_px, crop_size=size)
    win = extract_window(seq, 4, spec)
    crop = win["rgb"].transpose(1, 2, 0) * 255.0
    Kc = win["intrinsics"].astype(np.float64)
    # 3D points seen at the crop's pixel centres (away from the crop border): their projection
    # with the full intrinsics must show the same colour in the full image.
    rng = np.random.default_rng(0)
    ij = rng.integers(size // 8, size - size // 8, size=(120, 2))
    uvc = ij + 0.5
    pts = backproject(Kc, uvc, rng.uniform(2.0, 5.0, size=len(uvc)))
    uv_full = project(seq.intrinsics, pts)
    np.testing.assert_allclose(project(Kc, pts), uvc, atol=1e-3)
    errs = [np.abs(crop[j, i] - bilinear(seq.rgb[0], *uf)).max() for (i, j), uf in zip(ij, uv_full)]
    assert max(errs) < 3.0, max(errs)
    # The same check with a half-source-pixel shift fails: the tolerance discriminates.
    shifted = [np.abs(crop[j, i] - bilinear(seq.rgb[0], uf[0] + 0.5, uf[1])).max() for (i, j), uf in zip(ij, uv_full)]
    assert max(shifted) > 4.0, max(shifted)


@pytest.mark.parametrize("crop_px,size", [(45, 32), (60, 32), (30, 64)])
def test_crop_depth_nearest_through_intrinsics(crop_px, size):
    seq = _person_in_view(60, 80)
    rng = np.random.default_rng(1)
    seq.depth = rng.uniform(1.0, 9.0, size=(1, 60, 80)).astype(np.float32)
    win = extract_window(seq, 2, WindowSpec(9, 3, crop_px=crop_px, crop_size=size))
    Kc = win["intrinsics"].astype(np.float64)
    uvc = pixel_centres(size, size).reshape(-1, 2)
    uvf = project(seq.intrinsics, backproject(Kc, uvc, np.ones(len(uvc))))
    iu, iv = np.floor(uvf[:, 0]).astype(int), np.floor(uvf[:, 1]).astype(int)
    inside = (iu >= 0) & (iu < 80) & (iv >= 0) & (iv < 60)
    expect = np.zeros(len(uvc), np.float32)
    expect[inside] = seq.depth[0, iv[inside], iu[inside]]
    np.testing.assert_array_equal(win["depth"][0].reshape(-1), expect)
    # nearest sampling: every output value is one of the source values (no blending)
    assert np.isin(win["depth"][0][win["depth"][0] > 0], seq.depth[0]).all()


def test_padding_near_border():
    h, w = 60, 80
    # root near the left image border
    seq = make_sequence("edge", line_motion(20, (3.0, 1.55), (3.0, 1.50)), h=h, w=w)
    spec = WindowSpec(9, 3, crop_px=None, crop_size=60)  # no resampling: exact pixels
    win = extract_window(seq, 0, spec)
    u0, v0 = (int(x) for x in win["crop_origin"])
    assert u0 < 0, u0
    pad = -u0
    assert np.all(win["rgb"][:, :, :pad] == 0) and np.all(win["depth"][:, :, :pad] == 0)
    r0, r1 = max(v0, 0), min(v0 + 60, h)
    np.testing.assert_array_equal(win["rgb"][:, r0 - v0:r1 - v0, pad:] * 255.0,
                                  seq.rgb[0, r0:r1, :60 - pad].transpose(2, 0, 1).astype(np.float32))
    np.testing.assert_array_equal(win["depth"][0, r0 - v0:r1 - v0, pad:], seq.depth[0, r0:r1, :60 - pad])
    if v0 < 0:
        assert np.all(win["rgb"][:, :-v0] == 0)
    # with resampling, padded output pixels stay exactly 0 in depth
    win2 = extract_window(seq, 0, WindowSpec(9, 3, crop_px=None, crop_size=32))
    cols = u0 + np.floor((np.arange(32) + 0.5) * 60 / 32).astype(int)
    assert np.all(win2["depth"][0][:, cols < 0] == 0)
    assert np.all(win2["depth"][0][:, cols >= 4] > 0) or v0 < 0


def test_static_image_is_stored_once_and_serves_every_window(tmp_path):
    """A sequence with one static image keeps one image on disk (not one per frame), and every
    window, whatever its start frame, is cut from that image around its own start root."""
    from sgm.data.format import load_sequence, save_sequence
    from sgm.data.windows import crop_rgb

    seq = make_sequence("static", line_motion(30))
    assert seq.static_image and seq.rgb.shape[0] == 1
    loaded = load_sequence(save_sequence(seq, tmp_path / "static.npz"))
    assert loaded.static_image and loaded.rgb.shape == seq.rgb.shape and loaded.depth.shape[0] == 1
    spec = WindowSpec(9, 3, crop_size=16)
    wins = [extract_window(loaded, s, spec) for s in (0, 12, 21)]
    assert len({tuple(w["crop_origin"]) for w in wins}) == 3  # the root moved: three different crops
    for w in wins:
        u0, v0 = (int(x) for x in w["crop_origin"])
        np.testing.assert_array_equal(w["rgb"], crop_rgb(seq.rgb[0], u0, v0, spec.source_crop(seq.image_size[0]), 16))
