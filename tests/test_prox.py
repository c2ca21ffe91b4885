"""PROX adapter: depth decoding, registration, mirroring, SMPL-X joints, bad input."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
from scipy.optimize import fsolve

from prox_fixture import (COLOUR, COLOUR_R, COLOUR_SIZE, COLOUR_T, DEPTH_SIZE, IR, IR_R, IR_T,
                          forward_joints, make_prox, project_cv)
from sgm.data import load_sequence
from sgm.data.prox import (convert_prox, pinhole_intrinsics, read_camera, read_kinect_depth,
                           register_depth)
from sgm.geometry import project
from sgm.skeleton import PROX16_SMPLX

REC = "N3Office_00034_01"
HEIGHT = 36  # 192x108 -> 64x36


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    root = tmp_path_factory.mktemp("prox")
    fix = make_prox(root / "raw", REC)
    s = convert_prox(root / "raw", root / "out", smplx_dir=root / "raw" / "models", height=HEIGHT,
                     progress=False, splits={"test": ["N3Office"]})
    return root, fix, s, load_sequence(root / "out" / "sequences" / f"{REC}.npz")


def _cams(root):
    return read_camera(root / "calibration" / "IR.json"), read_camera(root / "calibration" / "Color.json")


def test_decoded_depth_is_raw_over_8000(tmp_path):
    from PIL import Image

    raw = np.array([[0, 8000, 16000], [20000, 65535, 1]], np.uint16)
    Image.fromarray(raw).save(tmp_path / "d.png")
    d = read_kinect_depth(tmp_path / "d.png")
    np.testing.assert_allclose(d, raw / 8.0 / 1000.0)
    assert d[0, 1] == 1.0 and d[0, 0] == 0.0


def test_a_known_point_lands_on_the_same_colour_pixel_from_both_cameras(tmp_path):
    fix = make_prox(tmp_path / "raw", REC, num_frames=1, model=False)
    ir, colour = _cams(fix.root)
    K_out = pinhole_intrinsics(colour, COLOUR_SIZE, COLOUR_SIZE)
    for u0, v0, z0 in ((40, 30, 2.2), (100, 80, 3.1), (64, 53, 1.4)):
        # The 3D point seen at IR pixel (u0, v0) with IR depth z0: solve the distortion by Newton,
        # independently of the adapter's fixed-point inversion.
        K = np.asarray(IR["camera_mtx"])
        target = np.array([(u0 - K[0, 2]) / K[0, 0], (v0 - K[1, 2]) / K[1, 1]])
        from prox_fixture import distort

        xy = fsolve(lambda q: distort(q, IR["k"]) - target, target, xtol=1e-14)
        X_ir = np.array([xy[0] * z0, xy[1] * z0, z0])
        p = IR_R.T @ (X_ir - IR_T)
        X_c = COLOUR_R @ p + COLOUR_T
        # Seen directly by the colour camera (pinhole after undistortion, this project's pixels).
        uv = project(K_out, X_c)
        depth = np.zeros(DEPTH_SIZE)
        depth[v0, u0] = z0
        reg, person = register_depth(depth, ir, colour, K_out, COLOUR_SIZE)
        hit = np.argwhere(reg > 0)
        assert hit.tolist() == [[int(np.floor(uv[1])), int(np.floor(uv[0]))]]
        assert reg[tuple(hit[0])] == pytest.approx(X_c[2], abs=1e-6)  # the colour camera's z
        assert not person.any()
        # The distorted raw colour pixel of the same point (what PROX's projectPoints gives).
        raw_uv = project_cv(COLOUR, X_c)
        assert np.all(np.abs(raw_uv + 0.5 - uv) < 3.0)  # distortion moves it by < 3 px here


def test_registered_depth_and_mirroring(converted):
    root, fix, _, seq = converted
    ir, colour = _cams(fix.root)
    assert seq.depth.shape == (4, 36, 64) and seq.depth.dtype == np.float32
    # The png holds the view mirrored; flipped back it is the calibrated view, and registering
    # that reproduces the stored map exactly.
    raw = read_kinect_depth(fix.root / "recordings" / REC / "Depth" / f"{fix.frames[0]}.png")
    np.testing.assert_allclose(raw[:, ::-1], fix.depth_ir[0])
    reg, _ = register_depth(raw[:, ::-1], ir, colour, seq.intrinsics, (36, 64))
    np.testing.assert_array_equal(reg, seq.depth[0])
    # Wall pixels: depths between the wall's IR depths (2.5 .. 3.2 m) up to the camera offset.
    wall = seq.depth[0][(seq.depth[0] > 2.0)]
    assert wall.size > 0.5 * seq.depth[0].size and wall.min() > 2.4 and wall.max() < 3.3
    # The wall is deeper to the right of the calibrated view; unflipped it would be mirrored.
    row = seq.depth[0][18]
    cols = np.nonzero(row > 2.0)[0]
    assert row[cols[-1]] > row[cols[0]] + 0.1
    # The red band: on the right of the raw (mirrored) jpg, on the left of the stored image.
    from PIL import Image

    with Image.open(fix.root / "recordings" / REC / "Color" / f"{fix.frames[0]}.jpg") as im:
        jpg = np.asarray(im.convert("RGB"))
    assert jpg[:, -1, 0].mean() > 150 and jpg[:, 0, 0].mean() < 80
    assert seq.rgb[0, :, 0, 0].mean() > 150 and seq.rgb[0, :, -1, 0].mean() < 80


def test_person_mask_from_body_index(converted):
    _, fix, _, seq = converted
    m = seq.person_mask[0]
    assert m.any() and not m.all()
    # The person patch is at 1.8 m IR depth; the wall behind at >= 2.5 m.
    assert np.all(np.abs(seq.depth[0][m] - 1.8) < 0.1)
    assert np.all(seq.depth[0][~m & (seq.depth[0] > 0)] > 2.3)


def test_joints_from_smplx_fits(converted):
    _, fix, s, seq = converted
    assert seq.joint_set == "PROX16" and seq.num_frames == 80 and seq.fps == 30.0
    expect_cam = fix.joints_cam[:, list(PROX16_SMPLX)]
    np.testing.assert_allclose(seq.joints_cam(), expect_cam, atol=2e-5)
    # World frame = cam2world of the scene; world2cam its inverse.
    w = expect_cam @ fix.cam2world[:3, :3].T + fix.cam2world[:3, 3]
    np.testing.assert_allclose(seq.joints_world, w, atol=2e-5)
    assert seq.meta["joints_from"] == "smplx" and seq.meta["gender"] == "male"
    assert seq.scene_id == "N3Office" and seq.split == "test" and s["splits"] == {"test": 1}


def test_betas_and_pose_matter(tmp_path):
    # The independent kinematics differ when betas or a knee rotation change: the check above
    # could not pass with joints that ignore them.
    fix = make_prox(tmp_path / "raw", REC, num_frames=1, model=False)
    m, p = fix.model, fix.params
    base = forward_joints(m, p["betas"][0], p["global_orient"][0], p["body_pose"][0], p["transl"][0])
    bp = p["body_pose"][0].copy()
    bp[9:12] += [0.8, 0, 0]  # left knee (SMPL-X joint 4 = body_pose index 3)
    knee = forward_joints(m, p["betas"][0], p["global_orient"][0], bp, p["transl"][0])
    assert np.abs(knee[7] - base[7]).max() > 0.1 and np.abs(knee[4] - base[4]).max() < 1e-12
    fat = forward_joints(m, p["betas"][0] + 2, p["global_orient"][0], p["body_pose"][0], p["transl"][0])
    assert np.abs(fat - base).max() > 0.01


def test_colour_is_undistorted_and_mirrored_so_joints_project_onto_the_image(converted):
    _, fix, _, seq = converted
    for k, f in enumerate(seq.image_frames):
        uv = project(seq.intrinsics, seq.joints_cam()[f, 0].astype(np.float64))  # pelvis
        img = seq.rgb[k].astype(float).sum(-1)
        img[:, :4] = 0  # ignore the red band
        peak = np.array(np.unravel_index(np.argmax(img), img.shape))[::-1] + 0.5
        assert np.linalg.norm(peak - uv) < 1.0  # the disc drawn at the pelvis, in stored pixels


def test_precomputed_joints_file(tmp_path):
    fix = make_prox(tmp_path / "raw", REC, model=False)
    jdir = tmp_path / "joints"
    jdir.mkdir()
    np.savez(jdir / f"{REC}.npz", frames=np.array(fix.frames), joints=fix.joints_cam)
    convert_prox(fix.root, tmp_path / "out", joints_dir=jdir, height=HEIGHT, progress=False)
    seq = load_sequence(tmp_path / "out" / "sequences" / f"{REC}.npz")
    np.testing.assert_allclose(seq.joints_cam(), fix.joints_cam[:, list(PROX16_SMPLX)], atol=2e-5)
    assert seq.meta["joints_from"] == "file"


# ---- bad input -----------------------------------------------------------------------------------
def test_frames_without_a_fit_cut_the_recording(tmp_path):
    # 150 frames, no fit at 70 and 71: runs [0, 70) and [72, 150) -> two sequences.
    fix = make_prox(tmp_path / "raw", REC, num_frames=150, no_fit=(70, 71))
    s = convert_prox(fix.root, tmp_path / "out", smplx_dir=fix.root / "models", height=HEIGHT, progress=False)
    assert s["sequences"] == [f"{REC}@00000", f"{REC}@00072"]
    assert s["recordings"][REC]["frames_without_fit"] == 2
    b = load_sequence(tmp_path / "out" / "sequences" / f"{REC}@00072.npz")
    assert b.num_frames == 78 and b.meta["first_frame"] == fix.frames[72]
    np.testing.assert_allclose(b.joints_cam(), fix.joints_cam[72:, list(PROX16_SMPLX)], atol=2e-5)


def test_missing_fits_and_short_runs_skip_the_recording(tmp_path):
    ok = make_prox(tmp_path / "raw", REC)
    make_prox(tmp_path / "raw", "MPH16_00003_01", seed=1)
    import shutil

    shutil.rmtree(tmp_path / "raw" / "fittings" / "PROXD" / "MPH16_00003_01")
    make_prox(tmp_path / "raw", "N0Sofa_00145_01", no_fit=(40,), seed=2)  # 40 and 39 frames
    s = convert_prox(ok.root, tmp_path / "out", smplx_dir=ok.root / "models", height=HEIGHT, progress=False)
    assert s["sequences"] == [REC]
    assert "missing PROXD fits" in s["skip_reasons"]["MPH16_00003_01"]
    assert "no run of 65 consecutive fitted frames" in s["skip_reasons"]["N0Sofa_00145_01"]


def test_truncated_image_skips_the_recording(tmp_path):
    make_prox(tmp_path / "raw", REC)
    bad = make_prox(tmp_path / "raw", "MPH16_00003_01", seed=1)
    p = tmp_path / "raw" / "recordings" / "MPH16_00003_01" / "Depth" / f"{bad.frames[5]}.png"
    p.write_bytes(p.read_bytes()[:40])
    s = convert_prox(tmp_path / "raw", tmp_path / "out", smplx_dir=tmp_path / "raw" / "models",
                     height=HEIGHT, progress=False)
    assert s["sequences"] == [REC] and p.name in s["skip_reasons"]["MPH16_00003_01"]
    assert "unreadable depth image" in s["skip_reasons"]["MPH16_00003_01"]


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_poisoned_fit_is_refused(tmp_path):
    fix = make_prox(tmp_path / "raw", REC)
    make_prox(tmp_path / "raw", "MPH16_00003_01", seed=1)
    pk = tmp_path / "raw" / "fittings" / "PROXD" / "MPH16_00003_01" / "results" / fix.frames[3] / "000.pkl"
    pk.write_bytes(pickle.dumps({"body_pose": _Evil()}))
    s = convert_prox(fix.root, tmp_path / "out", smplx_dir=fix.root / "models", height=HEIGHT, progress=False)
    assert s["sequences"] == [REC] and "refused to unpickle" in s["skip_reasons"]["MPH16_00003_01"]


def test_bad_arguments_are_one_line_and_write_nothing(tmp_path):
    fix = make_prox(tmp_path / "raw", REC)
    out = tmp_path / "out"
    cases = [
        (dict(), "exactly one of prox.smplx_dir"),
        (dict(smplx_dir=tmp_path / "nope"), "does not exist"),
        (dict(smplx_dir=tmp_path / "raw" / "cam2world"), "no SMPLX_MALE.npz"),
        (dict(joints_dir=tmp_path / "nope"), "does not exist"),
    ]
    for kw, needle in cases:
        with pytest.raises((ValueError, FileNotFoundError)) as e:
            convert_prox(fix.root, out, progress=False, **kw)
        assert needle in str(e.value) and "\n" not in str(e.value)
    (fix.root / "calibration" / "IR.json").write_text(json.dumps({"camera_mtx": [[1, 0, 0]]}))
    with pytest.raises(ValueError, match=r"IR.json: missing key\(s\) \['k', 'view_mtx'\]"):
        convert_prox(fix.root, out, smplx_dir=fix.root / "models", progress=False)
    with pytest.raises(ValueError, match="not a PROX root"):
        convert_prox(tmp_path, out, smplx_dir=fix.root / "models", progress=False)
    assert not out.exists()


def test_all_bad_raises_and_leaves_nothing(tmp_path):
    fix = make_prox(tmp_path / "raw", REC, no_fit=tuple(range(80)))
    with pytest.raises(ValueError, match="no PROX recording converted") as e:
        convert_prox(fix.root, tmp_path / "out", smplx_dir=fix.root / "models", progress=False)
    assert "no frame of this recording has a fit" in str(e.value)
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name] == []


# ---- the CLI, the split file, training on PROX16 ----------------------------------------------
@pytest.fixture(scope="module")
def prox_cli(tmp_path_factory):
    """Two recordings (train scene, test scene) converted by sgm-data with the paper's split file."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from sgm import CONFIG_DIR
    from sgm.cli.data import run_data

    root = tmp_path_factory.mktemp("prox_cli")
    make_prox(root / "raw", REC)
    make_prox(root / "raw", "MPH1Library_00145_01", seed=1)
    make_prox(root / "raw", "MPH16_00003_01", seed=2)
    split = os.path.join(os.path.dirname(__file__), "..", "splits", "prox_paper.yaml")
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        cfg = compose("data", overrides=["source=prox", f"raw={root / 'raw'}", f"out={root / 'out'}",
                                         f"prox.smplx_dir={root / 'raw' / 'models'}", f"prox.height={HEIGHT}",
                                         f"prox.split_file={split}", "progress=false", "summary=false"])
    GlobalHydra.instance().clear()
    return root, run_data(cfg)


def test_cli_converts_with_the_paper_split(prox_cli):
    root, result = prox_cli
    assert result["converted"] == 3 and result["splits"] == {"train": 2, "test": 1}
    assert (root / "out" / "stats.json").is_file()
    seq = load_sequence(root / "out" / "sequences" / "MPH1Library_00145_01.npz")
    assert seq.split == "test" and seq.meta["gender"] == "male"


@pytest.mark.parametrize("ablation", ["csgn", "mdpc"])
def test_ablations_train_on_prox16(prox_cli, tmp_path, ablation):
    from helpers import compose_cfg

    from sgm.training.train import train

    root, _ = prox_cli
    cfg = compose_cfg(root / "out", tmp_path, f"ablation={ablation}", "debug=fdr", "data.batch_size=2",
                      "data.crop_size=32")
    result = train(cfg)
    assert result["batches_seen"] == 1


def test_female_subjects_need_the_female_model(tmp_path):
    fix = make_prox(tmp_path / "raw", "N0Sofa_00159_01")  # subject 159: female in PROX
    with pytest.raises(FileNotFoundError, match="no SMPLX_FEMALE.npz"):
        convert_prox(fix.root, tmp_path / "out", smplx_dir=fix.root / "models", progress=False)
    assert not (tmp_path / "out").exists()


def test_cli_bad_input_is_one_line(tmp_path):
    import subprocess
    import sys

    fix = make_prox(tmp_path / "raw", REC, num_frames=1, model=False)
    for args, needle in ((["source=prox", "out=o"], "raw is required for source=prox"),
                         (["source=prox", f"raw={fix.root}", "out=o"], "exactly one of prox.smplx_dir")):
        p = subprocess.run([sys.executable, "-m", "sgm.cli.data", *args], cwd=tmp_path, capture_output=True,
                           text=True, timeout=120)
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and needle in lines[0], p.stderr
        assert not (tmp_path / "o").exists()
