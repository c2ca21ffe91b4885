"""Neural building blocks of SGM: scene encoder, GP latent, skeleton graph ops, generators, critics."""

from sgm.models.critics import (
    ContextCritic,
    MotionCritic,
    PoseCritic,
    ProjectionCritic,
    TrajectoryCritic,
    project_points,
)
from sgm.models.generators import (
    JointGenerator,
    JointSample,
    PoseGenerator,
    PoseSample,
    TrajectoryGenerator,
    TrajectorySample,
    make_condition,
    traj_to_velocities,
    velocities_to_traj,
)
from sgm.models.graph import GraphConv, GraphDownsample, GraphUpsample, STGraphBlock, graph_hierarchy
from sgm.models.latent import gp_filter, gp_kernel_matrix, gp_sigmas, sample_gp_latent
from sgm.models.resnet import ResNet18, load_pretrained
from sgm.models.scene_encoder import SceneEncoder, SceneEncoding

__all__ = [
    "ContextCritic", "MotionCritic", "PoseCritic", "ProjectionCritic", "TrajectoryCritic", "project_points",
    "JointGenerator", "JointSample", "PoseGenerator", "PoseSample", "TrajectoryGenerator", "TrajectorySample",
    "make_condition", "traj_to_velocities", "velocities_to_traj",
    "GraphConv", "GraphDownsample", "GraphUpsample", "STGraphBlock", "graph_hierarchy",
    "gp_filter", "gp_kernel_matrix", "gp_sigmas", "sample_gp_latent",
    "ResNet18", "load_pretrained", "SceneEncoder", "SceneEncoding",
]
