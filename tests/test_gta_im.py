"""GTA-IM adapter: depth decoding, geometry, masks, restricted unpickling, bad input, atomic output."""

from __future__ import annotations

import json
import os
import pickle
import warnings

import numpy as np
import pytest
from PIL import Image

from gta_fixture import PERSON_ID, code_to_rgb, make_gta_im_sequence
from sgm.data import load_sequence
from sgm.data import gta_im
from sgm.data.gta_im import (
    RestrictedUnpickler,
    UnsafePickleError,
    convert_gta_im,
    read_depthmap,
    safe_load_pickle,
)
from sgm.geometry import project
from sgm.skeleton import GTA21_TO_GTA19

NAME = "2020-06-10-21-47-45"
HEIGHT = 36  # 192x108 fixture -> 64x36: factor 1/3, so nearest sampling reads source pixel 3i+1


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    root = tmp_path_factory.mktemp("gta")
    fix = make_gta_im_sequence(root / "raw", NAME)
    fix2 = make_gta_im_sequence(root / "raw", "2020-06-11-10-00-00", room=7, seed=3, image_frames="all")
    summary = convert_gta_im(root / "raw", root / "out", height=HEIGHT, progress=False,
                             splits={"test": [7]})
    return root, fix, fix2, summary, load_sequence(root / "out" / "sequences" / f"{NAME}.npz")


def _no_tmp_left(parent):
    return [p.name for p in parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


# ---- depth ---------------------------------------------------------------------------------------
def test_read_depthmap_matches_known_depth(converted):
    _, fix, _, _, _ = converted
    for frame in (0, 5):  # far clip 800 on even frames, 1000 on odd ones
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # v == 0 pixels must not warn (division by zero)
            d = read_depthmap(fix.path / f"{frame:05d}.png", fix.near[frame], fix.far[frame])
        assert d.dtype == np.float32 and d.shape == fix.size
        true, target, code = fix.depth_true[frame], fix.depth_target[frame], fix.depth_code[frame]
        assert np.all(d[code == 0] == 0) and (code == 0).sum() == 3
        ok = code > 0
        # Exact decoding of the stored code (float32 rounding only).
        assert np.max(np.abs(d[ok] - true[ok]) / true[ok]) < 1e-6
        # Against the continuous depth the encoder aimed at: within half a quantisation step
        # (relative 0.5 / v) of GTA-IM's format; about 1 mm or better at 5 m.
        rel = np.abs(d[ok] - target[ok]) / target[ok]
        assert np.all(rel <= 0.5 / code[ok] + 1e-6)
        patch = d[:27, :48][code[:27, :48] > 0]
        assert np.max(np.abs(patch - 5.0)) < 1.5e-3


def test_read_depthmap_channel_order(tmp_path):
    # R is the high byte: (R, G, B) = (0, 1, 2) -> v = 258; (1, 0, 0) -> v = 65536.
    img = np.array([[[0, 1, 2], [1, 0, 0]]], np.uint8)
    Image.fromarray(img).save(tmp_path / "d.png")
    d = read_depthmap(tmp_path / "d.png", 0.15, 800.0)
    for v, got in zip((258, 65536), d[0]):
        ndc = 50.0 / v
        assert got == pytest.approx(0.15 * 800 / (0.15 + ndc * 799.85), rel=1e-6)


# ---- geometry ------------------------------------------------------------------------------------
def test_joints_cam_match_fixture(converted):
    _, fix, _, _, seq = converted
    assert seq.joint_set == "GTA19" and seq.joints_world.dtype == np.float32
    assert seq.world2cam.shape == (80, 4, 4) and seq.world2cam.dtype == np.float64
    expect = fix.joints_cam[:, list(GTA21_TO_GTA19)]
    assert np.max(np.abs(seq.joints_cam() - expect)) < 1e-4


def test_downscaled_intrinsics_project_to_scaled_joints_2d(converted):
    _, fix, _, _, seq = converted
    assert seq.image_size == (36, 64)
    assert seq.rgb.shape == (4, 36, 64, 3) and seq.depth.shape == (4, 36, 64)
    uv = project(seq.intrinsics, seq.joints_cam().astype(np.float64))
    expect = fix.joints_2d[:, list(GTA21_TO_GTA19)] * (64 / 192)
    assert np.max(np.abs(uv - expect)) < 1e-3


def test_condition_frames_images_and_depth(converted):
    _, fix, fix2, _, seq = converted
    np.testing.assert_array_equal(seq.image_frames, [0, 5, 10, 15])  # starts with 65 frames after
    assert seq.fps == 30.0 and seq.scene_id == "r001" and seq.split == "train"
    assert seq.meta == {"source": "gta_im", "raw_sequence": NAME, "near_far": "pickle",
                        "scene_from": "realtimeinfo"}
    for k, f in enumerate(seq.image_frames):
        # Nearest at pixel centres, person pixels kept, decoded with that frame's clip planes.
        np.testing.assert_allclose(seq.depth[k], fix.depth_true[f][1::3, 1::3], rtol=1e-6)
        # Colour: R grows with u, G with v (RGB order kept), box-filtered.
        r_expect = (np.arange(64) * 3 + 1) * 255 / 191
        assert np.max(np.abs(seq.rgb[k, 18, :, 0].astype(float) - r_expect)) < 8
        g_expect = (np.arange(36) * 3 + 1) * 255 / 107
        assert np.max(np.abs(seq.rgb[k, :, 32, 1].astype(float) - g_expect)) < 8
        assert np.all(np.abs(seq.rgb[k, ..., 2].astype(int) - 60) < 8)
    seq2 = load_sequence(fix2.path.parent.parent / "out" / "sequences" / f"{fix2.path.name}.npz")
    np.testing.assert_array_equal(seq2.image_frames, [0, 5, 10, 15])


def test_person_mask(converted):
    _, fix, _, _, seq = converted
    assert seq.person_mask.dtype == np.bool_
    for k, f in enumerate(seq.image_frames):
        expect = fix.person_mask[f][1::3, 1::3]
        assert expect.any() and not expect.all()
        np.testing.assert_array_equal(seq.person_mask[k], expect)


def test_mask_empty_when_head_outside_image(tmp_path):
    fix = make_gta_im_sequence(tmp_path / "raw", NAME)
    z = dict(np.load(fix.path / "info_frames.npz"))
    z["joints_2d"][5, 0] = (-4.0, 50.0)
    z["joints_2d"][10, 0] = (np.nan, np.nan)
    np.savez(fix.path / "info_frames.npz", **z)
    convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{NAME}.npz")
    assert seq.person_mask[0].any() and seq.person_mask[3].any()
    assert not seq.person_mask[1].any() and not seq.person_mask[2].any()


# ---- restricted unpickler ------------------------------------------------------------------------
class _Evil:
    def __reduce__(self):
        return (os.system, ("echo",))


def test_unpickler_refuses_globals(tmp_path):
    p = tmp_path / "evil.pickle"
    p.write_bytes(pickle.dumps([{"cam_near_clip": 0.15}, _Evil()]))
    with pytest.raises(UnsafePickleError, match=r"system") as e:
        safe_load_pickle(p)
    assert str(p) in str(e.value) and ("posix.system" in str(e.value) or "nt.system" in str(e.value))
    assert issubclass(RestrictedUnpickler, pickle.Unpickler)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_unpickler_accepts_numpy_and_containers(tmp_path, protocol):
    obj = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.float64(2.5), "c": np.int32(3),
           "d": {1, 2}, "e": frozenset("x"), "f": (1, [2.0, "s"]), "g": np.dtype("<f4"), "h": 1 + 2j,
           "i": np.zeros(3, dtype=[("x", "<f8"), ("y", "<i4")]), "j": b"raw", "k": None}
    p = tmp_path / "ok.pickle"
    p.write_bytes(pickle.dumps(obj, protocol=protocol))
    got = safe_load_pickle(p)
    assert got.keys() == obj.keys()
    np.testing.assert_array_equal(got["a"], obj["a"])
    assert got["a"].dtype == np.float32 and got["b"] == 2.5 and got["d"] == {1, 2} and got["g"] == obj["g"]
    np.testing.assert_array_equal(got["i"], obj["i"])
    assert got["f"] == obj["f"] and got["h"] == obj["h"] and got["j"] == b"raw"


def test_poisoned_pickle_skips_sequence(tmp_path, caplog):
    make_gta_im_sequence(tmp_path / "raw", NAME)
    bad = make_gta_im_sequence(tmp_path / "raw", "2020-01-01-00-00-00", seed=1)
    (bad.path / "realtimeinfo.gz").write_bytes(pickle.dumps({"setting": {"room": _Evil()}}))
    s = convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    assert s["converted"] == 1 and s["skipped"] == 1
    assert "system" in s["skip_reasons"]["2020-01-01-00-00-00"]
    assert "realtimeinfo.gz" in caplog.text


# ---- clip planes ---------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["no_clips", "no_pickle"])
def test_missing_near_far_warns_and_uses_defaults(tmp_path, mode):
    fix = make_gta_im_sequence(tmp_path / "raw", NAME, near_far=mode)
    with pytest.warns(UserWarning, match="default clip planes") as rec:
        convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    assert len([w for w in rec if "clip planes" in str(w.message)]) == 1  # once per sequence
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{NAME}.npz")
    assert seq.meta["near_far"] == "default"
    np.testing.assert_allclose(seq.depth[1], fix.depth_true[5][1::3, 1::3], rtol=1e-6)  # 0.15 / 800


def test_missing_far_uses_800_silently(tmp_path):
    fix = make_gta_im_sequence(tmp_path / "raw", NAME, near_far="no_far")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{NAME}.npz")
    assert seq.meta["near_far"] == "pickle"
    np.testing.assert_allclose(seq.depth[1], fix.depth_true[5][1::3, 1::3], rtol=1e-6)


# ---- bad input -----------------------------------------------------------------------------------
def _make_bad(raw):
    """Five broken sequences, one per failure kind; returns name -> expected text in the reason."""
    bad = {}
    f = make_gta_im_sequence(raw, "b1-missing-depth", seed=11)
    (f.path / "00010.png").unlink()
    bad["b1-missing-depth"] = "00010.png"
    f = make_gta_im_sequence(raw, "b2-truncated-jpg", seed=12)
    data = (f.path / "00005.jpg").read_bytes()
    (f.path / "00005.jpg").write_bytes(data[: len(data) // 2])
    bad["b2-truncated-jpg"] = "00005.jpg"
    f = make_gta_im_sequence(raw, "b3-nan-joints", seed=13)
    z = dict(np.load(f.path / "info_frames.npz"))
    z["joints_3d_world"][40, 3, 1] = np.nan
    np.savez(f.path / "info_frames.npz", **z)
    bad["b3-nan-joints"] = "joints_3d_world"
    make_gta_im_sequence(raw, "b4-too-short", num_frames=64, seed=14)
    bad["b4-too-short"] = "too short"
    f = make_gta_im_sequence(raw, "b5-missing-key", seed=15)
    z = dict(np.load(f.path / "info_frames.npz"))
    del z["world2cam_trans"]
    np.savez(f.path / "info_frames.npz", **z)
    bad["b5-missing-key"] = "'world2cam_trans'"
    return bad


def test_bad_sequences_skipped_others_converted(tmp_path, caplog):
    raw = tmp_path / "raw"
    make_gta_im_sequence(raw, NAME)
    bad = _make_bad(raw)
    s = convert_gta_im(raw, tmp_path / "out", height=HEIGHT, progress=False)
    assert s["converted"] == 1 and s["sequences"] == [NAME]
    assert s["skipped"] == len(bad) and set(s["skip_reasons"]) == set(bad)
    for name, needle in bad.items():
        assert needle in s["skip_reasons"][name] and name in s["skip_reasons"][name]
        assert name in caplog.text
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["source"] == "gta_im" and index["info"]["num_skipped"] == len(bad)
    assert index["info"]["window_step"] == 5 and index["info"]["height"] == HEIGHT
    assert [e["name"] for e in index["sequences"]] == [NAME]


def test_all_bad_raises_and_leaves_nothing(tmp_path):
    _make_bad(tmp_path / "raw")
    with pytest.raises(ValueError, match="no GTA-IM sequence converted") as e:
        convert_gta_im(tmp_path / "raw", tmp_path / "out", progress=False)
    assert "\n" not in str(e.value)
    assert not (tmp_path / "out").exists() and _no_tmp_left(tmp_path) == []


def test_not_a_gta_folder(tmp_path):
    (tmp_path / "raw" / "something").mkdir(parents=True)
    (tmp_path / "raw" / "something" / "00000.jpg").write_bytes(b"")
    with pytest.raises(ValueError, match=r"not a GTA-IM raw folder: .*raw \(no \*/info_frames.npz\)"):
        convert_gta_im(tmp_path / "raw", tmp_path / "out", progress=False)
    with pytest.raises(FileNotFoundError):
        convert_gta_im(tmp_path / "nope", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_bad_arguments(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", NAME)
    with pytest.raises(ValueError, match="unknown split"):
        convert_gta_im(tmp_path / "raw", tmp_path / "out", splits={"holdout": ["r001"]}, progress=False)
    with pytest.raises(ValueError, match="default_split"):
        convert_gta_im(tmp_path / "raw", tmp_path / "out", default_split="x", progress=False)
    assert not (tmp_path / "out").exists()


def test_existing_out_needs_overwrite(tmp_path):
    make_gta_im_sequence(tmp_path / "raw", NAME)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        convert_gta_im(tmp_path / "raw", out, height=HEIGHT, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"
    # overwrite replaces only a processed root: a folder of other files is refused, then kept
    with pytest.raises(FileExistsError, match="not a processed dataset"):
        convert_gta_im(tmp_path / "raw", out, height=HEIGHT, progress=False, overwrite=True)
    assert (out / "keep.txt").read_text() == "mine"
    (out / "keep.txt").unlink()
    convert_gta_im(tmp_path / "raw", out, height=HEIGHT, progress=False, overwrite=True)  # an empty folder
    first = (out / "index.json").read_bytes()
    convert_gta_im(tmp_path / "raw", out, height=HEIGHT, progress=False, overwrite=True)  # a processed root
    assert (out / "index.json").read_bytes() == first
    assert _no_tmp_left(tmp_path) == []


def test_failure_midway_leaves_no_temporary_folder(tmp_path, monkeypatch):
    make_gta_im_sequence(tmp_path / "raw", "s1")
    make_gta_im_sequence(tmp_path / "raw", "s2", seed=1)
    real_save, calls = gta_im.save_sequence, []

    def failing_save(seq, path):
        calls.append(seq.name)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real_save(seq, path)

    monkeypatch.setattr(gta_im, "save_sequence", failing_save)
    with pytest.raises(RuntimeError, match="disk full"):
        convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    assert not (tmp_path / "out").exists() and _no_tmp_left(tmp_path) == []


# ---- splits, single-folder input, round trip ----------------------------------------------------
def test_splits_and_round_trip(converted):
    root, fix, fix2, summary, _ = converted
    assert summary["converted"] == 2 and summary["skipped"] == 0
    assert summary["splits"] == {"train": 1, "test": 1} and summary["scenes"] == ["r001", "r007"]
    index = json.loads((root / "out" / "index.json").read_text())
    for e in index["sequences"]:
        seq = load_sequence(root / "out" / e["file"])
        assert seq.name == e["name"] and seq.split == e["split"] and seq.scene_id == e["scene_id"]
        assert seq.num_frames == e["num_frames"] == 80
    assert {e["name"]: e["split"] for e in index["sequences"]} == {NAME: "train", fix2.path.name: "test"}


def test_single_sequence_folder_and_name_split(tmp_path):
    fix = make_gta_im_sequence(tmp_path / "raw", NAME, room="r002")
    s = convert_gta_im(fix.path, tmp_path / "out", height=None, progress=False,
                       splits={"val": ["r002"], "test_view": [NAME]})
    assert s["sequences"] == [NAME]
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{NAME}.npz")
    assert seq.split == "test_view" and seq.fps == 30.0 and seq.image_size == fix.size
    np.testing.assert_allclose(seq.intrinsics, fix.intrinsics)
    np.testing.assert_allclose(seq.depth[0], fix.depth_true[0], rtol=1e-6)
    np.testing.assert_array_equal(seq.person_mask[0], fix.person_mask[0])


def test_id_map_decoding_uses_rgb_code(tmp_path):
    img = code_to_rgb(np.array([[PERSON_ID, 7]], np.uint32))
    Image.fromarray(img).save(tmp_path / "x_id.png")
    np.testing.assert_array_equal(gta_im.read_id_map(tmp_path / "x_id.png"), [[PERSON_ID, 7]])


def test_missing_colour_image_drops_only_that_window_start(tmp_path):
    fix = make_gta_im_sequence(tmp_path / "raw", NAME)
    (fix.path / "00010.jpg").unlink()
    convert_gta_im(tmp_path / "raw", tmp_path / "out", height=HEIGHT, progress=False)
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{NAME}.npz")
    np.testing.assert_array_equal(seq.image_frames, [0, 5, 15])
    np.testing.assert_allclose(seq.depth[2], fix.depth_true[15][1::3, 1::3], rtol=1e-6)
