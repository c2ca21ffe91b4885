"""Joint sets used by the suite: GTA-IM's 21 joints, the GTA19 subset the model uses, PROX16.

Every joint set is described by its joint names, its parent array (a tree rooted at the root
joint) and the bones derived from it. GTA19 is our choice for the paper's "19 key joints":
GTA-IM's 21 minus spine1 and spine3 (see ``shared/reference/datasets.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GTA21_NAMES = (
    "head", "neck", "right_clavicle", "right_shoulder", "right_elbow", "right_wrist",
    "left_clavicle", "left_shoulder", "left_elbow", "left_wrist",
    "spine0", "spine1", "spine2", "spine3", "spine4",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
)

#: Indices into the 21 GTA-IM joints that make GTA19 (spine1 = 11 and spine3 = 13 dropped).
GTA21_TO_GTA19 = tuple(i for i in range(21) if i not in (11, 13))

#: SMPL-X joint index -> GTA-IM (21) index for the 16 PROX joints (datasets.md), in SMPL-X order.
PROX16_SMPLX = (0, 1, 2, 4, 5, 6, 7, 8, 12, 15, 16, 17, 18, 19, 20, 21)
PROX16_TO_GTA21 = (14, 18, 15, 19, 16, 12, 20, 17, 1, 0, 7, 3, 8, 4, 9, 5)


@dataclass(frozen=True)
class JointSet:
    """A named skeleton: joint names, parent of each joint (-1 for the root)."""

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    @property
    def bones(self) -> np.ndarray:
        """(B, 2) int array of (parent, child) joint indices, one row per non-root joint."""
        return np.array([(p, c) for c, p in enumerate(self.parents) if p >= 0], dtype=np.int64)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def bone_lengths(self, joints: np.ndarray) -> np.ndarray:
        """Bone lengths of joints (..., J, 3) -> (..., B)."""
        b = self.bones
        return np.linalg.norm(joints[..., b[:, 1], :] - joints[..., b[:, 0], :], axis=-1)


def _parents(names: tuple[str, ...], edges: dict[str, str | None]) -> tuple[int, ...]:
    return tuple(-1 if edges[n] is None else names.index(edges[n]) for n in names)


_GTA_EDGES: dict[str, str | None] = {
    "head": "neck", "neck": "spine0",
    "right_clavicle": "neck", "right_shoulder": "right_clavicle",
    "right_elbow": "right_shoulder", "right_wrist": "right_elbow",
    "left_clavicle": "neck", "left_shoulder": "left_clavicle",
    "left_elbow": "left_shoulder", "left_wrist": "left_elbow",
    "spine0": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "spine4",
    "spine4": None,
    "right_hip": "spine4", "right_knee": "right_hip", "right_ankle": "right_knee",
    "left_hip": "spine4", "left_knee": "left_hip", "left_ankle": "left_knee",
}

GTA21 = JointSet("GTA21", GTA21_NAMES, _parents(GTA21_NAMES, _GTA_EDGES))

GTA19_NAMES = tuple(GTA21_NAMES[i] for i in GTA21_TO_GTA19)
_GTA19_EDGES = dict(_GTA_EDGES, spine0="spine2", spine2="spine4")
GTA19 = JointSet("GTA19", GTA19_NAMES, _parents(GTA19_NAMES, {n: _GTA19_EDGES[n] for n in GTA19_NAMES}))

PROX16_NAMES = tuple(GTA21_NAMES[i] for i in PROX16_TO_GTA21)
_PROX16_EDGES: dict[str, str | None] = {
    "spine4": None, "left_hip": "spine4", "right_hip": "spine4", "left_knee": "left_hip",
    "right_knee": "right_hip", "spine2": "spine4", "left_ankle": "left_knee",
    "right_ankle": "right_knee", "neck": "spine2", "head": "neck",
    "left_shoulder": "neck", "right_shoulder": "neck", "left_elbow": "left_shoulder",
    "right_elbow": "right_shoulder", "left_wrist": "left_elbow", "right_wrist": "right_elbow",
}
PROX16 = JointSet("PROX16", PROX16_NAMES, _parents(PROX16_NAMES, _PROX16_EDGES))

JOINT_SETS: dict[str, JointSet] = {js.name: js for js in (GTA21, GTA19, PROX16)}


def get_joint_set(name: str) -> JointSet:
    try:
        return JOINT_SETS[name]
    except KeyError:
        raise KeyError(f"unknown joint set {name!r}; known: {sorted(JOINT_SETS)}") from None


def gta21_to_gta19(joints: np.ndarray) -> np.ndarray:
    """Select GTA19 from GTA-IM's 21 joints along axis -2."""
    if joints.shape[-2] != 21:
        raise ValueError(f"expected 21 GTA-IM joints on axis -2, got shape {joints.shape}")
    return joints[..., list(GTA21_TO_GTA19), :]
