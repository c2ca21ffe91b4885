"""Planned human motions in a synthetic scene: walk, stand, turn, sit down, sit, stand up.

A ``MotionBuilder`` appends per-frame body controls (``body.BodyControls``) segment by
segment; ``generate_motion`` strings segments into a sequence: start on free floor in view,
then a few legs whose goal is a free floor point (through a random intermediate waypoint,
so one start and goal admit different paths), a seat to sit on, or standing still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sgm.data.format import ACTIONS
from sgm.data.synth.body import BodyControls, BodyShape, build_joints
from sgm.data.synth.checks import min_clearance
from sgm.data.synth.planner import plan_path, resample, speed_profile
from sgm.data.synth.scenes import GRID_RES, ROOT_CLEARANCE, Scene, Seat, View

ACT = {a: i for i, a in enumerate(ACTIONS)}
SPEED_RANGE = (0.6, 1.6)  # cruise speeds (m/s)
PATH_CLEARANCE = ROOT_CLEARANCE - 0.04  # smoothed paths may cut 4 cm into the grid's margin
BONE_MARGIN = 0.045 + 0.005  # generated motions keep bones this far from boxes and walls


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class MotionBuilder:
    """Accumulates per-frame controls; keeps the gait phase and pose continuous."""

    def __init__(self, shape: BodyShape, start_xy: np.ndarray, heading: float, fps: float,
                 rng: np.random.Generator):
        self.shape, self.fps, self.rng = shape, fps, rng
        self.xy = np.asarray(start_xy, dtype=np.float64)
        self.heading = float(heading)
        self.phase = 0.0
        self.t = 0.0
        self.frames: dict[str, list[np.ndarray]] = {k: [] for k in
                                                    ("pelvis", "heading", "lean", "ankles", "arm", "elbow", "twist", "action")}

    # -- helpers -----------------------------------------------------------------------------
    def _append(self, pelvis, heading, lean, ankles, arm, elbow, twist, action):
        n = len(heading)
        for k, v in (("pelvis", pelvis), ("heading", heading), ("lean", lean), ("ankles", ankles),
                     ("arm", arm), ("elbow", elbow), ("twist", twist)):
            self.frames[k].append(np.asarray(v, dtype=np.float64))
        self.frames["action"].append(np.full(n, ACT[action], np.int8))
        self.t += n / self.fps

    def _feet(self, xy, heading, fwd_offsets, lifts):
        """Ankle targets (n, 2, 3) from body-frame forward offsets and lifts [left, right]."""
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        lat = np.array([1.0, -1.0])[None] * self.shape.hip_half_width
        x = xy[:, None, 0] + c * fwd_offsets - s * lat
        y = xy[:, None, 1] + s * fwd_offsets + c * lat
        z = self.shape.ankle_height + lifts
        return np.stack([x, y, z], axis=-1)

    def standing_height(self, amplitude=0.0):
        sh = self.shape
        return sh.ankle_height + sh.hip_drop + np.sqrt((0.97 * sh.leg) ** 2 - amplitude ** 2)

    # -- segments ----------------------------------------------------------------------------
    def walk(self, positions: np.ndarray) -> None:
        """Walk along timed positions (n, 2) at self.fps; heading follows the path tangent."""
        n = len(positions)
        if n < 2:
            return
        k = 5
        ahead = positions[np.minimum(np.arange(n) + k, n - 1)] - positions[np.maximum(np.arange(n) - k, 0)]
        raw = np.arctan2(ahead[:, 1], ahead[:, 0])
        # the first frames turn from the current heading (turn() already aligned it)
        heading = np.unwrap(np.concatenate([[self.heading], raw]))[1:]
        heading = heading - 2 * np.pi * np.round((heading[0] - self.heading) / (2 * np.pi))
        ker = np.ones(7) / 7
        heading = np.convolve(np.pad(heading, 3, mode="edge"), ker, mode="valid")
        vel = np.gradient(positions, axis=0) * self.fps
        speed = np.linalg.norm(vel, axis=1)
        freq = 0.75 + 0.25 * speed  # gait cycles per second
        phase = self.phase + np.cumsum(2 * np.pi * freq / self.fps)
        amp = speed / (4 * freq)  # stance foot moves back at exactly the walking speed
        th = np.stack([phase, phase + np.pi], axis=1) % (2 * np.pi)  # [left, right]
        stance = th < np.pi
        x = np.where(stance, amp[:, None] * (1 - 2 * th / np.pi), -amp[:, None] * np.cos(th - np.pi))
        lift = np.where(stance, 0.0, np.minimum(0.25 * amp, 0.08)[:, None] * np.sin(th - np.pi))
        ankles = self._feet(positions, heading, x, lift)
        bob = 0.015 * (speed / 1.6) * (0.5 - 0.5 * np.cos(2 * phase))
        pz = self.standing_height(amp) - bob
        pelvis = np.concatenate([positions, pz[:, None]], axis=1)
        lean = 0.04 + 0.08 * speed / 1.6
        arm = np.stack([1.0 * x[:, 1], 1.0 * x[:, 0]], axis=1)  # left arm swings with right leg
        elbow = 0.15 + 0.25 * speed[:, None] / 1.6 + 0.4 * np.maximum(arm, 0)
        twist = 0.3 * (x[:, 1] - x[:, 0])
        self._append(pelvis, heading, lean, ankles, arm, elbow, twist, "walk")
        self.phase = float(phase[-1])
        self.xy = positions[-1].copy()
        self.heading = float(heading[-1])

    def stand(self, duration: float) -> None:
        n = max(1, int(round(duration * self.fps)))
        t = self.t + np.arange(n) / self.fps
        heading = np.full(n, self.heading)
        sway = 0.01 * np.sin(2 * np.pi * 0.25 * t)
        c, s = np.cos(self.heading), np.sin(self.heading)
        xy = self.xy + sway[:, None] * np.array([-s, c])[None]
        ankles = self._feet(np.repeat(self.xy[None], n, 0), heading, np.zeros((n, 2)), np.zeros((n, 2)))
        pelvis = np.concatenate([xy, np.full((n, 1), self.standing_height())], axis=1)
        arm = 0.03 * np.sin(2 * np.pi * 0.2 * t)[:, None] * np.array([1.0, -1.0])
        self._append(pelvis, heading, np.full(n, 0.04), ankles, arm, np.full((n, 2), 0.15),
                     np.zeros(n), "stand")

    def turn(self, target: float, rate: float = 2.2) -> None:
        """Turn in place to ``target`` heading with small alternating steps."""
        delta = _wrap(target - self.heading)
        if abs(delta) < 0.5:  # small changes are absorbed by the walk's heading smoothing
            return
        n = max(6, int(round((abs(delta) / rate + 0.3) * self.fps)))
        u = np.arange(1, n + 1) / n
        heading = self.heading + delta * _smoothstep(u)
        step = 2 * np.pi * 1.6 * np.arange(n) / self.fps
        lift = 0.03 * np.maximum(0, np.stack([np.sin(step), -np.sin(step)], axis=1)) * np.sin(np.pi * u)[:, None]
        ankles = self._feet(np.repeat(self.xy[None], n, 0), heading, np.zeros((n, 2)), lift)
        pelvis = np.concatenate([np.repeat(self.xy[None], n, 0), np.full((n, 1), self.standing_height())], axis=1)
        self._append(pelvis, heading, np.full(n, 0.05), ankles, np.zeros((n, 2)),
                     np.full((n, 2), 0.2), np.zeros(n), "turn")
        self.heading = float(heading[-1])

    def sit(self, seat: Seat, hold: float) -> None:
        """Sit down on ``seat`` from its approach point (where we stand, facing away), sit
        for ``hold`` seconds, stand back up. Feet stay planted throughout."""
        sh = self.shape
        start_xy = self.xy.copy()
        sit_z = seat.height + 0.12 * sh.scale + sh.hip_drop
        stand_z = self.standing_height()
        n = int(round(1.3 * self.fps))
        u = np.arange(1, n + 1) / n
        e = _smoothstep(u)[:, None]
        xy = start_xy + (seat.pelvis_xy - start_xy) * e
        z = stand_z + (sit_z - stand_z) * e[:, 0]
        lean = 0.55 * np.sin(np.pi * u) - 0.05 * e[:, 0]
        arm = np.repeat((0.15 * e), 2, axis=1)
        elbow = 0.15 + (1.1 - 0.15) * np.repeat(e, 2, axis=1)
        heading = np.full(n, seat.facing)
        feet = self._feet(np.repeat(start_xy[None], n, 0), heading, np.zeros((n, 2)), np.zeros((n, 2)))
        down = dict(pelvis=np.concatenate([xy, z[:, None]], axis=1), heading=heading, lean=lean,
                    ankles=feet, arm=arm, elbow=elbow, twist=np.zeros(n))
        self._append(action="sit_down", **down)
        m = max(1, int(round(hold * self.fps)))
        t = np.arange(m) / self.fps
        breathe = 0.01 * np.sin(2 * np.pi * 0.3 * t)
        sit_pelvis = np.concatenate([np.repeat(seat.pelvis_xy[None], m, 0), np.full((m, 1), sit_z)], axis=1)
        self._append(pelvis=sit_pelvis, heading=np.full(m, seat.facing), lean=-0.05 + breathe,
                     ankles=np.repeat(feet[-1:], m, 0), arm=np.full((m, 2), 0.15),
                     elbow=np.full((m, 2), 1.1), twist=np.zeros(m), action="sit")
        up = {k: v[::-1].copy() for k, v in down.items()}
        # reversed sit-down ends where it started; shift by one frame so it ends standing
        up = {k: np.concatenate([v[1:], v[-1:] if k != "pelvis" else
                                 np.array([[*start_xy, stand_z]])]) for k, v in up.items()}
        self._append(action="stand_up", **up)
        self.xy = start_xy
        self.heading = float(seat.facing)

    def controls(self) -> tuple[BodyControls, np.ndarray]:
        f = {k: np.concatenate(v) for k, v in self.frames.items()}
        return BodyControls(f["pelvis"], f["heading"], f["lean"], f["ankles"], f["arm"], f["elbow"],
                            f["twist"]), f["action"]


@dataclass
class MotionSettings:
    legs: tuple[int, int] = (3, 5)  # number of legs per sequence (inclusive range)
    fps: float = 30.0
    p_goal: tuple[float, float, float] = (0.5, 0.3, 0.2)  # floor point, seat, stand still
    max_tries: int = 20


def _cell_xy(cells: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    i = cells[rng.integers(len(cells))]
    return (i + 0.5) * GRID_RES + rng.uniform(-0.4, 0.4, 2) * GRID_RES


def _seat_points(scene: Scene, seat: Seat, shape: BodyShape):
    f = np.array([np.cos(seat.facing), np.sin(seat.facing)])
    # Feet 0.20 m in front of the seat: standing there, the slightly bent knees still clear it.
    approach = seat.pelvis_xy + f * (seat.front + 0.20)
    pre = approach + f * 0.45
    return approach, pre


def generate_motion(scene: Scene, view: View, rng: np.random.Generator, settings: MotionSettings):
    """One sequence: (joints (T, 19, 3) world, actions (T,), info dict). Retries until the
    motion keeps every bone ``BONE_MARGIN`` away from the scene."""
    for attempt in range(settings.max_tries):
        out = _try_motion(scene, view, rng, settings)
        if out is None:
            continue
        joints, actions, info = out
        c = min_clearance(joints, scene.geometry)
        if c["boxes"] >= BONE_MARGIN and c["walls"] >= BONE_MARGIN and c["lowest_joint_z"] > 0.0:
            info.update(attempts=attempt + 1, clearance=min(c["boxes"], c["walls"]))
            return joints.astype(np.float32), actions, info
    raise RuntimeError("could not generate a collision-free motion in this view")


def _try_motion(scene: Scene, view: View, rng: np.random.Generator, st: MotionSettings):
    visible = np.argwhere(view.visible)
    free = np.argwhere(scene.free)
    if len(visible) == 0:
        return None
    shape = BodyShape(float(rng.uniform(0.9, 1.1)))
    pref = float(rng.uniform(0.7, 1.5))
    start = _cell_xy(visible, rng)
    b = MotionBuilder(shape, start, float(rng.uniform(-np.pi, np.pi)), st.fps, rng)
    b.stand(rng.uniform(0.3, 1.0))
    usable = []
    for seat in scene.seats:
        approach, pre = _seat_points(scene, seat, shape)
        i, j = scene.to_cell(pre)
        if view.visible[i, j] and scene.free[i, j]:
            usable.append((seat, approach, pre))
    legs, cruises = [], []
    n_legs = int(rng.integers(st.legs[0], st.legs[1] + 1))
    for _ in range(n_legs):
        kind = rng.choice(3, p=st.p_goal)
        if kind == 1 and not usable:
            kind = 0
        if kind == 2:
            b.stand(rng.uniform(1.0, 3.0))
            if rng.random() < 0.5:
                b.turn(float(rng.uniform(-np.pi, np.pi)))
            legs.append("stand")
            continue
        cruise = float(np.clip(pref * rng.uniform(0.85, 1.15), *SPEED_RANGE))
        if kind == 0:
            for _try in range(10):
                goal = _cell_xy(visible, rng)
                if np.linalg.norm(goal - b.xy) > 1.5:
                    break
            else:
                continue
            tail = None
        else:
            seat, approach, goal = usable[rng.integers(len(usable))]
            tail = approach
        path = None
        for _try in range(5):
            wp = _cell_xy(free, rng)
            direct = np.linalg.norm(goal - b.xy)
            if np.linalg.norm(wp - b.xy) + np.linalg.norm(goal - wp) > 2.5 * direct + 1.0:
                continue
            path = plan_path(scene, b.xy, goal, wp, PATH_CLEARANCE)
            if path is not None:
                break
        if path is None:
            path = plan_path(scene, b.xy, goal, None, PATH_CLEARANCE)
        if path is None:
            continue
        if tail is not None:
            path = np.concatenate([path, resample(np.stack([goal, tail]), 0.02)[1:]])
        timed = speed_profile(resample(path, 0.005), cruise, accel=1.2, fps=st.fps)
        if len(timed) < 2:
            continue
        d0 = path[min(len(path) - 1, 10)] - path[0]
        b.turn(float(np.arctan2(d0[1], d0[0])))
        b.walk(timed)
        cruises.append(cruise)
        if tail is None:
            legs.append("floor")
            continue
        b.turn(seat.facing)
        b.sit(seat, float(rng.uniform(1.5, 4.0)))
        out = speed_profile(resample(np.stack([b.xy, goal]), 0.005), 0.8, accel=1.2, fps=st.fps)
        b.walk(out)
        legs.append("seat")
    b.stand(rng.uniform(0.3, 1.0))
    if not cruises:
        return None
    ctrl, actions = b.controls()
    joints = build_joints(ctrl, shape)
    info = {"scale": shape.scale, "legs": legs, "cruise_speeds": cruises}
    return joints, actions, info
