"""The scene terms beyond the paper (sgm.data.ground, sgm.training.scene_terms): hand-made rooms
seen by a level camera 1.5 m above the floor (OpenCV: y down, so height = 1.5 - y)."""

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from sgm.data.ground import BevSpec, ground_basis, mirror_floor, obstacle_field
from sgm.metrics.controls import with_scene_of
from sgm.models.critics import Motion
from sgm.skeleton import GTA19
from sgm.training.scene_terms import BevInput, bev_patch, clearance, field_distance, floor_contact, foot_skating, \
    ground_velocities, heights, jitter_gap, pace, reach, turned_negatives

FLOOR = np.array([0.0, -1.0, 0.0, 1.5], dtype=np.float32)
SPEC = BevSpec.from_config(yaml.safe_load((Path(__file__).parents[1] / "configs/model/sgm.yaml").read_text())
                           ["scene_terms"]["bev"])  # the shipped grid: cells of 10 cm, heights 5 cm apart


def _grid(a, b, n=40):
    u, v = np.meshgrid(np.linspace(*a, n), np.linspace(*b, n))
    return u.ravel(), v.ravel()


def _room(box_top: float = 0.8) -> np.ndarray:
    """What the camera sees: the floor, a box x in [-0.5, 0.5], z in [3, 4] (its front face and
    top) and a back wall at z = 7."""
    x, z = _grid((-3, 3), (0.5, 7))
    floor = np.stack([x, np.full_like(x, 1.5), z], 1)
    x, h = _grid((-0.5, 0.5), (0, box_top))
    front = np.stack([x, 1.5 - h, np.full_like(x, 3.0)], 1)
    x, z = _grid((-0.5, 0.5), (3, 4))
    top = np.stack([x, np.full_like(x, 1.5 - box_top), z], 1)
    x, h = _grid((-3, 3), (0, 2.5))
    wall = np.stack([x, 1.5 - h, np.full_like(x, 7.0)], 1)
    return np.concatenate([floor, front, top, wall]).astype(np.float32)


def _batch(X: torch.Tensor, points=None, floor=FLOOR) -> dict[str, torch.Tensor]:
    basis = ground_basis(floor)
    field, origin = obstacle_field(_room() if points is None else points, floor, basis, SPEC)
    N = X.shape[0]
    return {"floor": torch.tensor(floor).expand(N, 4), "ground": torch.tensor(basis).expand(N, 3, 3),
            "bev": torch.tensor(field).expand(N, *field.shape), "bev_origin": torch.tensor(origin).expand(N, 2)}


def _walker(x: float, z0: float = 1.0, z1: float = 6.0, T: int = 32, pelvis: float = 0.9) -> torch.Tensor:
    """(1, T, 3, 3) a stick body (ankle 8 cm, pelvis, head 1.7 m) walking along z at sideways x."""
    z = torch.linspace(z0, z1, T)
    hs = torch.tensor([0.08, pelvis, 1.7])
    X = torch.stack([torch.full((T, 3), x), (1.5 - hs).expand(T, 3), z[:, None].expand(T, 3)], -1)
    return X[None]


def test_the_ground_frame_of_a_level_camera_is_x_forward_up():
    B = ground_basis(FLOOR)
    assert np.allclose(B, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-6)
    tilted = np.array([0.0, -np.cos(0.4), np.sin(0.4), 1.5], dtype=np.float32)  # a camera pitched down
    B = ground_basis(tilted)
    assert np.allclose(B @ B.T, np.eye(3), atol=1e-6) and np.allclose(B[2], tilted[:3], atol=1e-6)
    assert np.isnan(ground_basis(np.full(4, np.nan))).all()


def test_the_field_is_zero_on_the_box_and_grows_away_from_it_up_to_its_top():
    basis = ground_basis(FLOOR)
    field, origin = obstacle_field(_room(), FLOOR, basis, SPEC)
    assert field.shape == (SPEC.levels, SPEC.size, SPEC.size)

    def at(x, z, h):
        i, j = int((x - origin[0]) // SPEC.cell), int((z - origin[1]) // SPEC.cell)
        return float(field[int(round(h / SPEC.dz)), j, i])

    assert at(0.0, 3.05, 0.3) == 0 and at(0.0, 3.5, 0.3) == 0, "the box front and (extruded) inside"
    assert at(0.0, 3.5, 1.2) > 1.0, "above the box top only the wall is near"
    assert abs(at(1.5, 3.5, 0.3) - 1.0) < 0.15, "1 m beside the box"
    assert at(0.0, 7.05, 1.2) == 0, "the wall (and what is behind it) stands to its top"
    assert at(0.0, 1.0, 0.3) > 1.9, "the open floor in front of the box"
    assert np.isnan(obstacle_field(_room(), np.full(4, np.nan, dtype=np.float32), ground_basis(np.full(4, np.nan)),
                                   SPEC)[0]).all()


def test_a_path_through_the_box_costs_clearance_and_its_mirror_beside_it_does_not():
    spec, margin = SPEC, 0.1
    through, beside = _walker(0.0), _walker(1.2)
    lt = clearance(through, _batch(through), spec, margin, 0.05)
    lb = clearance(beside, _batch(beside), spec, margin, 0.05)
    assert lt > 0.005 and float(lb) == 0.0
    # the gradient moves the path out of the box: a small step along -grad lowers the term
    X = _walker(0.62).requires_grad_(True)  # grazing the box's side
    loss = clearance(X, _batch(X), spec, 0.3, 0.05)
    loss.backward()
    assert loss > 0 and X.grad[..., 0].sum() < 0, "pushed towards +x, away from the box edge at x = 0.5"
    with torch.no_grad():
        assert clearance(X - 0.05 * X.grad / X.grad.abs().max(), _batch(X), spec, 0.3, 0.05) < loss


def test_the_signed_field_pushes_a_path_deep_inside_the_box_out_and_equals_the_unsigned_outside():
    """A path through the middle of the 1 m box: the unsigned field is 0 there, so its hinge is
    flat (no gradient); the signed one is negative, its hinge costs more and the gradient of a
    joint left of the box's centre points to -x (the nearer side), right of it to +x."""
    import dataclasses
    signed = dataclasses.replace(SPEC, signed=True)
    basis = ground_basis(FLOOR)
    f_u, origin = obstacle_field(_room(), FLOOR, basis, SPEC)
    f_s, _ = obstacle_field(_room(), FLOOR, basis, signed)
    free = f_u > 0
    assert np.array_equal(f_s[free], f_u[free]), "outside the obstacles both fields agree"
    assert f_s.min() < -0.2 and (f_s[~free] <= 0).all()

    def batch(X, spec):
        b = _batch(X)
        b["bev"] = torch.tensor(obstacle_field(_room(), FLOOR, basis, spec)[0]).expand_as(b["bev"])
        return b

    grads = {}
    for name, spec in (("unsigned", SPEC), ("signed", signed)):
        X = _walker(0.0, 3.65, 3.85, T=8, pelvis=0.5)[:, :, :2].repeat(1, 1, 2, 1)  # ankle + pelvis, twice
        X[:, :, 2:, 0] += 0.15  # the copies 15 cm right of the centre
        X[:, :, :2, 0] -= 0.15
        X.requires_grad_(True)
        loss = clearance(X, batch(X, spec), spec, 0.1, 0.05)
        loss.backward()
        grads[name] = (float(loss), X.grad[..., 0])
    assert grads["unsigned"][1].abs().max() == 0, "unsigned: no push inside the box"
    loss, gx = grads["signed"]
    assert loss > grads["unsigned"][0]
    assert (gx[:, :, :2] > 0).all() and (gx[:, :, 2:] < 0).all(), "descent moves each joint to its nearer side"


def test_sitting_on_the_seat_is_clear_and_standing_in_it_is_not():
    """A pelvis 0.55 m high over a 0.45 m seat top (the bone radius above it) is clear; at 0.3 m,
    inside the seat, it is not."""
    points = _room(box_top=0.45)
    seat = _walker(0.0, 3.4, 3.6, T=4, pelvis=0.55)[:, :, 1:2]  # the pelvis only
    inside = _walker(0.0, 3.4, 3.6, T=4, pelvis=0.3)[:, :, 1:2]
    d_seat = field_distance(seat, *_args(seat, points), SPEC, 0.05)
    d_in = field_distance(inside, *_args(inside, points), SPEC, 0.05)
    assert float(d_seat.min()) > 0.1 and float(d_in.max()) < 0.05


def _args(X, points):
    b = _batch(X, points)
    return b["floor"], b["ground"], b["bev"], b["bev_origin"]


def test_floor_contact_costs_sinking_and_floating_and_nothing_at_ankle_height():
    X = _walker(1.2)
    floor = torch.tensor(FLOOR).expand(1, 4)
    assert torch.allclose(heights(X, floor)[0, :, 0], torch.tensor(0.08))
    assert float(floor_contact(X, floor, 0.06, 0.10)) == 0.0
    down, up = X + torch.tensor([0.0, 0.2, 0.0]), X - torch.tensor([0.0, 0.3, 0.0])  # y down: +y sinks
    assert abs(float(floor_contact(down, floor, 0.06, 0.10)) - 0.18) < 1e-5
    assert abs(float(floor_contact(up, floor, 0.06, 0.10)) - 0.28) < 1e-5
    assert float(floor_contact(X, torch.full((1, 4), float("nan")), 0.06, 0.10)) == 0.0, "unknown floor: skipped"


def test_skating_costs_a_sliding_foot_on_the_floor_only():
    """The stick walker's ankle (joint 0) 8 cm above the floor slides at 5 m / 31 frames x 30 fps
    = 4.84 m/s: in contact, it costs its speed above 0.25 m/s; lifted 20 cm, or planted, nothing."""
    floor = torch.tensor(FLOOR).expand(1, 4)
    X = _walker(1.2)  # slides along z with the body
    cost = foot_skating(X, floor, [0], 30.0, 0.13, 0.25)
    want = torch.sigmoid(torch.tensor(5.0)) * (5.0 / 31 * 30 - 0.25)  # contact weight sigmoid((0.13 - 0.08) / 0.01)
    assert abs(float(cost) - float(want)) < 1e-4, float(cost)
    lifted = X - torch.tensor([0.0, 0.2, 0.0])  # y down: -y lifts
    assert float(foot_skating(lifted, floor, [0], 30.0, 0.13, 0.25)) < 1e-4
    planted = X.clone()
    planted[:, :, 0] = X[:, :1, 0]  # the ankle stays where it started
    assert float(foot_skating(planted, floor, [0], 30.0, 0.13, 0.25)) == 0.0
    vertical = X.clone()  # stamping up and down in place: not along the floor
    vertical[:, :, 0, 2] = X[0, 0, 0, 2]
    vertical[:, :, 0, 1] = 1.42 + 0.01 * torch.sin(torch.arange(32.0))
    assert float(foot_skating(vertical, floor, [0], 30.0, 0.13, 0.25)) == 0.0
    Xg = X.clone().requires_grad_(True)
    foot_skating(Xg, floor, [0], 30.0, 0.13, 0.25).backward()
    # descent moves the first frame forward and the last one back: a shorter slide
    assert float(Xg.grad[0, 0, 0, 2]) < 0 and float(Xg.grad[0, -1, 0, 2]) > 0
    assert float(foot_skating(X, torch.full((1, 4), float("nan")), [0], 30.0, 0.13, 0.25)) == 0.0


def test_ground_velocities_are_level_up_to_the_vertical_scale():
    B = torch.tensor(ground_basis(FLOOR))[None]
    v = torch.tensor([[[0.05, 0.04, 0.06]]])
    out = ground_velocities(v, B, 0.1)
    assert torch.allclose(out, torch.tensor([[[0.05, -0.006, 0.04]]]), atol=1e-7)  # x, up (-y) x 0.1, forward z
    nan = torch.full((1, 3, 3), float("nan"))
    assert torch.equal(ground_velocities(v, nan, 0.1), v), "unknown floor: the camera-frame outputs"


def test_a_mirrored_window_has_the_mirrored_field():
    """Flip augmentation: x -> -x of the scene points and the floor gives the field that the
    mirrored path reads as the original path reads the original."""
    pts = _room()
    pts[:, 0] += 0.3  # the box off-centre, so that the mirror is another room
    X = _walker(-0.7)
    Xm = X * torch.tensor([-1.0, 1.0, 1.0])
    pm = pts * np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    d = field_distance(X, *_args(X, pts), SPEC, 0.05)
    dm = field_distance(Xm, *_args(Xm, pm), SPEC, 0.05)
    assert np.allclose(mirror_floor(FLOOR), FLOOR)  # a level camera's floor has no x part
    assert float((d - dm).abs().max()) < SPEC.cell


def test_the_bev_patch_shows_the_box_ahead_of_the_start_root():
    """A start root 1.5 m in front of the box: the patch's rows ahead (e2 > 0) hold the box's
    front 1.5 m away, its rows behind are free; the input network starts at zero."""
    root = torch.tensor([[0.0, 0.6, 1.5]])
    b = dict(_batch(root[:, None, None]), start_root=root)
    p = bev_patch(b, SPEC, 32, 2.4, 0.3)[0, 0]  # rows along e2 (forward), columns along e1
    r = torch.linspace(-2.4, 2.4, 32)
    ahead = p[(r > 1.6) & (r < 2.3)][:, r.abs() < 0.4]
    assert float(ahead.max()) == 0.0, "the box"
    assert float(p[r < -0.5].min()) == 1.0, "nothing behind the start (clipped at 1 m)"
    assert float(p[(r > 0.6) & (r < 1.2)][:, r.abs() < 0.3].max()) < 1.0  # within a metre of the box front
    assert torch.equal(BevInput(8, 32)(p[None, None]), torch.zeros(1, 8))
    unknown = dict(b, floor=torch.full((1, 4), float("nan")))
    assert torch.equal(bev_patch(unknown, SPEC, 32, 2.4, 0.3), torch.ones(1, 1, 32, 32))


def test_the_other_view_control_swaps_the_image_and_the_obstacle_field_only():
    a = {"rgb": torch.zeros(2, 3), "bev": torch.zeros(2, 4), "bev_origin": torch.zeros(2, 2), "init_pose": torch.zeros(2, 5)}
    p = {k: torch.ones_like(v) for k, v in a.items()}
    out = with_scene_of(a, p)
    assert all(torch.equal(out[k], p[k]) for k in ("rgb", "bev", "bev_origin")) and torch.equal(out["init_pose"], a["init_pose"])
    assert set(with_scene_of({"rgb": a["rgb"]}, p)) == {"rgb"}, "a model without the bird's-eye input: the image only"


def _line(speed: float, T: int = 16, fps: float = 30.0, climb: float = 0.0) -> torch.Tensor:
    """(T, 3) a straight root path along +x at ``speed`` m/s, rising ``climb`` m/s (up is -y)."""
    t = torch.arange(1, T + 1, dtype=torch.float32) / fps
    return torch.stack([speed * t, -climb * t, torch.zeros(T)], -1)


def test_pace_is_the_distance_between_sorted_floor_speeds_and_ignores_climbing():
    floor = torch.tensor(FLOOR).expand(3, 4).clone()
    paths = lambda speeds, climb=0.0: torch.stack([_line(v, climb=climb) for v in speeds])  # noqa: E731
    real = paths((0.5, 0.3, 0.1))
    assert float(pace(paths((0.1, 0.3, 0.5)), real, floor, 30.0)) < 1e-3, "the same speeds in another order"
    assert float(pace(paths((0.1, 0.3, 0.5), climb=0.2), real, floor, 30.0)) < 1e-3, "climbing is not pace"
    slow = paths((0.05, 0.15, 0.25)).requires_grad_(True)
    loss = pace(slow, real, floor, 30.0)
    assert abs(float(loss.detach()) - 0.15) < 1e-3
    loss.backward()
    assert float(slow.grad[:, -1, 0].max()) < 0 < float(slow.grad[:, 0, 0].min()), "pushed to cover more ground"
    floor[0] = float("nan")  # unknown floor: the row is left out (fakes 0.15, 0.25 against reals 0.3, 0.1)
    assert abs(float(pace(slow.detach(), real, floor, 30.0)) - 0.05) < 1e-3
    assert float(pace(slow.detach(), real, torch.full_like(floor, float("nan")), 30.0)) == 0.0


def test_reach_is_the_distance_between_sorted_net_displacements_not_path_lengths():
    floor = torch.tensor(FLOOR).expand(2, 4)
    real = torch.stack([_line(0.3), _line(0.6)])  # 16 frames at 30 fps: 0.16 m and 0.32 m from the start
    there_and_back = torch.cat([_line(0.6)[:8], _line(0.6)[:8].flip(0)])  # as fast, ends near the start
    fake = torch.stack([_line(0.6), there_and_back]).requires_grad_(True)
    assert float(reach(torch.stack([_line(0.6), _line(0.3)]), real, floor)) < 1e-3, "another order"
    loss = reach(fake, real, floor)
    assert abs(float(loss.detach()) - (0.16 - 0.02) / 2) < 2e-3, float(loss.detach())
    assert float(pace(fake.detach(), real, floor, 30.0)) > 0.1, "pace sees only the speed"
    loss.backward()
    assert float(fake.grad[1, -1, 0]) < 0 and float(fake.grad[:, :-1].abs().sum()) == 0.0, "only the end point pulls"


def test_jitter_gap_is_the_distance_between_sorted_accelerations_frame_by_frame():
    T, fps, d = 10, 30.0, 0.001
    t = torch.arange(T, dtype=torch.float32)[:, None]
    walk = lambda v: torch.stack([torch.zeros(T, 3), torch.cat([v * t, torch.zeros(T, 2)], 1),  # noqa: E731
                                  torch.cat([torch.zeros(T, 1), -v * t, torch.zeros(T, 1)], 1)], 1)
    real = torch.stack([walk(0.0625), walk(0.125)])  # (2, T, 3 joints, 3): the root at 0, straight swings (exact)
    assert float(jitter_gap(real.flip(0), real, fps)) < 1e-6, "the same motions in another order"
    shake = torch.zeros_like(real)
    shake[0, :, 1, 0] = d * (-1.0) ** t[:, 0]  # joint 1 of the first motion shakes +-1 mm
    fake = (real + shake).requires_grad_(True)
    loss = jitter_gap(fake, real, fps)
    # the shaken joint's second difference is 4 mm a frame^2 (3.6 m/s^2) against the real 0, in one
    # of the two motions and one of the three joints
    assert abs(float(loss.detach()) - 4 * d * fps ** 2 / 2 / 3) < 1e-4, float(loss.detach())
    loss.backward()
    assert bool(torch.isfinite(fake.grad).all()), "a still root joint has no acceleration to differentiate"
    assert float((fake.grad * shake).sum()) > 0, "a step against the gradient shakes less"
    assert float(fake.grad[1].abs().sum()) == 0.0 and float(fake.grad[0, :, 2].abs().sum()) == 0.0
    assert float(jitter_gap(fake[:, :2].detach(), real[:, :2], fps)) == 0.0, "no acceleration in 2 frames"
    # a pop at the first frame is not paid for by stillness later: real, a constant acceleration c;
    # fake, the same mean acceleration all in the first frame (a kink, straight after it)
    c, tt = 0.001, t[:, 0]
    steady, pop = torch.zeros(1, T, 3, 3), torch.zeros(1, T, 3, 3)
    steady[0, :, 1, 0] = c * tt ** 2 / 2
    pop[0, :, 1, 0] = (T - 2) * c * (tt - 1).clamp(min=0)
    gap = float(jitter_gap(pop, steady, fps))  # frame 1: |8c - c|, frames 2-8: |0 - c|; one joint of 3
    assert abs(gap - (7 + 7) * c * fps ** 2 / (T - 2) / 3) < 1e-4, gap


def test_clearance_on_the_path_moves_the_path_not_the_body_and_pace_is_logged(tiny_synth, tmp_path):
    """SGMModule.scene_objective: with clearance_moves=all the hinge's gradient reaches the poses
    and the path; with path only the path (the poses are held); pace_weight adds pace() of the
    fakes against the batch's real paths."""
    from helpers import compose_cfg

    from sgm.training.module import real_motion
    from sgm.training.train import make_datamodule, make_module

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "model.scene_terms.clearance_weight=1",
                      "model.scene_terms.margin=5")  # 5 m: every joint is within the margin of some obstacle
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None)
    batch = next(iter(dm.train_dataloader()))
    assert bool(torch.isfinite(batch["floor"]).all())
    real = real_motion(batch)
    grads = {}
    for moves in ("all", "path"):
        m.scene_terms["clearance_moves"] = moves
        traj, poses = real.traj.clone().requires_grad_(True), real.poses.clone().requires_grad_(True)
        logs = {}
        m.scene_objective(Motion(real.velocities, traj, poses), batch, traj.shape[0], 1, None, logs).backward()
        assert float(logs["gen/clearance"]) > 0
        grads[moves] = (float(traj.grad.abs().sum()), 0.0 if poses.grad is None else float(poses.grad.abs().sum()))
    assert grads["all"][0] > 0 and grads["all"][1] > 0
    assert grads["path"][0] > 0 and grads["path"][1] == 0.0
    # clearance_body_frames: the same hinge value; the poses' gradient on the first frames only,
    # equal there to "all"'s, and the path's gradient is the same as with path
    seen = {}
    for moves, nb in (("all", 0), ("path", 0), ("path", 3)):
        m.scene_terms.update(clearance_moves=moves, clearance_body_frames=nb)
        traj, poses = real.traj.clone().requires_grad_(True), real.poses.clone().requires_grad_(True)
        logs = {}
        m.scene_objective(Motion(real.velocities, traj, poses), batch, traj.shape[0], 1, None, logs).backward()
        seen[moves, nb] = (logs["gen/clearance"], traj.grad, poses.grad)
    (v_all, t_all, p_all), (v_path, t_path, _), (v_body, t_body, p_body) = seen.values()
    assert float(v_body) == float(v_path) == float(v_all)
    assert float(p_body[:, 3:].abs().sum()) == 0.0 and float(p_body[:, :3].abs().sum()) > 0
    assert torch.allclose(p_body[:, :3], p_all[:, :3]) and torch.allclose(t_body, t_path)
    m.scene_terms.update(clearance_body_frames=0)
    m.scene_terms.update(clearance_weight=0.0, pace_weight=2.0, reach_weight=3.0)
    slow = real._replace(traj=real.traj * 0.5)
    logs = {}
    total = m.scene_objective(slow, batch, slow.traj.shape[0], 1, None, logs)
    expected = pace(slow.traj, real.traj, batch["floor"], m.fps)
    far = reach(slow.traj, real.traj, batch["floor"])
    assert float(expected) > 0 and torch.allclose(logs["gen/pace"], expected) and torch.allclose(logs["gen/reach"], far)
    assert torch.allclose(total, 2 * expected + 3 * far)
    # the jitter term: frame 0 is the initial pose, so the real motion itself costs nothing
    m.scene_terms.update(pace_weight=0.0, reach_weight=0.0, jitter_weight=1.5)
    logs = {}
    assert float(m.scene_objective(real, batch, real.poses.shape[0], 1, None, logs)) < 1e-4
    shaky = real._replace(poses=real.poses + 0.002 * torch.randn_like(real.poses))
    logs = {}
    total = m.scene_objective(shaky, batch, real.poses.shape[0], 1, None, logs)
    expected = jitter_gap(torch.cat([batch["init_pose"][:, None], shaky.poses], 1), batch["poses"], m.fps)
    assert float(expected) > 0.5 and torch.allclose(logs["gen/jitter"], expected) and torch.allclose(total, 1.5 * expected)


def test_path_terms_on_the_trajectory_generator_stop_before_the_shared_features(tiny_synth, tmp_path):
    """path_terms_train=trajectory_generator: own_path is generate's path for the same latent,
    and the path-only clearance and pace on it train the trajectory generator's own weights and
    none of the scene encoder, the bird's-eye CNN or the pose generator; with ``all`` (path None)
    the same terms reach the encoder and the CNN."""
    from helpers import compose_cfg

    from sgm.training.train import make_datamodule, make_module

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=m", "model.scene_terms.clearance_weight=1",
                      "model.scene_terms.margin=5", "model.scene_terms.clearance_moves=path",
                      "model.scene_terms.pace_weight=1", "model.scene_terms.ground_frame=true",
                      "model.scene_terms.bev_input=true", "model.scene_terms.path_terms_train=trajectory_generator")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None)
    with torch.no_grad():  # zero-initialised heads would pass no gradient to what lies before them
        m.bev_net.out.weight.normal_(0, 0.1)
        m.traj_gen.out.weight.normal_(0, 0.1)
    batch = next(iter(dm.train_dataloader()))
    B = batch["rgb"].shape[0]
    parts = {"traj_gen": m.traj_gen, "pose_gen": m.pose_gen, "encoder": m.encoder, "bev_net": m.bev_net}
    norms = {}
    for mode in ("trajectory_generator", "all"):
        m.zero_grad(set_to_none=True)
        feature = m.scene_feature(m.encoder(batch["rgb"]).feature, batch)
        z = m.traj_gen.sample_latent(B, torch.Generator().manual_seed(0))
        fake = m.generate(feature, batch["init_pose"], ground=batch["ground"], traj_latent=z)
        path = m.own_path(feature, batch["init_pose"], 1, z, batch["ground"]) if mode != "all" else None
        if path is not None:
            assert torch.allclose(path[1], fake.traj, atol=1e-6) and torch.allclose(path[0], fake.velocities, atol=1e-6)
        logs = {}
        m.scene_objective(fake, batch, B, 1, None, logs, path).backward()
        assert float(logs["gen/clearance"]) > 0 and float(logs["gen/pace"]) > 0
        norms[mode] = {n: sum(float(p.grad.abs().sum()) for p in part.parameters() if p.grad is not None)
                       for n, part in parts.items()}
    own, shared = norms["trajectory_generator"], norms["all"]
    assert own["traj_gen"] > 0 and own["encoder"] == own["bev_net"] == own["pose_gen"] == 0.0, own
    assert shared["traj_gen"] > 0 and shared["encoder"] > 0 and shared["bev_net"] > 0 and shared["pose_gen"] == 0.0, shared


@pytest.mark.parametrize("override, message", [
    ("model.scene_terms.path_terms_train=critics",
     "model.scene_terms.path_terms_train: expected all or trajectory_generator, got 'critics'"),
    ("ablation=csgn_split model.scene_terms.path_terms_train=trajectory_generator",
     "path_terms_train=trajectory_generator needs a trajectory generator of its own"),
    ("model.scene_terms.path_terms_train=trajectory_generator model.scene_terms.clearance_weight=1",
     "the clearance hinge needs clearance_moves=path \\(got 'all'\\)"),
    ("model.scene_terms.floor_low=0.2", "model.scene_terms.floor_low=0.2 must be below floor_high=0.1"),
    ("model.scene_terms.margin=0", "model.scene_terms.margin"),
    ("model.scene_terms.bev.levels=1", "model.scene_terms.bev: need"),
    ("model.scene_terms.ground_frame=3", "model.scene_terms.ground_frame: expected true or false, got 3"),
    ("model.scene_terms.ground_heading=true", "ground_heading=true turns the ground frame's axes: it needs "
     "model.scene_terms.ground_frame=true"),
    ("model.scene_terms.skate_weight=-1", "model.scene_terms.skate_weight must be >= 0"),
    ("model.scene_terms.skate_height=0", "model.scene_terms.skate_height"),
    ("model.scene_terms.negatives=1", "model.scene_terms.negatives=1 must be below 1"),
    ("model.scene_terms.negatives=-0.1", "model.scene_terms.negatives must be >= 0"),
    ("model.scene_terms.negatives_min_yaw=200", "model.scene_terms.negatives_min_yaw=200 must be at most 180"),
    ("model.scene_terms.bev.signed=2", "model.scene_terms.bev.signed: expected true or false, got 2"),
    ("model.scene_terms.judge_weight=-1", "model.scene_terms.judge_weight must be >= 0"),
    ("model.scene_terms.pace_weight=-1", "model.scene_terms.pace_weight must be >= 0"),
    ("model.scene_terms.reach_weight=-1", "model.scene_terms.reach_weight must be >= 0"),
    ("model.scene_terms.jitter_weight=-1", "model.scene_terms.jitter_weight must be >= 0"),
    ("model.scene_terms.clearance_moves=hands", "model.scene_terms.clearance_moves: expected all or path, got 'hands'"),
    ("model.scene_terms.clearance_body_frames=-1", "model.scene_terms.clearance_body_frames must be >= 0, got -1"),
    ("ablation=mdp ablation.depth=false model.critic.proj_depth=true", "model.critic.proj_depth=true needs ablation.depth"),
])
def test_bad_scene_terms_are_one_line(tiny_synth, tmp_path, override, message):
    from helpers import compose_cfg

    from sgm.errors import ConfigError
    from sgm.training.train import validate_config

    with pytest.raises(ConfigError, match=message.replace("[", r"\[")) as info:
        validate_config(compose_cfg(tiny_synth, tmp_path, *override.split()))
    assert "\n" not in str(info.value)


def test_training_with_the_scene_terms_logs_them_and_keeps_paths_level(tiny_synth, tmp_path):
    """Two batches with every scene term on: the batch carries the fields, the terms are logged,
    the bird's-eye input network is EMA-averaged with the generators, and with the ground frame
    (turned to the initial pose's heading) the generated paths climb at most alpha x vertical_scale per frame."""
    from helpers import compose_cfg

    from sgm.data.datamodule import WindowDataset
    from sgm.data.windows import WindowSpec
    from sgm.eval import load_model
    from sgm.training.train import train

    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=m", "max_batches=2", "trainer.limit_val_batches=0",
                            "sample_sheet=false", "quick_eval.windows=0", "logger=csv",
                            "model.scene_terms.clearance_weight=1", "model.scene_terms.floor_weight=1",
                            "model.scene_terms.skate_weight=1",
                            "model.scene_terms.ground_frame=true", "model.scene_terms.ground_heading=true",
                            "model.scene_terms.bev_input=true"))
    csv = next((tmp_path / "run").rglob("metrics.csv")).read_text().splitlines()
    assert "train/gen/clearance" in csv[0] and "train/gen/floor" in csv[0] and "train/gen/skate" in csv[0]
    model = load_model(res["checkpoint"])
    assert "bev_net" in model.generator_names and "bev_net" in model.ema
    ds = WindowDataset(tiny_synth, "val", WindowSpec(65, 5, None, 32), bev=model.bev_spec)
    batch = {k: v[None] for k, v in ds[0].items()}
    out = model.sample(batch, 4, seed=0)
    climb = (torch.diff(out["traj"], dim=2, prepend=torch.zeros_like(out["traj"][:, :, :1])) * batch["floor"][:, None, None, :3]).sum(-1)
    alpha, scale = float(model.hparams.model["alpha"]), float(model.scene_terms["vertical_scale"])
    assert float(climb.abs().max()) <= alpha * scale + 1e-6


def _walk(n: int = 6, T: int = 16) -> tuple[Motion, torch.Tensor]:
    """Walks from a start root 1.5 m above nothing in particular: each straight along a random
    horizontal direction (OpenCV: up is -y), standing bodies whose neck is straight above the
    ankles, and the start roots."""
    g = torch.Generator().manual_seed(0)
    ang = torch.rand(n, generator=g) * 6.28
    step = torch.stack([torch.cos(ang), torch.zeros(n), torch.sin(ang)], -1) * 0.04  # metres / frame
    vel = step[:, None].expand(n, T, 3).clone()
    poses = torch.randn(n, T, GTA19.num_joints, 3, generator=g) * 0.1
    neck, feet = GTA19.index("neck"), [GTA19.index("left_ankle"), GTA19.index("right_ankle")]
    poses[:, :, neck] = torch.tensor([0.0, -0.6, 0.0])
    poses[:, :, feet] = torch.tensor([0.0, 0.9, 0.0])
    return Motion(vel, vel.cumsum(1), poses), torch.tensor([[0.3, 0.6, 4.0]]).expand(n, 3)


@pytest.mark.parametrize("floor", [torch.tensor(FLOOR), torch.full((4,), float("nan"))], ids=["floor", "no floor"])
def test_scene_negatives_turn_real_walks_by_at_least_the_minimum_yaw_and_keep_heights_and_speeds(floor):
    real, start = _walk()
    n = real.traj.shape[0]
    out = turned_negatives(real, floor.expand(n, 4), "GTA19", 90.0, torch.Generator().manual_seed(1))
    X = lambda m: m.poses + (start[:, None] + m.traj)[:, :, None]  # noqa: E731
    # about the vertical (-y, the floor's normal or the body's ankles -> neck) through the start root
    assert torch.allclose(X(out)[..., 1], X(real)[..., 1], atol=1e-5), "heights kept"
    assert torch.allclose(out.velocities.norm(dim=-1), real.velocities.norm(dim=-1), atol=1e-6), "speeds kept"
    assert torch.allclose(out.traj, out.velocities.cumsum(1), atol=1e-5), "the trajectory is its velocities' sum"
    a, b = real.traj[:, -1, [0, 2]], out.traj[:, -1, [0, 2]]
    cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))
    assert float(cos.max()) <= 1e-5, "every walk turned by 90 degrees or more"
    out0 = turned_negatives(real, floor.expand(n, 4), "GTA19", 0.0, torch.Generator().manual_seed(1))
    assert not torch.allclose(out0.traj, out.traj), "the minimum yaw bounds the draw"


def test_scene_negatives_replace_the_last_fakes_of_the_scene_critics_only(tiny_synth, tmp_path, monkeypatch):
    """With model.scene_terms.negatives = 0.5 the projection and context critics see the turned
    real motions of the batch's last rows in place of those rows' fakes; the trajectory and pose
    critics see only fakes. Spied: negatives equal to the real rows give a gap of exactly 0."""
    from helpers import compose_cfg

    from sgm.training.module import real_motion
    from sgm.training.train import make_datamodule, make_module

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", "model.scene_terms.negatives=0.5")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    m = make_module(cfg, dm, None)
    batch = next(iter(dm.train_dataloader()))
    B, real = batch["rgb"].shape[0], real_motion(batch)
    enc = m.encoder(batch["rgb"])
    ctx = m._context(batch, enc.feature.detach(), enc.depth.detach())
    neg = m.scene_negatives(batch, real)
    n = neg.traj.shape[0]
    assert n == min(round(0.5 * B), B - 1) >= 1
    floor, start = batch["floor"][-n:], batch["start_root"][-n:]
    X = lambda mo: mo.poses + (start[:, None] + mo.traj)[:, :, None]  # noqa: E731
    tail = Motion(*(x[-n:] for x in real))
    assert torch.allclose(heights(X(neg), floor), heights(X(tail), floor), atol=1e-4)
    assert not torch.allclose(neg.traj, tail.traj, atol=1e-3), "turned"
    logs = {}
    m.critic_objective(batch, ctx, real, logs)
    assert {k for k in logs if k.endswith("neg_gap")} == {"critic/proj/neg_gap", "critic/context/neg_gap"}
    monkeypatch.setattr(m, "scene_negatives", lambda b, r: Motion(*(x[-n:] for x in r)))
    logs = {}
    m.critic_objective(batch, ctx, real, logs)
    for name in ("proj", "context"):
        assert float(logs[f"critic/{name}/neg_gap"]) == 0.0, "the last rows are the negatives"
        assert float(logs[f"critic/{name}/wdist"]) != 0.0
    cfg0 = compose_cfg(tiny_synth, tmp_path, "ablation=mdpc")
    assert make_module(cfg0, dm, None).scene_negatives(batch, real) is None, "off by default"
    cfg_m = compose_cfg(tiny_synth, tmp_path, "ablation=md", "model.scene_terms.negatives=0.5")
    assert make_module(cfg_m, dm, None).scene_negatives(batch, real) is None, "no scene critic, nothing drawn"


def test_training_with_negatives_and_the_depth_cue_logs_the_gaps(tiny_synth, tmp_path):
    """Two mdpc batches with scene negatives, the projection critic's depth cue and the scene
    judge: both scene critics log the real rows' score above their turned copies, the judge logs
    its loss and pair accuracy, and the checkpoint's projection critic and judge read depth."""
    from helpers import compose_cfg

    from sgm.eval import load_model
    from sgm.training.train import train

    res = train(compose_cfg(tiny_synth, tmp_path, "ablation=mdpc", "max_batches=2", "trainer.limit_val_batches=0",
                            "sample_sheet=false", "quick_eval.windows=0", "logger=csv",
                            "model.scene_terms.negatives=0.5", "model.critic.proj_depth=true",
                            "model.scene_terms.judge_weight=0.5"))
    header = next((tmp_path / "run").rglob("metrics.csv")).read_text().splitlines()[0].split(",")
    assert {"train/critic/proj/neg_gap", "train/critic/context/neg_gap"} <= set(header)
    assert {"train/judge/loss", "train/judge/pair_acc", "train/gen/judge"} <= set(header)
    assert not any(h.startswith(("train/critic/traj/neg", "train/critic/pose/neg")) for h in header)
    model = load_model(res["checkpoint"])
    assert model.critics["proj"].depth_cue and model.judge.depth_cue, "the judge reads what D_proj reads"
    from sgm.data.datamodule import WindowDataset
    from sgm.data.windows import WindowSpec
    from sgm.eval.critic_check import critic_check

    hp = model.hparams
    spec = WindowSpec(int(hp.window_length), int(hp.data["window_step"]), hp.data["crop_px"], int(hp.crop_size))
    check = critic_check(model, WindowDataset(tiny_synth, "train", spec), windows=6)
    assert set(check["critics"]) == {"traj", "pose", "proj", "context", "judge"}


def test_the_scene_judge_learns_real_against_turned_and_never_reads_a_fake(tiny_synth, tmp_path, monkeypatch):
    """model.scene_terms.judge_weight > 0 (without the projection critic): the judge's loss is
    finite when every generated motion is NaN (it reads only real motions and their turned
    copies), a few of its own steps teach it to score a batch's real rows above their turned
    copies, and the generator's term reaches the trajectory generator."""
    from helpers import compose_cfg

    from sgm.training.module import real_motion
    from sgm.training.train import make_datamodule, make_module

    cfg = compose_cfg(tiny_synth, tmp_path, "ablation=md", "model.scene_terms.judge_weight=1")
    dm = make_datamodule(cfg)
    dm.setup("fit")
    torch.manual_seed(0)  # the judge's initial weights: not whatever earlier tests left in the global generator
    m = make_module(cfg, dm, None)
    assert "proj" not in m.critics and "judge" in dict(m.named_children())
    assert not any(p is q for p in m.configure_optimizers()[0].param_groups[0]["params"] for q in m.judge.parameters())
    batch = next(iter(dm.train_dataloader()))
    real = real_motion(batch)
    enc = m.encoder(batch["rgb"])
    ctx = m._context(batch, enc.feature.detach(), enc.depth.detach())
    nan = lambda *a, **k: Motion(*(torch.full_like(x, float("nan")) for x in real))  # noqa: E731
    monkeypatch.setattr(m, "generate", nan)
    logs = {}
    m.critic_objective(batch, ctx, real, logs)
    assert not torch.isfinite(logs["critic/traj/loss"]) and torch.isfinite(logs["judge/loss"])
    monkeypatch.undo()

    opt = torch.optim.Adam(m.judge.parameters(), lr=2e-3)
    first = None
    for _ in range(150):
        logs = {}
        loss = m.judge_objective(batch, ctx, real, logs)
        first = float(loss) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    accs = []
    with torch.no_grad():  # over fresh turned draws: one batch of a few rows is a noisy share
        for _ in range(20):
            m.judge_objective(batch, ctx, real, logs)
            accs.append(float(logs["judge/pair_acc"]))
    acc = float(np.mean(accs))
    assert float(loss) < 0.5 * first and acc >= 0.8, (float(loss), first, acc)

    m.zero_grad()
    fake = m.generate(enc.feature, batch["init_pose"], ground=batch.get("ground"))
    logs = {}
    m.scene_objective(fake, batch, fake.traj.shape[0], 1, ctx._replace(feature=enc.feature), logs).backward()
    assert "gen/judge" in logs
    assert sum(float(p.grad.abs().sum()) for p in m.traj_gen.parameters() if p.grad is not None) > 0


def test_the_scene_experiment_is_the_scene_probes_recipe():
    """experiment=cpu_budget_scene is the main job's recipe plus round 8's scene terms, round 13's
    schedule, round 14's path term, round 16's body frames and round 17's EMA decay: the command lines
    docs/results/scene_probes.md records for V_path100_pace, R_ramp10 (x1 -> x10 over batches
    800-1,200), P_divpath10 (the mode-seeking term on the path alone from batch 800, x1 -> x10),
    B_body8 (clearance_body_frames=8 from batch 800) and E_ema995 (model.ema.decay=0.995), the
    path term and body frames in the schedule form that
    test_switching_a_term_by_schedule_equals_switching_it_on_resume checks, and it passes
    sgm-train's checks."""
    from omegaconf import OmegaConf

    from sgm.config import compose
    from sgm.training.train import check_scene_terms

    named = compose("train", ["experiment=cpu_budget_scene"])
    spelled = compose("train", ["experiment=cpu_budget", "model.scene_terms.ground_frame=true",
                                "model.scene_terms.floor_weight=10", "model.scene_terms.bev_input=true",
                                "model.scene_terms.skate_weight=2", "model.scene_terms.bev.signed=true",
                                "model.scene_terms.clearance_moves=path", "model.scene_terms.pace_weight=5",
                                "model.scene_terms.clearance_weight=100",
                                "model.weight_schedules.clearance=[[800,1.0],[1200,10.0]]",
                                "model.loss.path_diversity_weight=1",
                                "model.weight_schedules.diversity=[[799,1.0],[800,0.0]]",
                                "model.weight_schedules.path_diversity=[[799,0.0],[800,1.0],[1200,10.0]]",
                                "model.scene_terms.clearance_body_frames=8",
                                "model.weight_schedules.clearance_body=[[799,0.0],[800,1.0]]",
                                "model.ema.decay=0.995",
                                "max_batches=1600", "trainer.max_time=00:06:00:00", "data.root=data/synth_views"])
    assert OmegaConf.to_container(named) == OmegaConf.to_container(spelled)
    assert named.model.scene_terms != compose("train", ["experiment=cpu_budget"]).model.scene_terms
    check_scene_terms(named)
