"""GTA-IM as the official tools write it: per-frame intrinsics, realtimeinfo forms, scene ids,
the paper's split file and the 5 fps release."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gta_fixture import make_gta_im_sequence
from sgm.data import load_sequence
from sgm.data.gta_im import convert_gta_im, split_from_file

HEIGHT = 36
REPO = Path(__file__).resolve().parents[1]
PAPER_SPLIT = REPO / "splits" / "gta_im_paper.yaml"


def _convert(tmp_path, **kw):
    return convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False, **kw)


def _seq(tmp_path, name):
    return load_sequence(tmp_path / "out" / "sequences" / f"{name}.npz")


def test_fixture_writes_what_gen_npz_writes(tmp_path):
    # gen_npz.py: np.savez of five float64 arrays, one entry per frame, intrinsics included
    # (it appends one K per frame); world2cam_trans are row-vector: X_cam_h = X_world_h @ M.
    fix = make_gta_im_sequence(tmp_path / "raw", "s")
    T = 80
    with np.load(fix.path / "info_frames.npz") as z:
        a = {k: z[k] for k in z.files}
    assert set(a) == {"joints_2d", "joints_3d_cam", "joints_3d_world", "world2cam_trans", "intrinsics"}
    shapes = {"joints_2d": (T, 21, 2), "joints_3d_cam": (T, 21, 3), "joints_3d_world": (T, 21, 3),
              "world2cam_trans": (T, 4, 4), "intrinsics": (T, 3, 3)}
    assert {k: v.shape for k, v in a.items()} == shapes
    assert all(v.dtype == np.float64 for v in a.values())
    jh = np.concatenate([a["joints_3d_world"], np.ones((T, 21, 1))], axis=-1)
    cam = np.einsum("tkj,tji->tki", jh, a["world2cam_trans"])
    np.testing.assert_allclose(cam[..., :3], a["joints_3d_cam"], atol=1e-12)
    np.testing.assert_allclose(a["world2cam_trans"][:, :3, 3], 0.0)  # row-vector: last row holds t
    uvz = np.einsum("tij,tkj->tki", a["intrinsics"], a["joints_3d_cam"])
    np.testing.assert_allclose(uvz[..., :2] / uvz[..., 2:], a["joints_2d"], atol=1e-9)
    # The visualiser reads intrinsics[f_id, 0, 0] as the focal length.
    assert a["intrinsics"][7, 0, 0] == pytest.approx(108 / (2 * math.tan(math.radians(25))))


def test_per_frame_and_single_intrinsics_give_the_same_sequence(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "per-frame")
    make_gta_im_sequence(tmp_path / "raw", "single", intrinsics="single")
    s = _convert(tmp_path)
    assert s["converted"] == 2 and s["skipped"] == 0
    a, b = _seq(tmp_path, "per-frame"), _seq(tmp_path, "single")
    assert a.intrinsics.shape == (3, 3)
    np.testing.assert_array_equal(a.intrinsics, b.intrinsics)
    np.testing.assert_array_equal(a.depth, b.depth)


def test_zooming_sequence_is_refused_with_a_reason(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "ok")
    make_gta_im_sequence(tmp_path / "raw", "zoom", intrinsics="zoom", seed=2)
    s = _convert(tmp_path)
    assert s["sequences"] == ["ok"]
    reason = s["skip_reasons"]["zoom"]
    assert "intrinsics" in reason and "zoom" in reason and "\n" not in reason


def test_intrinsics_with_wrong_frame_count_is_refused(tmp_path):
    fix = make_gta_im_sequence(tmp_path / "raw", "ok")
    bad = make_gta_im_sequence(tmp_path / "raw", "bad", seed=2)
    z = dict(np.load(bad.path / "info_frames.npz"))
    z["intrinsics"] = z["intrinsics"][:-1]
    np.savez(bad.path / "info_frames.npz", **z)
    s = _convert(tmp_path)
    assert s["sequences"] == [fix.path.name] and "(79, 3, 3)" in s["skip_reasons"]["bad"]


@pytest.mark.parametrize("form", ["no_setting", "list", "none"])
def test_realtimeinfo_without_room_takes_the_user_mapping(tmp_path, form):
    make_gta_im_sequence(tmp_path / "raw", "a", realtime=form)
    make_gta_im_sequence(tmp_path / "raw", "b", room=3, seed=1)  # room 3 -> r003
    mapping = tmp_path / "scenes.json"
    mapping.write_text(json.dumps({"a": 12}))
    s = _convert(tmp_path, scenes=mapping)
    assert s["converted"] == 2 and s["scenes"] == ["r003", "r012"]
    assert _seq(tmp_path, "a").scene_id == "r012" and _seq(tmp_path, "a").meta["scene_from"] == "mapping"
    assert _seq(tmp_path, "b").meta["scene_from"] == "realtimeinfo"


def test_mapping_in_yaml_overrides_the_room(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "a", room=3)
    (tmp_path / "scenes.yaml").write_text("a: kitchen\n")
    _convert(tmp_path, scenes=tmp_path / "scenes.yaml")
    assert _seq(tmp_path, "a").scene_id == "kitchen"


def test_missing_scene_ids_stop_with_one_line_listing_them(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "has-room")
    make_gta_im_sequence(tmp_path / "raw", "no-room-1", realtime="list", seed=1)
    make_gta_im_sequence(tmp_path / "raw", "no-room-2", realtime="no_setting", seed=2)
    with pytest.raises(ValueError) as e:
        _convert(tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and "no scene id for 2" in msg and "gta_im.scenes" in msg
    assert "no-room-1" in msg and "no-room-2" in msg and "has-room" not in msg
    assert not (tmp_path / "out").exists()


def test_unknown_realtimeinfo_form_skips_the_sequence(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "ok")
    bad = make_gta_im_sequence(tmp_path / "raw", "bad", seed=1)
    import pickle

    (bad.path / "realtimeinfo.gz").write_bytes(pickle.dumps({"setting": {"room": 1}}))  # no 'frames'
    s = _convert(tmp_path)
    assert s["sequences"] == ["ok"] and "'frames'" in s["skip_reasons"]["bad"]


# ---- the paper's split file ---------------------------------------------------------------------
def test_committed_paper_split_follows_the_protocol():
    # 7 rooms: 6 train (2 of them also give test views), 1 exclusive test room.
    names = {f"2020-06-0{i}-{r}": r for r in ("r001", "r002", "r003", "r006", "r010", "r011", "r013")
             for i in range(1, 5)}
    splits = split_from_file(PAPER_SPLIT, names)
    scene = {n: names[n] for n in names}
    by = {k: sorted({scene[n] for n in v}) for k, v in splits.items()}
    assert by["test"] == ["r013"] and len(by["train"]) == 6 and "r013" not in by["train"]
    assert by["test_view"] == ["r003", "r010"] and set(by["test_view"]) <= set(by["train"])
    # Half of each seen test room's sequences (the later captures) are held out.
    assert sorted(splits["test_view"]) == sorted(f"2020-06-0{i}-{r}" for r in ("r003", "r010") for i in (3, 4))
    assert len(splits["test"]) == 4 and len(splits["train"]) == 6 * 4 - 4


def test_split_file_drives_the_conversion(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "2020-06-01-a", room=3)
    make_gta_im_sequence(tmp_path / "raw", "2020-06-02-b", room=3, seed=1)
    make_gta_im_sequence(tmp_path / "raw", "2020-06-03-c", room=13, seed=2)
    s = _convert(tmp_path, split_file=PAPER_SPLIT)
    assert s["splits"] == {"train": 1, "test_view": 1, "test": 1}
    assert _seq(tmp_path, "2020-06-02-b").split == "test_view" and _seq(tmp_path, "2020-06-03-c").split == "test"
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["info"]["split_file"] == str(PAPER_SPLIT)


def test_split_file_refuses_unplaced_scenes_and_bad_files(tmp_path):
    with pytest.raises(ValueError, match=r"not place: x \(r099\)"):
        split_from_file(PAPER_SPLIT, {"x": "r099", "y": "r001"})
    bad = tmp_path / "bad.yaml"
    bad.write_text("train_scenes: [r001]\ntest_scenes: [r001]\n")
    with pytest.raises(ValueError, match="both train_scenes and test_scenes"):
        split_from_file(bad, {"y": "r001"})
    bad.write_text("train_scenes: [r001]\ntest_view: {scenes: [r002]}\n")
    with pytest.raises(ValueError, match="not training scenes"):
        split_from_file(bad, {"y": "r001"})
    bad.write_text("train_scenes: [r001]\ntrian: 1\n")
    with pytest.raises(ValueError, match="unknown key"):
        split_from_file(bad, {"y": "r001"})
    make_gta_im_sequence(tmp_path / "raw", "a")
    with pytest.raises(ValueError, match="not both"):
        _convert(tmp_path, split_file=PAPER_SPLIT, splits={"test": ["r001"]})


# ---- frame rate ---------------------------------------------------------------------------------
def test_five_fps_release_is_refused(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", "a")
    with pytest.raises(ValueError, match=r"gta_im.fps=5: only the 30 fps release converts"):
        _convert(tmp_path, fps=5.0)
    # A 5 fps sequence read at 30 fps moves six times too fast: skipped, naming the release.
    fast = make_gta_im_sequence(tmp_path / "raw", "b", seed=1)
    z = dict(np.load(fast.path / "info_frames.npz"))
    z["joints_3d_world"][..., 0] += 0.2 * np.arange(80)[:, None]  # 6 m/s at 30 fps
    np.savez(fast.path / "info_frames.npz", **z)
    s = _convert(tmp_path)
    assert s["sequences"] == ["a"] and "5 fps release" in s["skip_reasons"]["b"]
