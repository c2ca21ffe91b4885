"""A procedural GTA19 body: per-frame scalar controls -> joint positions with fixed bone lengths.

Every bone is built as (length x unit direction), legs by exact two-link inverse kinematics,
so bone lengths are constant within a sequence by construction. Body frame: x forward,
y left, z up; ``heading`` rotates it about world z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sgm.skeleton import GTA19

J = {n: i for i, n in enumerate(GTA19.names)}

# Nominal dimensions (metres) of a subject with scale 1.
HIP_HALF_WIDTH = 0.10
HIP_DROP = 0.05
THIGH = 0.44
SHIN = 0.42
ANKLE_HEIGHT = 0.08
SPINE_LOW = 0.22  # spine4 -> spine2
SPINE_HIGH = 0.20  # spine2 -> spine0
NECK = 0.12  # spine0 -> neck
HEAD = 0.18  # neck -> head (head centre)
CLAVICLE = (0.0, 0.045, -0.02)
SHOULDER_OFFSET = 0.15  # clavicle -> shoulder, lateral
UPPER_ARM = 0.28
FOREARM = 0.26


@dataclass
class BodyShape:
    """Per-subject proportions: every nominal length times ``scale`` (0.9-1.1)."""

    scale: float = 1.0

    @property
    def thigh(self) -> float:
        return THIGH * self.scale

    @property
    def shin(self) -> float:
        return SHIN * self.scale

    @property
    def leg(self) -> float:
        return self.thigh + self.shin

    @property
    def hip_half_width(self) -> float:
        return HIP_HALF_WIDTH * self.scale

    @property
    def hip_drop(self) -> float:
        return HIP_DROP * self.scale

    @property
    def ankle_height(self) -> float:
        return ANKLE_HEIGHT * self.scale

    @property
    def standing_pelvis_height(self) -> float:
        """Pelvis (root) height with a 3 % bent knee: the walk's upper bound."""
        return self.ankle_height + 0.97 * self.leg + self.hip_drop


@dataclass
class BodyControls:
    """Per-frame controls, arrays of length T (or (T, 2) for per-side values: [left, right])."""

    pelvis: np.ndarray  # (T, 3) world position of the root (spine4)
    heading: np.ndarray  # (T,) radians, body x axis = (cos, sin, 0)
    lean: np.ndarray  # (T,) forward torso pitch, radians
    ankles: np.ndarray  # (T, 2, 3) world ankle targets [left, right]
    arm_swing: np.ndarray  # (T, 2) shoulder flexion (forward positive), radians
    elbow_flex: np.ndarray  # (T, 2) extra forearm flexion, radians
    torso_twist: np.ndarray  # (T,) shoulder-line rotation about the spine, radians


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rot_z(vec_body: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Rotate body-frame vectors (T, ..., 3) by heading (T,) about z."""
    c, s = np.cos(heading), np.sin(heading)
    while c.ndim < vec_body.ndim - 1:
        c, s = c[..., None], s[..., None]
    x, y, z = vec_body[..., 0], vec_body[..., 1], vec_body[..., 2]
    return np.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def two_link_ik(root: np.ndarray, target: np.ndarray, l1: float, l2: float, bend: np.ndarray):
    """Exact two-link IK: (mid, end) with |mid-root| = l1 and |end-mid| = l2.

    The end is the target pulled onto the reachable sphere (distance clamped to
    [|l1-l2|+1e-4, l1+l2-1e-4]); the middle joint bends toward ``bend`` (a unit hint vector).
    """
    d_vec = target - root
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    d_c = np.clip(d, abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    u = d_vec / np.maximum(d, 1e-9)
    end = root + u * d_c
    a = (l1 ** 2 - l2 ** 2 + d_c ** 2) / (2 * d_c)
    b = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    perp = bend - np.sum(bend * u, axis=-1, keepdims=True) * u
    perp = _unit(perp + 1e-9)
    mid = root + a * u + b * perp
    return mid, end


def build_joints(ctrl: BodyControls, shape: BodyShape) -> np.ndarray:
    """Joint positions (T, 19, 3) float64, world frame, GTA19 order."""
    s = shape.scale
    T = ctrl.pelvis.shape[0]
    out = np.zeros((T, GTA19.num_joints, 3))
    h = ctrl.heading
    fwd = _rot_z(np.broadcast_to([1.0, 0.0, 0.0], (T, 3)), h)
    left = _rot_z(np.broadcast_to([0.0, 1.0, 0.0], (T, 3)), h)
    up = np.broadcast_to([0.0, 0.0, 1.0], (T, 3))
    pelvis = ctrl.pelvis
    out[:, J["spine4"]] = pelvis

    # Legs: hips hang from the pelvis, knees by IK toward the ankle targets, bending forward.
    for side, sign in (("left", 1.0), ("right", -1.0)):
        k = 0 if side == "left" else 1
        hip = pelvis + sign * shape.hip_half_width * left - shape.hip_drop * up
        knee, ankle = two_link_ik(hip, ctrl.ankles[:, k], shape.thigh, shape.shin, fwd)
        out[:, J[f"{side}_hip"]] = hip
        out[:, J[f"{side}_knee"]] = knee
        out[:, J[f"{side}_ankle"]] = ankle

    # Spine: a chain pitched forward by ``lean``; the head pitches a little more.
    lean = ctrl.lean[:, None]
    spine_dir = np.cos(lean) * up + np.sin(lean) * fwd
    head_dir = np.cos(1.3 * lean) * up + np.sin(1.3 * lean) * fwd
    spine2 = pelvis + SPINE_LOW * s * spine_dir
    spine0 = spine2 + SPINE_HIGH * s * spine_dir
    neck = spine0 + NECK * s * spine_dir
    head = neck + HEAD * s * head_dir
    out[:, J["spine2"]], out[:, J["spine0"]] = spine2, spine0
    out[:, J["neck"]], out[:, J["head"]] = neck, head

    # Torso frame for the shoulder girdle: pitched with the spine, twisted about it.
    tw = ctrl.torso_twist[:, None]
    t_fwd = np.cos(lean) * fwd - np.sin(lean) * up
    t_left = np.cos(tw) * left - np.sin(tw) * t_fwd
    t_fwd_tw = np.cos(tw) * t_fwd + np.sin(tw) * left
    for side, sign in (("left", 1.0), ("right", -1.0)):
        k = 0 if side == "left" else 1
        clav = neck + s * (CLAVICLE[1] * sign * t_left + CLAVICLE[2] * spine_dir)
        shoulder = clav + s * SHOULDER_OFFSET * sign * t_left
        # Upper arm: hangs down the body, flexed forward by arm_swing, slightly abducted.
        a = ctrl.arm_swing[:, k:k + 1]
        down = -up
        ua = _unit(np.cos(a) * down + np.sin(a) * t_fwd_tw + 0.10 * sign * t_left)
        elbow = shoulder + s * UPPER_ARM * ua
        b = a + ctrl.elbow_flex[:, k:k + 1]
        fa = _unit(np.cos(b) * down + np.sin(b) * t_fwd_tw + 0.06 * sign * t_left)
        wrist = elbow + s * FOREARM * fa
        out[:, J[f"{side}_clavicle"]] = clav
        out[:, J[f"{side}_shoulder"]] = shoulder
        out[:, J[f"{side}_elbow"]] = elbow
        out[:, J[f"{side}_wrist"]] = wrist
    return out
