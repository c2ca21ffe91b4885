"""WindowDataset, stats and SceneMotionDataModule on a small hand-made processed root."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from seq_fixture import build_fixture_root, default_sequences, line_motion, make_sequence, write_root
from sgm.data.datamodule import EmptySplitError, SceneMotionDataModule, WindowDataset, collate_windows
from sgm.data.format import load_sequence
from sgm.data.stats import STATS_NAME, compute_stats, load_stats, save_stats
from sgm.data.windows import WindowSpec, build_window_index, extract_window
from sgm.geometry import depth_to_points
from sgm.skeleton import GTA19

SPEC = WindowSpec(length=17, step=4, crop_px=None, crop_size=32)
DM_KW = dict(window_length=17, window_step=4, crop_size=32)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return build_fixture_root(tmp_path_factory.mktemp("processed"))


def _fresh_root(tmp_path):
    return build_fixture_root(tmp_path / "processed")


# ---- stats -------------------------------------------------------------------------------------
def test_stats_equal_direct_numpy(tmp_path):
    root = _fresh_root(tmp_path)
    stats = compute_stats(root, SPEC)
    train = [s for s in default_sequences() if s.split == "train"]
    index, skipped = build_window_index(train, SPEC)
    vel, poses, speed = [], [], []
    for i, s in index:
        w = extract_window(train[i], s, SPEC)
        t = w["traj"].astype(np.float64)
        vel.append(np.diff(t, axis=0))
        poses.append(w["poses"].astype(np.float64))
        speed.append(np.linalg.norm(np.diff(t, axis=0), axis=-1) * 30.0)
    vel, poses, speed = np.concatenate(vel), np.concatenate(poses), np.concatenate(speed)
    assert stats["num_windows"] == len(index) and stats["num_sequences"] == 3
    assert stats["num_frames"] == len(index) * 17 and stats["skipped"] == skipped
    assert stats["window"] == {"length": 17, "step": 4} and stats["joint_set"] == "GTA19" and stats["fps"] == 30.0
    np.testing.assert_allclose(stats["velocity_mean"], vel.mean(0), atol=1e-6)
    np.testing.assert_allclose(stats["velocity_std"], vel.std(0), atol=1e-6)
    np.testing.assert_allclose(stats["pose_mean"], poses.mean(0), atol=1e-6)
    np.testing.assert_allclose(stats["pose_std"], poses.std(0), atol=1e-6)
    np.testing.assert_allclose(stats["speed_mean"], speed.mean(), rtol=1e-5)
    np.testing.assert_allclose(stats["speed_std"], speed.std(), rtol=1e-5)
    np.testing.assert_allclose(stats["bone_lengths"], GTA19.bone_lengths(poses).mean(0), atol=1e-6)
    assert stats["pose_mean"].shape == (19, 3) and np.all(stats["pose_std"][GTA19.root] == 0)
    assert stats["speed_mean"] > 0.1
    # same numbers from already loaded sequences (with images)
    again = compute_stats(None, SPEC, sequences=train)
    np.testing.assert_allclose(again["pose_std"], stats["pose_std"], atol=1e-12)
    # save / load round trip, atomic (no temp files left)
    save_stats(root, stats)
    assert sorted(p.name for p in root.iterdir() if p.name.startswith(".")) == []
    loaded = load_stats(root)
    for k in ("velocity_mean", "velocity_std", "pose_mean", "pose_std", "bone_lengths"):
        np.testing.assert_array_equal(loaded[k], stats[k])
    assert loaded["bones"].shape == (18, 2) and loaded["num_windows"] == stats["num_windows"]


# ---- dataset ---------------------------------------------------------------------------------
def test_dataset_items_and_scene_codes(root):
    ds = WindowDataset(root, "train", SPEC)
    assert ds.joint_set == "GTA19" and ds.num_joints == 19
    assert ds.scene_names == ("roomA", "roomB", "roomC")
    item = ds[0]
    assert item["rgb"].shape == (3, 32, 32) and item["rgb"].dtype == torch.float32
    assert item["scene_id"].dtype == torch.int64
    for i in range(len(ds)):
        s, _ = ds.window(i)
        assert ds.scene_name(i) == ds.sequences[s].scene_id
    codes = {ds.scene_name(i): int(ds[i]["scene_id"]) for i in range(0, len(ds), 7)}
    assert codes == {"roomA": 0, "roomB": 1}
    test = WindowDataset(root, "test", SPEC)
    assert int(test[0]["scene_id"]) == 2 and test.scene_name(0) == "roomC"
    # static-image sequences keep their single image
    assert ds.sequences[0].static_image and ds.sequences[0].rgb.shape[0] == 1


def test_scene_points_mask_person(root):
    ds = WindowDataset(root, "train", SPEC)
    for i in (0, len(ds) - 1):
        s, t = ds.window(i)
        seq = ds.sequences[s]
        img = seq.image_index(t)
        depth, mask = seq.depth[img], seq.person_mask[img]
        assert mask.sum() > 10
        pts = ds.scene_points(i)
        assert pts.dtype == np.float32 and pts.shape == (int(((depth > 0) & ~mask).sum()), 3)
        np.testing.assert_array_equal(pts, depth_to_points(depth, seq.intrinsics, mask))
        person = depth_to_points(np.where(mask, depth, 0), seq.intrinsics)
        hit = (np.abs(pts[:, None] - person[None]).max(-1) < 1e-6).any(1)
        assert not hit.any()
        # stride keeps exact pixel centres: a subset of the full cloud
        sub = ds.scene_points(i, stride=2)
        assert 0 < len(sub) < len(pts)
        d = np.abs(sub[:, None] - pts[None]).max(-1).min(1)
        assert d.max() < 1e-5


def test_missing_root_error(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError) as e:
        WindowDataset(missing, "train", SPEC)
    assert str(missing) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(FileNotFoundError, match="nope"):
        SceneMotionDataModule(missing, **DM_KW).setup("fit")


def test_empty_split_error(tmp_path):
    seqs = [make_sequence("ok", line_motion(40), split="train"),
            make_sequence("behind", line_motion(40, (-3.0, 0.0), (-2.0, 0.5)), split="val")]
    root = write_root(tmp_path / "p", seqs)
    with pytest.raises(EmptySplitError) as e:
        WindowDataset(root, "val", SPEC)
    msg = str(e.value)
    assert str(root) in msg and "'val'" in msg and "behind_camera=" in msg and "\n" not in msg
    with pytest.raises(EmptySplitError, match="'test'.*no sequences"):
        WindowDataset(root, "test", SPEC)


# ---- datamodule ------------------------------------------------------------------------------
def test_datamodule_batches(tmp_path, caplog):
    root = _fresh_root(tmp_path)
    dm = SceneMotionDataModule(root, batch_size=4, seed=0, **DM_KW)
    assert dm.joint_set == "GTA19" and dm.num_joints == 19 and dm.fps == 30.0  # before setup
    with caplog.at_level(logging.INFO, logger="sgm.data.datamodule"):
        dm.setup()
    assert (root / STATS_NAME).is_file() and json.loads((root / STATS_NAME).read_text())["num_windows"] > 0
    assert dm.stats["num_windows"] == len(dm.train_set)
    assert "test_view" in caplog.text and dm.test_split_names == ["test"]
    batches = list(dm.train_dataloader())
    assert len(batches) == len(dm.train_set) // 4
    b = batches[0]
    shapes = {"rgb": (4, 3, 32, 32), "depth": (4, 1, 32, 32), "intrinsics": (4, 3, 3), "start_root": (4, 3),
              "init_pose": (4, 19, 3), "traj": (4, 17, 3), "poses": (4, 17, 19, 3), "seq_idx": (4,),
              "start": (4,), "scene_id": (4,), "index": (4,), "crop_origin": (4, 2), "full_intrinsics": (4, 3, 3),
              "floor": (4, 4), "ground": (4, 3, 3)}
    assert set(b) == set(shapes)
    for k, shape in shapes.items():
        assert tuple(b[k].shape) == shape, k
        assert b[k].dtype == (torch.int64 if k in ("seq_idx", "start", "scene_id", "index", "crop_origin")
                              else torch.float32), k
    assert torch.all(b["traj"][:, 0] == 0) and torch.all(b["poses"][:, :, GTA19.root] == 0)
    assert 0 <= b["rgb"].min() and b["rgb"].max() <= 1
    val = list(dm.val_dataloader())
    assert sum(len(x["start"]) for x in val) == len(dm.val_set)
    tests = dm.test_dataloader()
    assert len(tests) == 1 and sum(len(x["start"]) for x in tests[0]) == len(dm.test_sets["test"])
    # a second DataModule loads the saved stats instead of recomputing
    dm2 = SceneMotionDataModule(root, batch_size=4, **DM_KW)
    dm2.setup("fit")
    np.testing.assert_array_equal(dm2.stats["pose_std"], dm.stats["pose_std"])


def _order(dm, epochs=1, first_epoch=0):
    loader = dm.train_dataloader()
    out = []
    for e in range(first_epoch, first_epoch + epochs):
        loader.sampler.set_epoch(e)  # as Lightning does at every epoch start
        out.append(torch.cat([b["index"] for b in loader]).tolist())
    return out


def test_seeded_shuffle_is_deterministic(root):
    def make(seed):
        dm = SceneMotionDataModule(root, batch_size=4, seed=seed, **DM_KW)
        dm.setup("fit")
        return dm
    a, b, c = make(3), make(3), make(4)
    oa, ob, oc = _order(a, 2), _order(b, 2), _order(c, 1)
    assert oa == ob
    assert oa[0] != oa[1] and oa[0] != oc[0]
    assert oa[0] != sorted(oa[0])
    # the order is a function of (seed, epoch) only: a fresh loader at epoch 1 (a resumed run)
    # sees what the continuing one saw
    assert _order(make(3), 1, first_epoch=1)[0] == oa[1]


def test_stats_for_other_windows_recomputed_in_memory(tmp_path):
    root = _fresh_root(tmp_path)
    save_stats(root, compute_stats(root, WindowSpec(9, 2)))
    before = (root / STATS_NAME).read_text()
    dm = SceneMotionDataModule(root, batch_size=4, **DM_KW)
    dm.setup("fit")
    assert dm.stats["window"] == {"length": 17, "step": 4}
    assert (root / STATS_NAME).read_text() == before


def test_worker_loader(root):
    dm = SceneMotionDataModule(root, batch_size=8, num_workers=1, seed=0, **DM_KW)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert b["poses"].shape == (8, 17, 19, 3)
    seq = load_sequence(root / "sequences" / "train_line.npz")
    assert seq.rgb.shape[0] == 1


def test_collate_matches_default(root):
    ds = WindowDataset(root, "val", SPEC)
    items = [ds[i] for i in range(5)]
    a, b = collate_windows(items), default_collate(items)
    assert set(a) == set(b)
    for k in a:  # NaN floors (a root without scene geometry) compare equal as NaN
        assert a[k].dtype == b[k].dtype and torch.equal(a[k].nan_to_num(7.0), b[k].nan_to_num(7.0)), k


def test_val_loader_is_one_fixed_shuffle(root):
    dm = SceneMotionDataModule(root, batch_size=2, seed=0, **DM_KW)
    dm.setup("fit")
    loader = dm.val_dataloader()
    first = torch.cat([b["index"] for b in loader]).tolist()
    loader.sampler.set_epoch(5)  # Lightning calls this every epoch; validation must not change
    again = torch.cat([b["index"] for b in loader]).tolist()
    assert first == again and sorted(first) == list(range(len(dm.val_set)))
    if len(first) > 3:
        assert first != sorted(first)


def test_the_data_root_is_opened_once(tiny_synth, monkeypatch):
    """Training, validation and test datasets share one opened root: index.json is read once
    (not once per dataset, statistics and reference as before the DataRoot)."""
    import sgm.data.root as root_mod

    calls = []
    real = root_mod.read_index
    monkeypatch.setattr(root_mod, "read_index", lambda p: calls.append(p) or real(p))
    dm = SceneMotionDataModule(tiny_synth, batch_size=4, seed=0, **DM_KW)
    dm.setup(None)
    assert dm.train_set is not None and dm.val_set is not None and dm.test_sets
    assert len(calls) == 1, calls
    assert {type(ds.data) for ds in (dm.train_set, dm.val_set, *dm.test_sets.values())} == {root_mod.DataRoot}


def test_flip_adds_the_mirror_image_of_every_training_window(tiny_synth):
    """Mirrored windows: the image flipped, x -> -x, left and right joints swapped, and the
    projection of every joint into the flipped crop lands where the original's mirror does."""
    from sgm.geometry import project
    from sgm.skeleton import GTA19

    plain = WindowDataset(tiny_synth, "train", WindowSpec(17, 4, None, 32))
    ds = WindowDataset(tiny_synth, "train", WindowSpec(17, 4, None, 32), flip=True)
    n = len(plain)
    assert len(ds) == 2 * n and ds.window(n + 3) == ds.window(3)
    a, b = ds[3], ds[n + 3]
    for k in ("rgb", "poses", "traj", "start_root", "intrinsics"):
        torch.testing.assert_close(a[k], plain[3][k])
    torch.testing.assert_close(b["rgb"], a["rgb"].flip(-1))
    torch.testing.assert_close(b["depth"], a["depth"].flip(-1))
    la, ra = GTA19.index("left_ankle"), GTA19.index("right_ankle")
    torch.testing.assert_close(b["poses"][:, la, 0], -a["poses"][:, ra, 0])
    torch.testing.assert_close(b["poses"][:, la, 1:], a["poses"][:, ra, 1:])
    torch.testing.assert_close(b["start_root"], a["start_root"] * torch.tensor([-1.0, 1.0, 1.0]))
    S = a["rgb"].shape[-1]
    ua = project(a["intrinsics"].numpy(), a["poses"][0].numpy() + a["start_root"].numpy())
    ub = project(b["intrinsics"].numpy(), b["poses"][0].numpy() + b["start_root"].numpy())
    sw = [GTA19.names.index(n.replace("left_", "R").replace("right_", "left_").replace("R", "right_"))
          if n.startswith(("left_", "right_")) else i for i, n in enumerate(GTA19.names)]
    np.testing.assert_allclose(ub[:, 0], S - ua[sw, 0], atol=1e-3)
    np.testing.assert_allclose(ub[:, 1], ua[sw, 1], atol=1e-3)
    # twice mirrored is the original
    from sgm.data.datamodule import mirror_window

    w = {k: v.numpy() for k, v in a.items() if k not in ("scene_id", "index")}
    width = ds.sequences[ds.window(3)[0]].rgb.shape[2]
    back = mirror_window(mirror_window(w, "GTA19", width), "GTA19", width)
    for k, v in w.items():
        np.testing.assert_allclose(back[k], v, atol=1e-6)
