"""Which way a body faces (sgm.metrics.heading) and the ground frame that turns with it
(model.scene_terms.ground_heading): hand-made bodies seen by a level OpenCV camera (y down, so
up = -y), whose left hip is on the image's right when they face the camera."""

import math

import pytest
import torch

from sgm.data.ground import ground_basis
from sgm.metrics.heading import body_facing, heading_alignment
from sgm.skeleton import GTA19
from sgm.training.scene_terms import bev_patch, ground_velocities, heading_basis

from test_scene_terms import FLOOR, SPEC, _batch

UP = torch.tensor([0.0, -1.0, 0.0])


def _body(yaw: float, root=(0.0, 0.6, 3.0)) -> torch.Tensor:
    """(J, 3) a GTA19 body facing the camera (-z) turned by ``yaw`` about up: hips 10 cm either
    side of the root, every other joint on the root (only the hips make the facing)."""
    X = torch.zeros(GTA19.num_joints, 3)
    X[GTA19.index("left_hip"), 0], X[GTA19.index("right_hip"), 0] = 0.1, -0.1
    c, s = math.cos(yaw), math.sin(yaw)
    R = torch.tensor([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # about the y axis
    return X @ R.T + torch.tensor(root)


def _walk(yaw: float, direction: float, T: int = 33, speed: float = 0.4, fps: float = 30.0) -> torch.Tensor:
    """(T, J, 3) the body of ``_body(yaw)`` carried at ``speed`` m/s along the floor towards the
    horizontal direction (sin d, 0, -cos d) (d = 0: towards the camera)."""
    step = torch.tensor([math.sin(direction), 0.0, -math.cos(direction)]) * speed / fps
    return _body(yaw)[None] + torch.arange(T)[:, None, None] * step


def test_a_body_facing_the_camera_faces_minus_z_and_turns_with_its_hips():
    assert torch.allclose(body_facing(_body(0.0), UP, GTA19), torch.tensor([0.0, 0.0, -1.0]), atol=1e-6)
    f = body_facing(_body(0.5), UP, GTA19)
    assert torch.allclose(f, torch.tensor([math.sin(0.5), 0.0, -math.cos(0.5)]), atol=1e-6)
    tilted = _body(0.0)
    tilted[GTA19.index("left_hip"), 1] -= 0.05  # one hip higher: still horizontal, still unit
    f = body_facing(tilted, UP, GTA19)
    assert abs(float(f[1])) < 1e-6 and abs(float(f.norm()) - 1) < 1e-6
    stacked = _body(0.0)
    stacked[GTA19.index("left_hip")] = stacked[GTA19.index("right_hip")] + torch.tensor([0.0, -0.2, 0.0])
    assert torch.isnan(body_facing(stacked, UP, GTA19)).all(), "hips above each other: no facing"


def test_walking_forwards_aligns_and_walking_sideways_does_not():
    up = UP.expand(4, 3)
    fwd = torch.stack([_walk(y, y) for y in (0.0, 1.0, -2.0, 3.0)])
    side = torch.stack([_walk(y, y + math.pi / 2) for y in (0.0, 1.0, -2.0, 3.0)])
    back = torch.stack([_walk(y, y + math.pi) for y in (0.0, 1.0, -2.0, 3.0)])
    a, s, b = (heading_alignment(m, up, GTA19, 30.0) for m in (fwd, side, back))
    assert a["start_forward"] == 1.0 and a["facing_offset_deg"] < 1e-3 and a["start_windows"] == 4
    assert s["start_forward"] == 0.0 and abs(s["facing_offset_deg"] - 90.0) < 1e-3
    assert b["start_forward"] == 0.0 and abs(b["facing_offset_deg"] - 180.0) < 1e-3
    still = torch.stack([_walk(0.0, 0.0, speed=0.0)])
    r = heading_alignment(still, UP[None], GTA19, 30.0)
    assert r["start_windows"] == 0 and math.isnan(r["start_forward"]) and r["moving_frames"] == 0


def test_the_heading_frame_faces_the_initial_pose_and_falls_back_where_it_cannot():
    ground = torch.tensor(ground_basis(FLOOR)).expand(3, 3, 3)
    stacked = _body(0.0)
    stacked[GTA19.index("left_hip")] = stacked[GTA19.index("right_hip")] + torch.tensor([0.0, -0.2, 0.0])
    H = heading_basis(ground, torch.stack([_body(0.0), _body(1.0), stacked]), GTA19)
    for k in range(2):
        assert torch.allclose(H[k] @ H[k].T, torch.eye(3), atol=1e-6)
        assert torch.det(H[k]) == pytest.approx(float(torch.det(ground[0])), abs=1e-6), "the ground frame's handedness"
    assert torch.allclose(H[0, 0], torch.tensor([0.0, 0.0, -1.0]), atol=1e-6)
    assert torch.allclose(H[1, 0], torch.tensor([math.sin(1.0), 0.0, -math.cos(1.0)]), atol=1e-6)
    assert torch.equal(H[2], ground[2]), "no facing: the ground frame as it was"
    nan = heading_basis(torch.full((1, 3, 3), float("nan")), _body(0.0)[None], GTA19)
    assert torch.isnan(nan).all(), "an unknown floor stays unknown"
    # a forward velocity in the heading frame walks where the body faces
    v = torch.tensor([[[0.02, 0.0, 0.0]]]).expand(2, 8, 3)
    cam = ground_velocities(v, H[:2], 0.1)
    assert torch.allclose(cam[1, 0] / cam[1, 0].norm(), H[1, 0], atol=1e-6)


def test_the_patch_along_the_heading_frame_is_the_ground_patch_turned():
    """A body facing away from the camera (+z): forward is the ground frame's e2, its left -e1, so
    the patch along the heading frame is the ground frame's patch turned by a quarter."""
    X = torch.zeros(1, 2, 3, 3)
    b = _batch(X)
    b["start_root"] = torch.tensor([[0.3, 0.6, 2.2]])  # in front of the box, off its axis
    away = _body(math.pi, root=(0.3, 0.6, 2.2))[None]
    H = heading_basis(b["ground"], away, GTA19)
    assert torch.allclose(H[0, 0], torch.tensor([0.0, 0.0, 1.0]), atol=1e-6)
    plain = bev_patch(b, SPEC, 16, 1.2, 0.3)
    same = bev_patch(b, SPEC, 16, 1.2, 0.3, axes=b["ground"])
    turned = bev_patch(b, SPEC, 16, 1.2, 0.3, axes=H)
    assert torch.allclose(plain, same, atol=1e-6)
    assert not torch.allclose(plain, turned, atol=1e-3), "the box sits off-centre: turning must move it"
    assert torch.allclose(turned[0, 0], plain[0, 0].T.flip(0), atol=1e-5)


def test_a_model_with_the_heading_frame_walks_where_its_initial_pose_faces(tiny_synth, tmp_path):
    """The trajectory generator's head pinned to one constant output along its first axis: in the
    camera-aligned ground frame that is one camera direction for every window, in the heading
    frame it is forward of each window's initial pose."""
    from helpers import compose_cfg

    from sgm.data.datamodule import collate_windows
    from sgm.training.train import make_datamodule, make_module

    shares = {}
    for heading in (False, True):
        cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "model.scene_terms.ground_frame=true",
                          f"model.scene_terms.ground_heading={str(heading).lower()}")
        dm = make_datamodule(cfg)
        dm.setup("fit")
        m = make_module(cfg, dm, None).eval()
        with torch.no_grad():
            m.traj_gen.out.weight.zero_()
            m.traj_gen.out.bias.copy_(torch.tensor([2.0, 0.0, 0.0]))
        ds = dm.train_set
        batch = collate_windows([ds[i] for i in range(min(len(ds), 24))])
        with torch.no_grad():
            out = m.sample(batch, 1, seed=0, use_ema=False, depth=False)
        ok = torch.isfinite(batch["floor"]).all(-1)
        up = batch["floor"][ok, :3] / batch["floor"][ok, :3].norm(dim=-1, keepdim=True)
        shares[heading] = heading_alignment(out["motion"][ok, 0], up, m.js, m.fps)
    assert shares[True]["start_forward"] == 1.0 and shares[True]["facing_offset_deg"] < 1.0
    assert shares[False]["start_forward"] < 0.9, shares


def test_motion_quality_reports_per_motion_whether_it_starts_forwards():
    from sgm.metrics.motion_quality import motion_quality, summarise

    floor = torch.tensor([[0.0, -1.0, 0.0, 1.5]], dtype=torch.float64).expand(3, 4)
    m = torch.stack([_walk(0.3, 0.3), _walk(0.3, 0.3 + math.pi / 2), _walk(0.3, 0.3, speed=0.0)]).double()
    q = motion_quality(m, "GTA19", 30.0, floor)
    assert q["starts_forward"][0] == 1.0 and q["starts_forward"][1] == 0.0 and torch.isnan(q["starts_forward"][2])
    s = summarise(q)
    assert s["starts_forward"] == 0.5 and s["num_starts_forward"] == 2, "the share among the motions that move"
    assert torch.isnan(motion_quality(m, "GTA19", 30.0, None)["starts_forward"]).all()


def test_the_synthetic_people_walk_the_way_they_face(tiny_synth):
    """The facing convention read on the benchmark's own motions: most of its walks start forwards
    and face their walking direction (a sign error would read ~0 and 180 degrees)."""
    from sgm.data.datamodule import WindowDataset, collate_windows
    from sgm.data.windows import WindowSpec
    from sgm.training.module import absolute, real_motion

    ds = WindowDataset(tiny_synth, "train", WindowSpec(65, 5, None, 32))
    batch = collate_windows([ds[i] for i in range(0, len(ds), max(1, len(ds) // 64))])
    X = absolute(real_motion(batch), batch["start_root"])
    up = batch["floor"][:, :3] / batch["floor"][:, :3].norm(dim=-1, keepdim=True)
    r = heading_alignment(X, up, GTA19, 30.0)
    assert r["start_windows"] >= 10 and r["start_forward"] >= 0.8 and r["facing_offset_deg"] < 20.0, r
