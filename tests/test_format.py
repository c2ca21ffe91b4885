import json
import zipfile

import numpy as np
import pytest

from sgm.data import DataFormatError, Sequence, load_sequence, save_sequence
from sgm.data.format import SceneGeometry, Camera
from sgm.geometry import intrinsics_from_fov, look_at_world2cam


def make_seq(T=20, **kw):
    rng = np.random.default_rng(0)
    fields = dict(
        name="seq", joints_world=rng.normal(size=(T, 19, 3)).astype(np.float32), joint_set="GTA19", fps=30.0,
        world2cam=look_at_world2cam([1.0, 2.0, 2.0], 30, 20), intrinsics=intrinsics_from_fov(18, 32, 60),
        image_frames=np.array([-1], np.int32), rgb=rng.integers(0, 255, (1, 18, 32, 3), dtype=np.uint8),
        depth=rng.uniform(1, 5, (1, 18, 32)).astype(np.float32), scene_id="s0", split="train",
        actions=np.zeros(T, np.int8),
        geometry=SceneGeometry(np.array([5.0, 4.0, 3.0]), np.array([[1.0, 1, 0, 2, 2, 1]]), np.array([0], np.int16)),
        camera=Camera(np.array([1.0, 2.0, 2.0]), 30.0, 20.0, 60.0), meta={"k": [1, 2]},
    )
    fields.update(kw)
    return Sequence(**fields)


def test_round_trip(tmp_path):
    seq = make_seq()
    p = save_sequence(seq, tmp_path / "a.npz")
    back = load_sequence(p)
    for f in ("joints_world", "world2cam", "intrinsics", "image_frames", "rgb", "depth", "actions"):
        np.testing.assert_array_equal(getattr(back, f), getattr(seq, f))
    np.testing.assert_array_equal(back.geometry.boxes, seq.geometry.boxes)
    assert back.camera.fov_deg == 60.0 and back.meta == {"k": [1, 2]}
    assert back.static_image and back.image_index(7) == 0
    # camera-frame joints agree with a direct transform
    T = seq.world2cam
    direct = seq.joints_world.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(back.joints_cam(), direct, atol=1e-5)


def test_per_frame_transforms_and_image_frames(tmp_path):
    T = 10
    w2c = np.stack([look_at_world2cam([0.1 * t, 0, 2], 10 * t, 20) for t in range(T)])
    seq = make_seq(T=T, world2cam=w2c, image_frames=np.array([0, 5], np.int32),
                   rgb=np.zeros((2, 18, 32, 3), np.uint8), depth=np.ones((2, 18, 32), np.float32))
    back = load_sequence(save_sequence(seq, tmp_path / "b.npz"))
    assert back.image_index(5) == 1
    with pytest.raises(KeyError):
        back.image_index(3)
    direct = np.einsum("tij,tkj->tki", w2c[:, :3, :3], seq.joints_world.astype(np.float64)) + w2c[:, None, :3, 3]
    np.testing.assert_allclose(back.joints_cam(), direct, atol=1e-5)


def _rewrite(path, drop=None, replace=None):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    if drop:
        arrays.pop(drop)
    arrays.update(replace or {})
    np.savez(path, **arrays)


@pytest.mark.parametrize("field", ["joints_world", "intrinsics", "split", "rgb"])
def test_missing_field_names_file_and_field(tmp_path, field):
    p = save_sequence(make_seq(), tmp_path / "a.npz")
    _rewrite(p, drop=field)
    with pytest.raises(DataFormatError) as e:
        load_sequence(p)
    assert str(p) in str(e.value) and f"'{field}'" in str(e.value) and "missing" in str(e.value)


def test_unknown_version(tmp_path):
    p = save_sequence(make_seq(), tmp_path / "a.npz")
    _rewrite(p, replace={"format_version": np.array(99, np.int32)})
    with pytest.raises(DataFormatError, match="format_version.*unknown version 99"):
        load_sequence(p)


def test_nan_joints_and_bad_shapes(tmp_path):
    bad = make_seq().joints_world.copy()
    bad[3, 2, 1] = np.nan
    with pytest.raises(DataFormatError, match="joints_world.*NaN"):
        save_sequence(make_seq(joints_world=bad), tmp_path / "a.npz")
    assert not (tmp_path / "a.npz").exists()
    with pytest.raises(DataFormatError, match="joints_world.*shape"):
        save_sequence(make_seq(joints_world=np.zeros((5, 21, 3), np.float32)), tmp_path / "b.npz")
    with pytest.raises(DataFormatError, match="depth.*dtype"):
        save_sequence(make_seq(depth=np.ones((1, 18, 32))), tmp_path / "c.npz")
    with pytest.raises(DataFormatError, match="split"):
        save_sequence(make_seq(split="training"), tmp_path / "d.npz")
    with pytest.raises(DataFormatError, match="image_frames"):
        save_sequence(make_seq(image_frames=np.array([0, 50], np.int32), rgb=np.zeros((2, 18, 32, 3), np.uint8),
                               depth=np.ones((2, 18, 32), np.float32)), tmp_path / "e.npz")


def test_truncated_and_garbage_files(tmp_path):
    p = save_sequence(make_seq(), tmp_path / "a.npz")
    data = p.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFormatError, match="trunc.npz"):
        load_sequence(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_text("hello")
    with pytest.raises(DataFormatError, match="junk.npz"):
        load_sequence(tmp_path / "junk.npz")
    with pytest.raises(DataFormatError, match="does not exist"):
        load_sequence(tmp_path / "nope.npz")


def test_bad_meta_json(tmp_path):
    p = save_sequence(make_seq(), tmp_path / "a.npz")
    _rewrite(p, replace={"meta": np.array("{not json", dtype=np.str_)})
    with pytest.raises(DataFormatError, match="'meta'"):
        load_sequence(p)


def test_no_pickles_in_files(tmp_path):
    p = save_sequence(make_seq(), tmp_path / "a.npz")
    with zipfile.ZipFile(p) as zf:
        names = zf.namelist()
    assert "joints_world.npy" in names
    np.load(p, allow_pickle=False)["meta"]  # readable without pickle
    assert json.loads(str(np.load(p)["meta"])) == {"k": [1, 2]}
