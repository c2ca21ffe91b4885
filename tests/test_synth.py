"""The synthetic benchmark's guarantees, checked against the stored exact geometry."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sgm.data import load_sequence
from sgm.data.format import ACTIONS, BOX_CLASSES
from sgm.data.io import read_index
from sgm.data.summary import data_fingerprint
from sgm.data.synth.build import SynthConfig, build_synth
from sgm.data.synth.motion import MotionSettings, generate_motion
from sgm.data.synth.scenes import generate_scene, generate_views
from sgm.geometry import project
from sgm.skeleton import GTA19


def _sequences(root):
    index = read_index(root)
    return [load_sequence(Path(root) / e["file"]) for e in index["sequences"]]


def segment_box_distance(a, b, box, iters=60):
    """Exact min distance between segments a->b (..., 3) and an AABB.

    The distance from a point moving linearly to a convex set is convex in the segment
    parameter, so a ternary search finds its minimum (independent of the generator's check).
    """
    lo, hi = np.zeros(a.shape[:-1]), np.ones(a.shape[:-1])

    def dist(s):
        p = a + s[..., None] * (b - a)
        d = np.maximum(np.maximum(box[:3] - p, p - box[3:]), 0.0)
        return np.linalg.norm(d, axis=-1)

    for _ in range(iters):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = dist(m1) < dist(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    return np.minimum.reduce([dist(lo), dist(np.zeros_like(lo)), dist(np.ones_like(lo))])


def test_no_bone_cylinder_enters_furniture_or_walls(tiny_synth):
    r = 0.045
    bones = GTA19.bones
    for seq in _sequences(tiny_synth):
        j = seq.joints_world.astype(np.float64)
        a, b = j[:, bones[:, 0]], j[:, bones[:, 1]]
        for box in seq.geometry.boxes:
            assert segment_box_distance(a, b, box).min() >= r, seq.name
        lx, ly, _ = seq.geometry.room_size
        assert j[..., 0].min() >= r and j[..., 1].min() >= r, seq.name
        assert j[..., 0].max() <= lx - r and j[..., 1].max() <= ly - r, seq.name
        assert j[..., 2].min() >= -0.02, f"{seq.name}: a joint is below the floor"


def test_segment_box_distance_detects_penetration():
    box = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    a = np.array([[-1.0, 0.5, 0.5], [-1.0, 0.5, 1.1], [2.0, 2.0, 2.0]])
    b = np.array([[2.0, 0.5, 0.5], [2.0, 0.5, 1.1], [3.0, 3.0, 3.0]])
    np.testing.assert_allclose(segment_box_distance(a, b, box), [0.0, 0.1, np.sqrt(3)], atol=1e-9)


def test_start_in_view_bone_lengths_constant_speeds_in_range(tiny_synth):
    for seq in _sequences(tiny_synth):
        cam = seq.joints_cam()
        root = cam[0, GTA19.root]
        assert root[2] > 0
        u, v = project(seq.intrinsics, root)
        h, w = seq.image_size
        assert 0 <= u < w and 0 <= v < h, seq.name
        lengths = GTA19.bone_lengths(seq.joints_world)
        assert np.ptp(lengths, axis=0).max() < 1e-4, seq.name
        speed = np.linalg.norm(np.diff(seq.joints_world[:, GTA19.root, :2], axis=0), axis=1) * seq.fps
        assert speed.max() <= 1.6 + 1e-3, seq.name
        assert all(0.6 <= c <= 1.6 for c in seq.meta["cruise_speeds"])
        assert 0.9 <= seq.meta["scale"] <= 1.1


def test_depth_matches_independent_ray_cast(tiny_synth):
    rng = np.random.default_rng(1)
    for seq in _sequences(tiny_synth)[:4]:
        g, K = seq.geometry, seq.intrinsics
        R, t = seq.world2cam[:3, :3], seq.world2cam[:3, 3]
        centre = -R.T @ t
        np.testing.assert_allclose(centre, seq.camera.position, atol=1e-9)
        h, w = seq.image_size
        for _ in range(60):
            i, j = rng.integers(h), rng.integers(w)
            d = R.T @ np.array([(j + 0.5 - K[0, 2]) / K[0, 0], (i + 0.5 - K[1, 2]) / K[1, 1], 1.0])
            best = np.inf
            # walls, floor, ceiling: the room box seen from inside
            for ax in range(3):
                for plane in (0.0, g.room_size[ax]):
                    if abs(d[ax]) > 1e-12:
                        s = (plane - centre[ax]) / d[ax]
                        if s > 0:
                            best = min(best, s)
            for box in g.boxes:  # plain slab test per box
                tn, tf = -np.inf, np.inf
                for ax in range(3):
                    if abs(d[ax]) < 1e-12:
                        if not box[ax] <= centre[ax] <= box[ax + 3]:
                            tn = np.inf
                        continue
                    s0, s1 = sorted(((box[ax] - centre[ax]) / d[ax], (box[ax + 3] - centre[ax]) / d[ax]))
                    tn, tf = max(tn, s0), min(tf, s1)
                if tn <= tf and tn > 0:
                    best = min(best, tn)
            assert abs(seq.depth[0, i, j] - best) <= 1e-5 * best, (seq.name, i, j)


def test_splits_follow_the_protocol(tiny_synth):
    seqs = _sequences(tiny_synth)
    by = {}
    for s in seqs:
        by.setdefault(s.split, []).append(s)
    assert set(by) == {"train", "val", "test", "test_view"}
    train_scenes = {s.scene_id for s in by["train"]}
    assert not train_scenes & {s.scene_id for s in by["test"]}, "test scenes must be unseen"
    assert {s.scene_id for s in by["test_view"]} <= train_scenes, "test_view: seen scenes"
    train_cams = {(s.scene_id, tuple(np.round(s.camera.position, 6))) for s in by["train"]}
    for s in by["test_view"]:
        assert (s.scene_id, tuple(np.round(s.camera.position, 6))) not in train_cams, "new camera view"


def test_same_seed_same_bytes_and_seed_matters(tmp_path):
    cfg = SynthConfig(scenes=2, train_scenes=1, views=2, train_seqs_per_view=1, val_seqs_per_view=0,
                      test_seqs_per_view=1, test_view_seqs=1, height=45, width=80, legs=(1, 2))

    def digest(root):
        files = sorted(Path(root).rglob("*.npz")) + [Path(root) / "index.json", Path(root) / "stats.json"]
        return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files}

    build_synth(tmp_path / "a", config=cfg, seed=3, workers=1, progress=False, summary=False)
    build_synth(tmp_path / "b", config=cfg, seed=3, workers=2, progress=False, summary=False)
    build_synth(tmp_path / "c", config=cfg, seed=4, workers=1, progress=False, summary=False)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    da, dc = digest(tmp_path / "a"), digest(tmp_path / "c")
    assert any(da[k] != dc.get(k) for k in da if k.endswith(".npz"))
    # the fingerprint summary.json and sgm-eval record: equal for equal bytes, and moved by one byte
    fa = data_fingerprint(tmp_path / "a")
    assert fa == data_fingerprint(tmp_path / "b") != data_fingerprint(tmp_path / "c")
    seq = sorted((tmp_path / "b").rglob("*.npz"))[-1]
    raw = bytearray(seq.read_bytes())
    raw[-1] ^= 1
    seq.write_bytes(bytes(raw))
    assert data_fingerprint(tmp_path / "b") != fa


def test_scenes_have_non_overlapping_furniture_and_seats():
    rng = np.random.default_rng(5)
    for _ in range(5):
        scene = generate_scene(rng)
        g = scene.geometry
        assert (g.boxes[:, :3] >= -1e-9).all() and (g.boxes[:, 3:] <= g.room_size + 1e-9).all()
        n = len(g.boxes)
        for i in range(n):
            for k in range(i + 1, n):
                a, b = g.boxes[i], g.boxes[k]
                overlap = np.minimum(a[3:], b[3:]) - np.maximum(a[:3], b[:3])
                assert (overlap <= 1e-9).any(), "boxes overlap"
        for seat in scene.seats:
            assert BOX_CLASSES[g.box_class[seat.box]] in ("chair_seat", "sofa_seat")
        assert scene.free.sum() > 0


def _scene_with_usable_seat(seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(50):
        scene = generate_scene(rng)
        if scene.seats:
            views = generate_views(rng, scene, 1, 90, 160)
            return scene, views[0], rng
    raise AssertionError("no scene with a seat")


def test_sitting_on_a_seat():
    for seed in range(6):
        scene, view, rng = _scene_with_usable_seat(seed)
        try:
            joints, actions, info = generate_motion(scene, view, rng,
                                                    MotionSettings(legs=(1, 1), p_goal=(0.0, 1.0, 0.0)))
        except RuntimeError:
            continue
        if "seat" not in info["legs"]:
            continue
        sit = actions == ACTIONS.index("sit")
        assert sit.any()
        pelvis = joints[sit, GTA19.root]
        seats = [s for s in scene.seats]
        boxes = scene.geometry.boxes
        on_seat = [((boxes[s.box][0] <= pelvis[:, 0]) & (pelvis[:, 0] <= boxes[s.box][3]) &
                    (boxes[s.box][1] <= pelvis[:, 1]) & (pelvis[:, 1] <= boxes[s.box][4])).all() for s in seats]
        assert any(on_seat), "the seated pelvis lies over a seat"
        seat = seats[int(np.argmax(on_seat))]
        hips = joints[sit][:, [GTA19.index("left_hip"), GTA19.index("right_hip")], 2]
        assert (hips > seat.height + 0.045).all() and (hips < seat.height + 0.25).all()
        # sit_down precedes sit, stand_up follows it
        codes = [ACTIONS[a] for a in actions]
        first = codes.index("sit")
        assert codes[first - 1] == "sit_down" and "stand_up" in codes[first:]
        return
    pytest.fail("no seated motion could be generated in 6 scenes")


def test_gait_plants_the_stance_foot():
    """While walking at speed, each foot stops (stance) once per cycle: its minimum speed over
    a cycle is far below the body's."""
    scene, view, rng = _scene_with_usable_seat(1)
    joints, actions, _ = generate_motion(scene, view, rng, MotionSettings(legs=(2, 2), p_goal=(1.0, 0.0, 0.0)))
    fps = 30.0
    root_v = np.linalg.norm(np.diff(joints[:, GTA19.root, :2], axis=0), axis=1) * fps
    foot_v = np.linalg.norm(np.diff(joints[:, GTA19.index("left_ankle"), :2], axis=0), axis=1) * fps
    fast = np.nonzero(root_v > 0.8)[0]
    assert len(fast) > 30
    ratios = []
    for start in range(fast[0], fast[-1] - 30, 30):
        seg = slice(start, start + 30)
        if (root_v[seg] > 0.8).all():
            ratios.append(foot_v[seg].min() / root_v[seg].mean())
    assert ratios and np.median(ratios) < 0.35
    # and the swing foot moves faster than the body
    assert foot_v[fast].max() > 1.5 * root_v[fast].mean()


def test_summary_and_contact_sheet(tiny_synth):
    summary = json.loads((tiny_synth / "summary.json").read_text())
    assert set(summary["splits"]) == {"train", "val", "test", "test_view"}
    tr = summary["splits"]["train"]
    assert tr["windows"] > 100 and tr["sequences"] == 4
    assert 0.2 < tr["walking_speed_m_s"]["p50"] < 1.6
    png = (tiny_synth / "contact_sheet.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    stats = json.loads((tiny_synth / "stats.json").read_text())
    assert stats["split"] == "train" and stats["num_windows"] == tr["windows"]


def test_a_motion_too_close_to_a_wall_is_rejected(monkeypatch):
    """generate_motion retries a motion whose bones come within BONE_MARGIN of a wall (the tiny
    preset's motions never come near one, so this is checked with a motion moved there)."""
    import dataclasses

    import sgm.data.synth.motion as motion
    from sgm.data.format import SceneGeometry
    from sgm.data.synth.checks import min_clearance

    rng = np.random.default_rng(3)
    scene = generate_scene(rng)
    view = generate_views(rng, scene, 1, 48, 64)[0]
    joints, actions, info = generate_motion(scene, view, rng, MotionSettings())
    joints = joints.astype(np.float64)
    # the room without furniture, so that only the walls can reject a motion
    g = scene.geometry
    empty = dataclasses.replace(scene, geometry=SceneGeometry(g.room_size, np.zeros((0, 6)), np.zeros(0, np.int16)))
    near = joints.copy()
    near[..., 0] += 0.02 - near[..., 0].min()  # the lowest-x joint 2 cm from the wall x = 0
    c = min_clearance(near, empty.geometry)
    assert c["walls"] < motion.BONE_MARGIN and c["boxes"] == np.inf and c["lowest_joint_z"] > 0
    assert min_clearance(joints, empty.geometry)["walls"] >= motion.BONE_MARGIN
    tries = [(near, actions, dict(info)), (joints, actions, dict(info))]
    monkeypatch.setattr(motion, "_try_motion", lambda *a: tries.pop(0))
    got, _, got_info = generate_motion(empty, view, rng, MotionSettings())
    assert got_info["attempts"] == 2 and not tries
    np.testing.assert_allclose(got, joints, atol=1e-6)
