"""CSGN-style skeleton graph operations (Yan et al., ICCV 2019), built from a :class:`JointSet`.

Feature layout everywhere: ``(B, C, T, N)`` (channels, time, graph nodes), conv2d-friendly.

Graph levels (our choice; the papers do not list them). Every joint is assigned to a body part
by NAME (:data:`PART_OF_JOINT`), every part to a limb (:data:`LIMB_OF_PART`), every limb to the
single ``body`` node, so the same hierarchy is derived for GTA21, GTA19 and PROX16:

=========  =====================================================================
level 0    the J joints (GTA19: 19, PROX16: 16), adjacency = the skeleton's bones
level 1    10 parts: torso (spine*), head (head, neck), {right,left}_upper_arm
           (clavicle, shoulder), {right,left}_forearm (elbow, wrist),
           {right,left}_upper_leg (hip), {right,left}_lower_leg (knee, ankle)
level 2    5 limbs: trunk (torso + head), right_arm, left_arm, right_leg, left_leg
level 3    1 node: body
=========  =====================================================================

Parts with no joint in a joint set are dropped. Coarse adjacency: two nodes are adjacent when a
bone joins their members. ``assign[l]`` is the one-hot (N_l, N_{l+1}) membership matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.skeleton import JointSet

PART_OF_JOINT: dict[str, str] = {
    "spine0": "torso", "spine1": "torso", "spine2": "torso", "spine3": "torso", "spine4": "torso",
    "head": "head", "neck": "head",
    "right_clavicle": "right_upper_arm", "right_shoulder": "right_upper_arm",
    "right_elbow": "right_forearm", "right_wrist": "right_forearm",
    "left_clavicle": "left_upper_arm", "left_shoulder": "left_upper_arm",
    "left_elbow": "left_forearm", "left_wrist": "left_forearm",
    "right_hip": "right_upper_leg", "right_knee": "right_lower_leg", "right_ankle": "right_lower_leg",
    "left_hip": "left_upper_leg", "left_knee": "left_lower_leg", "left_ankle": "left_lower_leg",
}
PARTS = (
    "torso", "head", "right_upper_arm", "right_forearm", "left_upper_arm", "left_forearm",
    "right_upper_leg", "right_lower_leg", "left_upper_leg", "left_lower_leg",
)
LIMB_OF_PART: dict[str, str] = {
    "torso": "trunk", "head": "trunk",
    "right_upper_arm": "right_arm", "right_forearm": "right_arm",
    "left_upper_arm": "left_arm", "left_forearm": "left_arm",
    "right_upper_leg": "right_leg", "right_lower_leg": "right_leg",
    "left_upper_leg": "left_leg", "left_lower_leg": "left_leg",
}
LIMBS = ("trunk", "right_arm", "left_arm", "right_leg", "left_leg")


@dataclass(frozen=True)
class GraphLevel:
    names: tuple[str, ...]
    adjacency: np.ndarray  # (N, N) bool, symmetric, no self loops

    @property
    def num_nodes(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class GraphHierarchy:
    """Levels fine -> coarse and the membership matrices between consecutive levels."""

    levels: tuple[GraphLevel, ...]
    assign: tuple[np.ndarray, ...]  # assign[l]: (N_l, N_{l+1}) float one-hot rows

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(lv.num_nodes for lv in self.levels)


def _coarsen(level: GraphLevel, group_of: list[str], order: tuple[str, ...]) -> tuple[GraphLevel, np.ndarray]:
    names = tuple(g for g in order if g in group_of)
    S = np.zeros((level.num_nodes, len(names)))
    for i, g in enumerate(group_of):
        S[i, names.index(g)] = 1.0
    A = (S.T @ level.adjacency.astype(float) @ S) > 0
    np.fill_diagonal(A, False)
    return GraphLevel(names, A), S


def graph_hierarchy(joint_set: JointSet) -> GraphHierarchy:
    """Joints -> parts -> limbs -> body for ``joint_set`` (see the module docstring)."""
    J = joint_set.num_joints
    A = np.zeros((J, J), dtype=bool)
    for p, c in joint_set.bones:
        A[p, c] = A[c, p] = True
    lv0 = GraphLevel(tuple(joint_set.names), A)
    missing = [n for n in joint_set.names if n not in PART_OF_JOINT]
    if missing:
        raise KeyError(f"joints {missing} of {joint_set.name} have no body part in PART_OF_JOINT")
    lv1, s01 = _coarsen(lv0, [PART_OF_JOINT[n] for n in lv0.names], PARTS)
    lv2, s12 = _coarsen(lv1, [LIMB_OF_PART[n] for n in lv1.names], LIMBS)
    lv3, s23 = _coarsen(lv2, ["body"] * lv2.num_nodes, ("body",))
    return GraphHierarchy((lv0, lv1, lv2, lv3), (s01, s12, s23))


def normalized_adjacency(adjacency: np.ndarray | Tensor) -> Tensor:
    """D^-1/2 (A + I) D^-1/2 as a float32 tensor."""
    A = torch.as_tensor(np.asarray(adjacency), dtype=torch.float64)
    A = A + torch.eye(A.shape[0], dtype=torch.float64)
    d = A.sum(1).rsqrt()
    return (d[:, None] * A * d[None, :]).float()


def make_norm(kind: str, channels: int) -> nn.Module:
    """'none' | 'group' (GroupNorm, 8 groups or fewer) | 'layer' (GroupNorm with 1 group)."""
    if kind == "none":
        return nn.Identity()
    if kind == "group":
        g = max(1, min(8, channels))
        while channels % g:
            g -= 1
        return nn.GroupNorm(g, channels)
    if kind == "layer":
        return nn.GroupNorm(1, channels)
    raise ValueError(f"unknown norm {kind!r} (none | group | layer)")


class GraphConv(nn.Module):
    """Spatial graph convolution on (B, C, T, N).

    ``out = W_self x + W_nbr (x @ (A_hat * M))`` with A_hat = D^-1/2 (A + I) D^-1/2 and M a
    learnable per-edge importance (initialised to 1; only entries where A_hat != 0 matter),
    enabled by ``edge_weights``. W_self, W_nbr are 1x1 convs (the self term lets a node keep its
    own features apart from the neighbourhood average).
    """

    def __init__(self, cin: int, cout: int, adjacency: np.ndarray | Tensor, edge_weights: bool = True, bias: bool = True):
        super().__init__()
        self.register_buffer("adj", normalized_adjacency(adjacency))
        self.edge_importance = nn.Parameter(torch.ones_like(self.adj)) if edge_weights else None
        self.cout = cout
        self.conv = nn.Conv2d(cin, 2 * cout, 1, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        y = self.conv(x)
        a = self.adj if self.edge_importance is None else self.adj * self.edge_importance
        y_self, y_nbr = y[:, : self.cout], y[:, self.cout :]
        return y_self + torch.einsum("bctn,nm->bctm", y_nbr, a.to(y.dtype))


def blur_pool_time(x: Tensor) -> Tensor:
    """Anti-aliased x1/2 along time (dim 2 of (B, C, T) or (B, C, T, N)): a [1, 2, 1] / 4 low-pass
    then every other frame (output i centred on frame 2i, length ceil(T / 2), edges replicated).
    A frame-to-frame alternation, which a plain stride-2 conv reads as a constant, is removed
    before subsampling (blur pool, Zhang 2019), so critics do not alias it."""
    squeeze = x.dim() == 3
    if squeeze:
        x = x[..., None]
    xp = F.pad(x, (0, 0, 1, 1), mode="replicate")
    y = 0.25 * xp[:, :, 0:-2:2] + 0.5 * xp[:, :, 1:-1:2] + 0.25 * xp[:, :, 2::2]
    return y[..., 0] if squeeze else y


class BlurPool(nn.Module):
    """:func:`blur_pool_time` as a module (for nn.Sequential stacks)."""

    def forward(self, x: Tensor) -> Tensor:
        return blur_pool_time(x)


class STGraphBlock(nn.Module):
    """GraphConv -> norm -> act -> temporal conv (kernel kt, stride) -> norm -> act, residual.

    (B, cin, T, N) -> (B, cout, ceil(T / temporal_stride), N). With ``antialias`` and stride 2
    the temporal conv runs at stride 1 and both paths are blur-pooled (:func:`blur_pool_time`)
    instead of read at even frames only.
    """

    def __init__(
        self,
        cin: int,
        cout: int,
        adjacency: np.ndarray | Tensor,
        kt: int = 3,
        temporal_stride: int = 1,
        norm: str = "none",
        edge_weights: bool = True,
        slope: float = 0.2,
        antialias: bool = False,
    ):
        super().__init__()
        if kt % 2 != 1:
            raise ValueError(f"temporal kernel must be odd, got {kt}")
        if antialias and temporal_stride not in (1, 2):
            raise ValueError(f"antialias supports temporal_stride 1 or 2, got {temporal_stride}")
        self.blur = antialias and temporal_stride == 2
        conv_stride = 1 if self.blur else temporal_stride
        self.gcn = GraphConv(cin, cout, adjacency, edge_weights)
        self.norm1 = make_norm(norm, cout)
        self.tcn = nn.Conv2d(cout, cout, (kt, 1), stride=(conv_stride, 1), padding=(kt // 2, 0))
        self.norm2 = make_norm(norm, cout)
        self.act = nn.LeakyReLU(slope)
        if cin == cout and temporal_stride == 1:
            self.residual: nn.Module = nn.Identity()
        else:
            self.residual = nn.Conv2d(cin, cout, 1, stride=(conv_stride, 1))

    def forward(self, x: Tensor) -> Tensor:
        h = self.act(self.norm1(self.gcn(x)))
        h = self.norm2(self.tcn(h))
        r = self.residual(x)
        if self.blur:
            h, r = blur_pool_time(h), blur_pool_time(r)
        return self.act(h + r)


class GraphUpsample(nn.Module):
    """Coarse -> fine level: copy each coarse node to its members, then a per-fine-node linear map.

    ``assign``: (N_fine, N_coarse) membership. With ``per_node`` each fine node v applies its own
    W_v (C x C, initialised to I + a small random part so that nodes that share a parent, e.g.
    left/right limbs, differ from the start) and bias b_v. (B, C, T, Nc) -> (B, C, T, Nf).
    """

    def __init__(self, channels: int, assign: np.ndarray | Tensor, per_node: bool = True):
        super().__init__()
        S = torch.as_tensor(np.asarray(assign), dtype=torch.float32)
        self.register_buffer("assign", S)
        nf = S.shape[0]
        self.weight = None
        if per_node:
            w = torch.eye(channels).repeat(nf, 1, 1)
            w += torch.empty_like(w).uniform_(-1.0, 1.0) / channels**0.5
            self.weight = nn.Parameter(w)  # (Nf, Cout, Cin)
        self.bias = nn.Parameter(torch.zeros(channels, nf))

    def forward(self, x: Tensor) -> Tensor:
        y = torch.einsum("bctu,vu->bctv", x, self.assign.to(x.dtype))
        if self.weight is not None:
            y = torch.einsum("bctv,vdc->bdtv", y, self.weight.to(y.dtype))
        return y + self.bias[None, :, None, :].to(y.dtype)


class GraphDownsample(nn.Module):
    """Fine -> coarse level: learnable weighted mean over each coarse node's members.

    Member weights start at 1/|members|. (B, C, T, Nf) -> (B, C, T, Nc).
    """

    def __init__(self, assign: np.ndarray | Tensor, learnable: bool = True):
        super().__init__()
        S = torch.as_tensor(np.asarray(assign), dtype=torch.float32)
        self.register_buffer("assign", S)
        w0 = (S / S.sum(0, keepdim=True)).sum(1)  # (Nf,) = 1 / size of the node's group
        self.member_weight = nn.Parameter(w0) if learnable else None
        if not learnable:
            self.register_buffer("fixed_weight", w0)

    def forward(self, x: Tensor) -> Tensor:
        w = self.member_weight if self.member_weight is not None else self.fixed_weight
        m = self.assign * w[:, None]
        return torch.einsum("bctv,vu->bctu", x, m.to(x.dtype))
