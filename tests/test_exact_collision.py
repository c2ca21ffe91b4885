"""Exact bone-capsule collisions with stored boxes and walls, on hand-made cases and the tiny benchmark."""

import time

import numpy as np
import pytest
import torch

from sgm.data.datamodule import WindowDataset, collate_windows
from sgm.data.windows import WindowSpec
from sgm.geometry import look_at_world2cam
from sgm.metrics.exact_collision import exact_collisions, segment_box_distance, summarise_collisions
from sgm.metrics.motion_quality import below_floor
from sgm.metrics.scene_geometry import WindowGeometry
from sgm.training.module import absolute, real_motion
from sgm.skeleton import GTA19
from helpers import W2C, standing, to_cam

ROOM = np.array([6.0, 5.0, 3.0])
KNEE, ANKLE = GTA19.index("left_knee"), GTA19.index("left_ankle")


def geom(n, boxes, W=W2C, room=ROOM):
    return WindowGeometry.from_arrays(np.broadcast_to(W, (n, 4, 4)), np.tile(room, (n, 1)), [boxes] * n)


def test_segment_box_distance_exact():
    box = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    a = np.array([[-1.0, 0.5, 0.5], [-1.0, 0.5, 1.1], [2.0, 2.0, 2.0], [1.5, -1.0, 0.5], [0.5, 0.5, 0.5],
                  [2.0, 0.5, 1.5]])
    b = np.array([[2.0, 0.5, 0.5], [2.0, 0.5, 1.1], [3.0, 3.0, 3.0], [1.5, 3.0, 0.5], [0.5, 0.5, 0.5],
                  [0.5, 0.5, 3.0]])
    # through it, 10 cm over the top, from the far corner, parallel to a face 0.5 m away, a point
    # inside, and one passing the edge x = z = 1 along x + z = 3.5 (nearest at an interior point)
    np.testing.assert_allclose(segment_box_distance(a, b, box), [0.0, 0.1, np.sqrt(3), 0.5, 0.0, 1.5 / np.sqrt(2)],
                               atol=1e-12)
    # against dense sampling: never above the sampled minimum, and within the sampling error of it
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-1.5, 2.5, (400, 3)), rng.uniform(-1.5, 2.5, (400, 3))
    s = np.linspace(0, 1, 4001)[None, :, None]
    p = a[:, None] + s * (b - a)[:, None]
    dense = np.linalg.norm(np.maximum(np.maximum(box[:3] - p, p - box[3:]), 0), axis=-1).min(1)
    exact = segment_box_distance(a, b, box)
    assert (exact <= dense + 1e-12).all() and np.abs(exact - dense).max() < 2e-3


def _shin_box(gap):
    """A 2 cm cube in front of the middle of the left shin, its near face ``gap`` metres from the
    shin's axis; the shin's end points (knee, ankle) are > 0.2 m from it."""
    w = standing(4)
    mid = 0.5 * (w[0, KNEE] + w[0, ANKLE])
    # the body faces +x; step along x off the shin axis (nearly vertical)
    lo = mid + np.array([gap, -0.01, -0.01])
    return w, np.concatenate([lo, lo + 0.02])


@pytest.mark.parametrize("gap, hit", [(0.03, True), (0.045, True), (0.052, False), (0.10, False)])
def test_a_box_beside_the_middle_of_a_bone(gap, hit):
    w, box = _shin_box(gap)
    # the premise: the box is far from every joint, so only an exact segment test can see it
    d_joint = np.linalg.norm(np.maximum(np.maximum(box[:3] - w[0], w[0] - box[3:]), 0), axis=-1).min()
    assert d_joint > 0.15
    # the shin leans forward ~14 deg, so the clearance is a bit under the gap: measure it by
    # dense sampling (independently of segment_box_distance) and keep the cases clear of 45 mm
    s = np.linspace(0, 1, 20001)[:, None]
    p = w[0, ANKLE] + s * (w[0, KNEE] - w[0, ANKLE])
    clearance = np.linalg.norm(np.maximum(np.maximum(box[:3] - p, p - box[3:]), 0), axis=-1).min()
    assert (clearance < 0.045) == hit and abs(clearance - 0.045) > 0.002
    out = exact_collisions(to_cam(w)[None], "GTA19", geom(1, box[None]))
    assert out["box"].item() == float(hit) and out["any"].item() == float(hit) and out["walls"].item() == 0.0
    # a thinner capsule clears it
    assert exact_collisions(to_cam(w)[None], "GTA19", geom(1, box[None]), radius_m=clearance - 1e-3)["box"].item() == 0


def test_skeleton_inside_a_box_and_10cm_away():
    w = standing(8, xy=(2.0, 2.0))
    lo, hi = w.reshape(-1, 3).min(0), w.reshape(-1, 3).max(0)
    through = np.array([[1.9, 1.0, 0.0, 2.1, 3.0, 0.9]])  # a table the body stands in
    beside = np.array([[hi[0] + 0.10, lo[1], 0.0, hi[0] + 0.5, hi[1], 1.0]])  # 10 cm in front of it
    m = torch.stack([to_cam(w), to_cam(w)])
    g = WindowGeometry.cat([geom(1, through), geom(1, beside)])
    out = exact_collisions(m, "GTA19", g)
    np.testing.assert_array_equal(out["box"].numpy(), [1.0, 0.0])


@pytest.mark.parametrize("x, hit", [(0.03, True), (0.10, False)])
def test_walls(x, hit):
    w = standing(5, xy=(2.0, 2.0))
    w[..., 0] += x - w[..., 0].min()  # the rearmost joint x metres from the wall x = 0
    out = exact_collisions(to_cam(w)[None], "GTA19", geom(1, np.zeros((0, 6))))
    assert out["walls"].item() == float(hit) and out["box"].item() == 0.0


def test_camera_frame_is_undone():
    """The same world motion seen by two cameras collides the same way."""
    w, box = _shin_box(0.03)
    W2 = look_at_world2cam(np.array([5.5, 4.5, 2.0]), -140.0, 25.0)
    a = exact_collisions(to_cam(w)[None], "GTA19", geom(1, box[None]))
    b = exact_collisions(to_cam(w, W2)[None], "GTA19", geom(1, box[None], W=W2))
    c = exact_collisions(to_cam(w, W2)[None], "GTA19", geom(1, box[None]))  # the wrong camera: misses
    assert a["box"].item() == b["box"].item() == 1.0 and c["box"].item() == 0.0


def test_no_geometry_is_nan_and_null():
    m = to_cam(standing(5))[None]
    g = WindowGeometry.from_arrays(W2C[None])
    out = exact_collisions(m, "GTA19", g)
    assert all(torch.isnan(v).all() for v in out.values())
    assert summarise_collisions(out) is None
    assert torch.isnan(below_floor(m, g.floor)).all()


def test_ground_truth_of_the_tiny_benchmark_never_collides(tiny_synth):
    for split in ("train", "test", "test_view"):
        ds = WindowDataset(tiny_synth, split, WindowSpec(crop_size=8))
        idx = list(range(0, len(ds), 2))
        batch = collate_windows([ds[i] for i in idx])
        real = absolute(real_motion(batch), batch["start_root"])
        g = WindowGeometry.from_dataset(ds, idx)
        assert bool(g.has_geometry.all())
        out = exact_collisions(real, "GTA19", g)
        assert out["any"].sum().item() == 0, split
        assert below_floor(real, g.floor).sum().item() == 0, split
        # the same motions moved into the first box of their scene (root at its centre) all collide,
        # and moved 1 m through the wall x = 0 all leave the room
        c = 0.5 * (g.boxes[:, 0, :3] + g.boxes[:, 0, 3:])
        R, t = g.world2cam[:, :3, :3], g.world2cam[:, :3, 3]
        c_cam = torch.einsum("nij,nj->ni", R, c) + t
        inside = real - real[:, :1, GTA19.root:GTA19.root + 1] + c_cam[:, None, None]
        assert exact_collisions(inside, "GTA19", g)["box"].min().item() == 1.0
        x_cam = R[:, :, 0]  # world +x in the camera frame
        world_x = torch.einsum("nj,ntkj->ntk", x_cam, real - t[:, None, None])
        out_room = real - (world_x.amin(dim=(1, 2)) + 1.0)[:, None, None, None] * x_cam[:, None, None]
        assert exact_collisions(out_room, "GTA19", g)["walls"].min().item() == 1.0


def test_2500_motions_take_seconds(tiny_synth):
    ds = WindowDataset(tiny_synth, "test", WindowSpec(crop_size=8))
    idx = list(range(min(len(ds), 100)))
    batch = collate_windows([ds[i] for i in idx])
    real = absolute(real_motion(batch), batch["start_root"]).double()
    g = WindowGeometry.from_dataset(ds, idx)
    # 2500 motions x 64 frames: the real ones shifted at random by ~0.6 m, so that many reach
    # furniture (an untrained generator's worst case is of this kind)
    sel = torch.arange(2500) % len(idx)
    rng = torch.Generator().manual_seed(0)
    m = real[sel] + 0.6 * torch.randn(2500, 1, 1, 3, generator=rng, dtype=torch.float64)
    gg = g[sel.tolist()]
    assert m.shape == (2500, 64, 19, 3)
    t0 = time.perf_counter()
    out = exact_collisions(m, "GTA19", gg)
    dt = time.perf_counter() - t0
    assert 0.05 < out["any"].mean().item() < 0.95
    assert dt < 20.0, f"{dt:.1f} s for 2500 x 64 frames x 18 bones"
