"""Foot skating, below-floor, bone-length spread and multimodal GT APD against hand-computed cases."""

import numpy as np
import pytest
import torch

from sgm.data.format import Sequence
from sgm.data.datamodule import WindowDataset
from sgm.data.windows import WindowSpec
from sgm.geometry import look_at_world2cam, transform_points
from sgm.metrics.diversity import apd
from sgm.metrics.motion_quality import below_floor, foot_skating, motion_quality, quality_metrics, start_jerk, summarise
from sgm.metrics.motion_stats import motion_statistics
from sgm.metrics.multimodal import multimodal_gt_apd, multimodal_sets, pairwise_apd
from sgm.metrics.scene_geometry import WindowGeometry, floor_plane_from_world2cam, heights_above_floor
from sgm.skeleton import GTA19
from helpers import W2C, standing, to_cam

FPS = 30.0
LA, RA = GTA19.index("left_ankle"), GTA19.index("right_ankle")


def floor_for(n, W=W2C):
    return floor_plane_from_world2cam(np.broadcast_to(W, (n, 4, 4)))


def sliding_left(T, speed, lift=0.0, steps=None, vertical=False):
    """Left ankle sliding back and forth along x at exactly ``speed`` m/s every step (a triangle
    wave of <= 10 cm amplitude, reversing on frames; for the first ``steps`` steps, then still),
    ``lift`` metres above its standing height; the right foot planted."""
    base = standing(1)[0, LA]
    k = np.arange(T)
    if steps is not None:
        k = np.minimum(k, steps)
    half = max(1, int(round(0.1 / (speed / FPS)))) if speed > 0 else 1
    tri = np.abs((k + half) % (2 * half) - half) - half  # |tri(k+1) - tri(k)| = 1 step
    left = np.tile(base, (T, 1))
    if vertical:  # up and down by 2 cm per frame: fast, but not horizontal
        left[:, 2] += 0.02 * (k % 2)
    else:
        left[:, 0] += speed / FPS * tri
    left[:, 2] += lift
    w = standing(T, left=left)
    assert np.abs(w[:, LA] - left).max() < 1e-9  # the leg reaches every target
    return w


def test_floor_plane_heights_match_world_z():
    w = standing(5)
    h = heights_above_floor(to_cam(w)[None], floor_for(1))[0]
    np.testing.assert_allclose(h.numpy(), w[..., 2], atol=1e-12)
    np.testing.assert_allclose(h[:, [LA, RA]].numpy(), 0.08, atol=1e-9)  # ankles 8 cm up, soles on the floor


@pytest.mark.parametrize("speed, lift, steps, expected, expected_any", [
    (0.5, 0.0, None, 30 / 60, 30 / 60),  # left foot on the floor sliding at 0.5 m/s: every step of one foot
    (0.5, 0.0, 10, 10 / 60, 10 / 60),  # ... for the first 10 of the 30 steps
    (0.2, 0.0, None, 0.0, 0.0),  # slower than 0.25 m/s: not skating
    (1.0, 0.06, None, 0.0, 0.0),  # 6 cm up: not in contact
    (0.5, 0.03, None, 0.0, 30 / 60),  # 3 cm up: in contact, but the other (planted) foot supports
])
def test_skating_share_of_a_sliding_foot(speed, lift, steps, expected, expected_any):
    T = 31
    m = to_cam(sliding_left(T, speed, lift, steps))[None]
    f = floor_for(1)
    assert foot_skating(m, "GTA19", FPS, f).item() == pytest.approx(expected, abs=1e-12)
    assert foot_skating(m, "GTA19", FPS, f, support_only=False).item() == pytest.approx(expected_any, abs=1e-12)


def test_skating_is_horizontal_and_camera_independent():
    T = 31
    # 0.6 m/s up and down on the floor: fast but vertical -> no skating
    up_down = to_cam(sliding_left(T, 0, vertical=True))[None]
    assert foot_skating(up_down, "GTA19", FPS, floor_for(1), support_only=False).item() == 0.0
    # the same world motion seen from another camera: the same value
    w = sliding_left(T, 0.5)
    W2 = look_at_world2cam(np.array([5.0, 3.0, 1.5]), -120.0, 12.0)
    a = foot_skating(to_cam(w)[None], "GTA19", FPS, floor_for(1))
    b = foot_skating(to_cam(w, W2)[None], "GTA19", FPS, floor_for(1, W2))
    assert a.item() == b.item() == pytest.approx(0.5)
    # a wrong floor (the camera's own axes) sees the feet 2 m off the "floor": no contact at all
    assert foot_skating(to_cam(w)[None], "GTA19", FPS, torch.tensor([0.0, -1.0, 0.0, 0.0])).item() == 0.0


def test_no_floor_gives_nan_not_zero():
    m = torch.stack([to_cam(sliding_left(11, 0.5)), to_cam(standing(11))])
    f = floor_for(2)
    f[1] = float("nan")
    sk = foot_skating(m, "GTA19", FPS, f)
    assert sk[0].item() == pytest.approx(0.5) and torch.isnan(sk[1])
    q = motion_quality(m, "GTA19", FPS, None)
    assert torch.isnan(q["skating"]).all() and torch.isnan(q["below_floor"]).all()
    s = summarise(q)
    assert s["skating"] is None and s["below_floor"] is None and s["bone_len_std"] is not None
    assert set(quality_metrics(m, "GTA19", FPS)) == {"bone_len_std", "jitter"}


def test_below_floor_counts_a_joint_5cm_under():
    T = 6
    w = np.stack([standing(T), standing(T), standing(T)])
    w[0, 3, LA, 2] = -0.05  # one joint 5 cm under the floor in one frame: counted
    w[1, :, RA, 2] = -0.01  # 1 cm under: within the 2 cm tolerance
    m = torch.stack([to_cam(x) for x in w])
    np.testing.assert_array_equal(below_floor(m, floor_for(3)).numpy(), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(below_floor(m, floor_for(3), tol_m=0.005).numpy(), [1.0, 1.0, 0.0])


def test_bone_length_spread_hand_computed_and_jitter_reused():
    T = 20
    w = standing(T)
    neck, head = GTA19.index("neck"), GTA19.index("head")
    u = (w[0, head] - w[0, neck]) / np.linalg.norm(w[0, head] - w[0, neck])
    w[1::2, head] += 0.02 * u  # the head bone alternates between L and L + 2 cm
    m = to_cam(w)[None]
    q = motion_quality(m, "GTA19", FPS, floor_for(1))
    # one of the 18 bones: unbiased std of T values alternating +-1 cm around their mean
    expected = 0.01 * np.sqrt(T / (T - 1)) / len(GTA19.bones)
    assert q["bone_len_std"].item() == pytest.approx(expected, rel=1e-9)
    st = motion_statistics(m, "GTA19", FPS)
    assert q["jitter"].item() == st["jitter"].item() > 0  # reused, not recomputed differently
    assert motion_quality(to_cam(standing(T))[None], "GTA19", FPS)["bone_len_std"].item() < 1e-9


def test_start_jerk_sees_a_first_frame_that_jumps_from_the_condition_pose():
    T = 12
    w = standing(T + 1)  # frame 0 is the condition pose
    w = w + np.arange(T + 1)[:, None, None] * np.array([0.02, 0.0, 0.0])  # the whole body walks along x
    m, x0 = to_cam(w[1:])[None], to_cam(w[:1])
    q = motion_quality(m, "GTA19", FPS, floor_for(1), start=x0)
    assert q["start_jerk"].item() < 1e-6, "a body that walks on from its condition pose"
    assert "start_jerk" not in motion_quality(m, "GTA19", FPS, floor_for(1)), "no frame 0, no value"
    head = GTA19.index("head")
    jumped = w.copy()
    jumped[1:, head] += np.array([0.0, 0.0, 0.03])  # from frame 1 on the head sits 3 cm higher
    # |x2 - 2 x1 + x0| of the head is 3 cm at frame 1, the other joints' 0; jitter (frames 1..T) misses it
    got = start_jerk(to_cam(jumped[1:])[None], to_cam(jumped[:1]), "GTA19", FPS).item()
    assert got == pytest.approx(0.03 * FPS ** 2 / GTA19.num_joints, rel=1e-6)
    assert motion_quality(to_cam(jumped[1:])[None], "GTA19", FPS)["jitter"].item() < 1e-6
    with pytest.raises(ValueError, match="start must be"):
        start_jerk(m, x0[:, :5], "GTA19", FPS)


def test_quality_metrics_with_geometry_rows():
    m = torch.stack([to_cam(sliding_left(31, 0.5)), to_cam(standing(31))])
    g = WindowGeometry.from_arrays(np.stack([W2C, W2C]), np.array([[6.0, 5.0, 3.0]] * 2),
                                   [np.array([[1.95, 2.05, 0.0, 2.3, 2.3, 0.3]]), None])  # at the left foot of 0
    out = quality_metrics(m, "GTA19", FPS, g)
    assert out["skating"] == pytest.approx(0.25)  # (0.5 + 0) / 2
    assert out["below_floor"] == 0.0
    assert out["exact_collision"] == pytest.approx(0.5) and out["box_collision"] == pytest.approx(0.5)
    assert out["walls_collision"] == 0.0


# ---- multimodal GT APD ---------------------------------------------------------------------------
def _seq(name, joints, W=W2C, scene="s0"):
    return Sequence(name=name, joints_world=joints.astype(np.float32), joint_set="GTA19", fps=FPS,
                    world2cam=W.astype(np.float64), intrinsics=np.array([[100.0, 0, 80], [0, 100.0, 45], [0, 0, 1]]),
                    image_frames=np.array([-1], np.int32), rgb=np.zeros((1, 90, 160, 3), np.uint8),
                    depth=np.zeros((1, 90, 160), np.float32), scene_id=scene, split="test")


def test_pairwise_apd_equals_diversity_apd():
    x = torch.randn(7, 8, 19, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) + 5.0
    assert pairwise_apd(x) == pytest.approx(float(apd(x)), rel=1e-10)
    assert pairwise_apd(x[:1]) == 0.0


def test_multimodal_gt_apd_hand_computed():
    T = 9  # one window of 9 frames per sequence (step larger than the sequence)
    spec = WindowSpec(length=T, step=100, crop_px=None, crop_size=8)
    walk = np.arange(T)[:, None] * np.array([0.03, 0.0, 0.0])  # 0.9 m/s along +x
    a = standing(T, xy=(3.0, 4.0))
    a = a + walk[:, None]
    b = standing(T, xy=(3.0, 4.0)) + walk[:, [1, 0, 2]][:, None]  # the same start, walking along +y
    c = standing(T, xy=(3.2, 4.0))  # starts 0.2 m away: a third mode (translated to the same start)
    far = standing(T, xy=(4.0, 4.0))  # 1 m away: not similar
    turned = standing(T, xy=(3.0, 4.0), heading=np.pi)  # same place, facing back: the pose differs
    other = standing(T, xy=(3.0, 4.0)) + walk[:, None] * -1  # same start, other scene
    seqs = [_seq("a", a), _seq("b", b), _seq("c", c), _seq("far", far), _seq("turned", turned),
            _seq("other", other, scene="s1")]
    ds = WindowDataset(None, "test", spec, sequences=seqs)
    assert len(ds) == 6
    sets = multimodal_sets(ds, range(6))
    assert [sorted(s.tolist()) for s in sets[:3]] == [[0, 1, 2]] * 3 and sets[0][0] == 0
    assert [s.tolist() for s in sets[3:]] == [[3], [4], [5]]
    res = multimodal_gt_apd(ds, [0, 3, 4])
    assert res["windows_used"] == 1 and res["windows"] == 3 and res["per_window"][1:] == [None, None]
    # futures of a, b, c translated to a's start root, in a's camera, frames 1..T-1
    def fut(x):
        return transform_points(W2C, x[1:] - x[0, GTA19.root] + a[0, GTA19.root])
    expected = float(apd(np.stack([fut(a), fut(b), fut(c)])))
    assert res["apd"] == pytest.approx(expected, rel=1e-6)
    assert expected > 0.5  # the +x and +y walks are far apart
    # the pose threshold and the start radius are what exclude "turned" and "far"
    loose = multimodal_sets(ds, [0], start_radius_m=2.0, pose_threshold_m=1.0)[0]
    assert sorted(loose.tolist()) == [0, 1, 2, 3, 4]
