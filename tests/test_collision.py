import numpy as np
import pytest
import torch

from sgm.geometry import intrinsics_from_fov
from sgm.metrics.collision import (
    NonCollisionRatio,
    cylinder_point_counts,
    dense_reference_counts,
    grouped_point_counts,
    scene_points_from_depth,
)
from sgm.skeleton import GTA19

RADII = np.array([0.03, 0.045, 0.06])


def random_motions(rng, n, T, J=19, scale=0.3):
    """Random-walk skeletons around the origin (joints jittered, so bone lengths vary)."""
    base = rng.normal(0.0, scale, (n, 1, J, 3))
    drift = np.cumsum(rng.normal(0.0, 0.05, (n, T, 1, 3)), axis=1)
    return base + drift + rng.normal(0.0, 0.02, (n, T, J, 3))


def boundary_points(rng, motions, bones, radii, k):
    """Points right at cylinder walls and caps of random (motion, frame, bone) triples."""
    n, T = motions.shape[:2]
    pts = []
    for _ in range(k):
        i, t, b = rng.integers(n), rng.integers(T), rng.integers(len(bones))
        a, c = motions[i, t, bones[b, 0]], motions[i, t, bones[b, 1]]
        ab = c - a
        if not np.linalg.norm(ab) > 0:
            continue
        u = np.cross(ab, rng.normal(size=3))
        u /= np.linalg.norm(u)
        s = rng.choice([0.0, 1.0, -1e-9, 1 + 1e-9, 1e-12, rng.uniform()])
        r = rng.choice(radii) * rng.choice([1.0, 1 - 1e-9, 1 + 1e-9, rng.uniform(0, 1.2)])
        pts.append(a + s * ab + r * u)
    return np.array(pts)


@pytest.mark.parametrize("seed", range(6))
def test_fast_counts_identical_to_dense(seed):
    rng = np.random.default_rng(seed)
    motions = random_motions(rng, n=3, T=5)
    bones = GTA19.bones
    cloud = np.concatenate([
        rng.uniform(motions.min() - 0.1, motions.max() + 0.1, (2500, 3)),
        boundary_points(rng, motions, bones, RADII, 1500),
    ])
    if seed % 2:
        cloud = cloud.astype(np.float32)
    dense = dense_reference_counts(motions, cloud, bones, RADII)
    assert dense.shape == (3, 3, 5) and dense.sum() > 0
    for spacing in (0.25, 1.5, 4.0):
        fast = cylinder_point_counts(motions, cloud, bones, RADII, spacing=spacing)
        np.testing.assert_array_equal(fast, dense)
    # scalar radius, unbatched motion, small search chunks
    one = cylinder_point_counts(motions[0], cloud, "GTA19", 0.045, max_samples=50)
    np.testing.assert_array_equal(one, dense[1, 0])


@pytest.mark.parametrize("seed", range(3))
def test_clouds_of_their_own_share_one_search_and_count_as_alone(seed):
    """grouped_point_counts moves every cloud to a slot of its own for one KD-tree search: the
    counts must be each motion's against its own cloud, whatever the order of the groups, with
    clouds of different sizes and dtypes, an empty cloud, and the same place in every room (the
    case where a pair across clouds would be found if the slots overlapped)."""
    rng = np.random.default_rng(seed)
    motions = random_motions(rng, n=7, T=4)
    clouds = []
    for k in range(4):
        c = np.concatenate([rng.uniform(motions.min() - 0.1, motions.max() + 0.1, (800 + 300 * k, 3)),
                            boundary_points(rng, motions, GTA19.bones, RADII, 300)])
        clouds.append(c.astype(np.float32) if k % 2 else c)
    clouds.append(np.zeros((0, 3)))
    group = np.array([3, 0, 4, 0, 2, 1, 3])
    dense = np.stack([dense_reference_counts(motions[i], clouds[g], GTA19.bones, RADII) for i, g in enumerate(group)], 1)
    assert dense[:, 2].sum() == 0 and (dense[:, [0, 6]] != dense[:, [1, 3]]).any()
    for max_samples, workers in ((400_000, 1), (300, 1), (300, 2)):
        got = grouped_point_counts(motions, clouds, group, GTA19.bones, RADII, max_samples=max_samples, workers=workers)
        np.testing.assert_array_equal(got, dense)
    np.testing.assert_array_equal(grouped_point_counts(motions, clouds, group, "GTA19", 0.045), dense[1])
    # NonCollisionRatio groups its clouds by object: the same counts
    per_motion = [clouds[g] for g in group]
    np.testing.assert_array_equal(NonCollisionRatio().per_frame_counts(motions, per_motion), dense)
    with pytest.raises(ValueError, match="group"):
        grouped_point_counts(motions, clouds, group[:-1], GTA19.bones, RADII)
    with pytest.raises(ValueError, match="group"):
        grouped_point_counts(motions, clouds, group + 1, GTA19.bones, RADII)


def test_degenerate_bones_and_nan():
    rng = np.random.default_rng(7)
    motions = random_motions(rng, n=2, T=4)
    motions[0, 1, 3] = motions[0, 1, 2]  # zero-length bone (right_clavicle -> right_shoulder)
    motions[1, 2, 5] = np.nan  # a missing joint
    cloud = np.concatenate([rng.uniform(-1, 1, (3000, 3)), boundary_points(rng, np.nan_to_num(motions), GTA19.bones, RADII, 800)])
    dense = dense_reference_counts(motions, cloud, GTA19.bones, RADII)
    np.testing.assert_array_equal(cylinder_point_counts(motions, cloud, GTA19.bones, RADII), dense)


def test_counts_monotone_in_radius():
    rng = np.random.default_rng(3)
    motions = random_motions(rng, n=4, T=6)
    cloud = rng.uniform(-1, 1, (20000, 3))
    radii = np.linspace(0.0, 0.1, 9)
    c = cylinder_point_counts(motions, cloud, GTA19.bones, radii)
    assert c[0].sum() == 0
    assert np.all(np.diff(c, axis=0) >= 0)
    assert c[-1].sum() > c[1].sum()


def _line_walk(start, end, T=20):
    """A standing-ish GTA19 figure translated from start to end (camera frame, y down)."""
    tpl = np.zeros((19, 3))
    names = GTA19.names
    heights = {"head": 1.65, "neck": 1.5, "spine0": 1.35, "spine2": 1.15, "spine4": 0.95}
    for i, nm in enumerate(names):
        side = -1.0 if nm.startswith("right") else (1.0 if nm.startswith("left") else 0.0)
        part = nm.split("_")[-1]
        h = heights.get(nm, {"clavicle": 1.47, "shoulder": 1.45, "elbow": 1.17, "wrist": 0.92,
                             "hip": 0.92, "knee": 0.5, "ankle": 0.08}.get(part, 1.0))
        w = {"clavicle": 0.05, "shoulder": 0.19, "elbow": 0.22, "wrist": 0.24, "hip": 0.1,
             "knee": 0.11, "ankle": 0.12}.get(part, 0.0)
        tpl[i] = (side * w, 1.5 - h, 0.0)
    path = np.linspace(start, end, T)
    return tpl[None] + path[:, None]


def test_walk_through_box_collides_free_space_does_not():
    g = np.arange(-0.5, 0.5, 0.02)
    box = np.stack(np.meshgrid(g, g + 1.0, g + 4.0, indexing="ij"), -1).reshape(-1, 3)  # 1 m cube
    walls = np.stack(np.meshgrid(np.linspace(-3, 3, 200), np.linspace(-1.3, 1.5, 100), [8.0], indexing="ij"), -1).reshape(-1, 3)
    cloud = np.concatenate([box, walls]).astype(np.float32)
    through = _line_walk((0.0, 0.0, 2.5), (0.0, 0.0, 5.5))
    free = _line_walk((-2.0, 0.0, 2.0), (-2.0, 0.0, 6.0))
    metric = NonCollisionRatio()
    metric.update(torch.tensor(np.stack([through]), dtype=torch.float32), [cloud])
    assert torch.all(metric.compute()["table"] == 0.0)
    metric.reset()
    metric.update(np.stack([free]), [cloud])
    res = metric.compute()
    assert torch.all(res["table"] == 1.0) and res["mean"] == 1.0 and res["num_motions"] == 1


def test_ratio_monotone_in_threshold():
    rng = np.random.default_rng(11)
    motions = random_motions(rng, n=12, T=6)
    cloud = rng.uniform(-1, 1, (6000, 3))
    metric = NonCollisionRatio(thresholds=(10, 20, 30, 40, 60, 80, 100, 130))
    metric.update(motions, cloud)  # one cloud shared by the batch
    table = metric.compute()["table"]
    assert torch.all(table[:, 1:] >= table[:, :-1])
    assert torch.all(table[1:] <= table[:-1])  # larger radius -> fewer collision-free motions
    assert table.min() == 0 and table.max() == 1
    assert ((table > 0) & (table < 1)).sum() >= 4  # the thresholds do separate the motions


def _hand_scene():
    """One vertical bone (joints 0 -> 1) and a duplicate (0 -> 2): points count once."""
    rng = np.random.default_rng(0)
    bones = np.array([[0, 1], [0, 2]])

    def ring(r, k, y0=0.1, y1=0.9):
        ang = rng.uniform(0, 2 * np.pi, k)
        return np.stack([r * np.cos(ang), rng.uniform(y0, y1, k), r * np.sin(ang)], -1)

    cloud = np.concatenate([ring(0.02, 50), ring(0.04, 30), ring(0.05, 30)])
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    return bones, cloud, joints


def test_compute_matches_hand_computation():
    bones, cloud, joints = _hand_scene()
    counts = cylinder_point_counts(joints[None], cloud, bones, RADII)
    np.testing.assert_array_equal(counts[:, 0], [50, 80, 110])  # per radius, one frame
    colliding = np.stack([joints, joints])  # (T=2, J, 3)
    far = colliding + np.array([5.0, 0.0, 0.0])
    # per-frame rule: 3 frames of 30 distinct points each (90 in total) never exceed 40
    split = np.concatenate([cloud[:30], cloud[:30] + [0, 0, 3.0], cloud[:30] + [0, 0, 6.0]])
    per_frame = np.stack([joints, joints + [0, 0, 3.0], joints + [0, 0, 6.0]])
    m = NonCollisionRatio(bones=bones)
    m.update(np.stack([colliding, far]), [cloud, cloud])
    m.update(per_frame[None], [split])
    res = m.compute()
    # motion 1: r30 50 pts, r45 80, r60 110 -> free at t>=count; motion 2 and 3 always free
    expected = (np.array([[0, 1, 1, 1], [0, 0, 1, 1], [0, 0, 0, 0]]) + 2) / 3
    np.testing.assert_allclose(res["table"].numpy(), expected)
    assert res["table"].dtype == torch.float64
    np.testing.assert_allclose([float(res["per_radius"][r]) for r in (30, 45, 60)], expected.mean(1))
    np.testing.assert_allclose(float(res["mean"]), expected.mean())
    assert res["num_motions"] == 3


def test_merge_across_instances():
    rng = np.random.default_rng(5)
    motions = random_motions(rng, n=10, T=5)
    cloud = rng.uniform(-1, 1, (30000, 3)).astype(np.float32)
    clouds = [cloud] * 10
    full, a, b = NonCollisionRatio(), NonCollisionRatio(), NonCollisionRatio()
    full.update(motions, clouds)
    a.update(motions[:4], clouds[:4])
    b.update(motions[4:], clouds[4:])
    # simulated DDP reduction: sum the states
    assert torch.equal(a.collision_free + b.collision_free, full.collision_free)
    assert int(a.total + b.total) == 10
    a.merge_state(b)
    for key in ("table", "mean"):
        assert torch.equal(a.compute()[key], full.compute()[key])
    assert a.compute()["num_motions"] == 10


def test_scene_points_from_depth():
    K = intrinsics_from_fov(6, 8, 60.0)
    depth = np.full((6, 8), 2.0)
    depth[0, 0] = 0.0
    depth[1, 1] = 50.0
    mask = np.zeros((6, 8), bool)
    mask[2, 2] = True
    pts = scene_points_from_depth(torch.tensor(depth), K, mask=mask, max_depth=10.0)
    assert pts.shape == (48 - 3, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, 2], 2.0)


def test_input_validation():
    with pytest.raises(ValueError):
        NonCollisionRatio().update(np.zeros((2, 3, 19, 3)), [np.zeros((4, 3))])
    with pytest.raises(ValueError):
        NonCollisionRatio().update(np.zeros((1, 3, 16, 3)), [np.zeros((4, 3))])


def test_stacked_clouds_and_per_frame_counts():
    rng = np.random.default_rng(9)
    motions = random_motions(rng, n=3, T=4)
    clouds = rng.uniform(-1, 1, (3, 5000, 3))
    m = NonCollisionRatio()
    counts = m.per_frame_counts(torch.tensor(motions), torch.tensor(clouds))  # (B, N, 3) stack
    for i in range(3):
        np.testing.assert_array_equal(counts[:, i], dense_reference_counts(motions[i], clouds[i], GTA19.bones, RADII))
    with pytest.raises(ValueError):  # GTA21 motions against GTA19 bones
        m.update(np.zeros((1, 3, 21, 3)), [np.zeros((4, 3))])


def test_counts_dealt_out_go_through_update():
    """update_counts must count as an update: no "compute before update" warning, and a cached
    compute() is dropped (before, a second compute() returned the first one's stale ratios)."""
    import warnings

    rng = np.random.default_rng(2)
    motions = random_motions(rng, n=4, T=5)
    cloud = rng.uniform(-1, 1, (8000, 3))
    m = NonCollisionRatio()
    counts = m.per_frame_counts(motions, cloud)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m.update_counts(counts[:, :2])
        first = m.compute()
    m.update_counts(counts[:, 2:])
    assert first["num_motions"] == 2 and m.compute()["num_motions"] == 4
    ref = NonCollisionRatio()
    ref.update(motions, cloud)
    assert torch.equal(m.compute()["table"], ref.compute()["table"])
    with pytest.raises(ValueError, match="counts="):
        NonCollisionRatio().update(motions)
