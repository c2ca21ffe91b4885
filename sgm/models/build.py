"""The networks of one model configuration, built from the ``model`` and ``ablation`` configs
(resolved to plain dicts): the scene encoder, the generator(s) of ``model.arch`` and the enabled
critics. ``sgm.training.module.SGMModule`` holds what these return and only trains them."""

from __future__ import annotations

import logging
from typing import Any

from torch import nn

from sgm.models.baselines import DeterministicPredictor, HPGANGenerator, TwoStageGenerator
from sgm.models.critics import ContextCritic, Critic, FrameCritic, MotionCritic, PoseCritic, ProjectionCritic, \
    TrajectoryCritic
from sgm.models.generators import JointGenerator, PoseGenerator, TrajectoryGenerator
from sgm.models.scene_encoder import SceneEncoder
from sgm.skeleton import JointSet

log = logging.getLogger(__name__)

#: model.arch -> the attribute holding its one generator (``sgm`` has two with ablation.separate,
#: ``traj_gen`` + ``pose_gen``, else ``joint_gen``); every one takes (cond, init_pose, num_samples, ...).
ARCH_GENERATOR = {"sgm": "joint_gen", "hp_gan": "hp_gen", "two_stage": "two_stage_gen", "deterministic": "regressor"}
ARCHS = tuple(ARCH_GENERATOR)


def check_arch(model: dict[str, Any], ablation: dict[str, Any]) -> str:
    """``model.arch`` (default sgm: checkpoints from before the key) after checking that the row
    (``ablation``) fits it; raises ValueError naming the key."""
    arch = str(model.get("arch", "sgm"))
    if arch not in ARCHS:
        raise ValueError(f"model.arch={arch!r} is not one of {', '.join(ARCHS)}")
    want = str(ablation.get("arch", "sgm"))
    if want != arch:
        raise ValueError(f"ablation={ablation.get('name')} is a row of model.arch={want} but model.arch={arch}"
                         + (f" (use ablation={arch})" if arch != "sgm" else ""))
    if arch != "sgm" and ablation.get("separate"):
        raise ValueError(f"ablation.separate=true selects SGM's trajectory + pose generators; model.arch={arch} "
                         f"has its own generator (use ablation={arch})")
    if arch == "deterministic" and any(ablation.get(k) for k in ("projection", "context", "motion_critic")):
        raise ValueError("model.arch=deterministic is trained by regression and has no critic: ablation.projection, "
                         "ablation.context and ablation.motion_critic must be false")
    return arch


def build_encoder(m: dict[str, Any], depth: bool) -> SceneEncoder:
    enc = m["scene_encoder"]
    if enc["pretrained_path"] is None:
        log.info("scene encoder: random initialisation (model.scene_encoder.pretrained_path unset)")
    return SceneEncoder(int(m["feat_dim"]), depth_head=depth, pretrained_path=enc["pretrained_path"],
                        decoder_width=int(enc["decoder_width"]), trunk_bf16=enc["trunk_bf16"])


def build_generators(m: dict[str, Any], arch: str, separate: bool, js: JointSet, T: int) -> dict[str, nn.Module]:
    """The generator module(s) of ``model.arch`` by attribute name (``ARCH_GENERATOR``; the
    separate SGM pair is ``traj_gen`` + ``pose_gen``)."""
    cond = int(m["feat_dim"]) + 3 * js.num_joints
    g = dict(latent_channels=int(m["latent_channels"]), T0=int(m["T0"]), K=int(m["K"]),
             sigma_min=float(m["sigma_min"]), sigma_max=float(m["sigma_max"]), T=T,
             upsample=str(m["upsample"]), noise=str(m["noise"]), zero_out=bool(m["zero_out"]))
    pose_param, alpha = str(m["pose_param"]), float(m["alpha"])
    if arch == "sgm":
        if separate:
            return {"traj_gen": TrajectoryGenerator(cond, hidden=int(m["hidden"]), alpha=alpha, **g),
                    "pose_gen": PoseGenerator(cond, js, hidden=int(m["hidden"]), pose_param=pose_param, **g)}
        return {"joint_gen": JointGenerator(cond, js, hidden=int(m["joint_hidden"]), alpha=alpha,
                                            pose_param=pose_param, **g)}
    b = dict(m.get(arch) or {})
    # widths left null follow the SGM sizes, so that experiment configs shrink every row alike
    width = int(b.get("hidden") or 2 * int(m["joint_hidden"]))
    embed = int(b.get("embed") or m["hidden"])
    latent = int(b.get("latent_dim") or m["latent_channels"])
    zero_out = bool(m.get("zero_out", False))
    if arch == "hp_gan":
        gen: nn.Module = HPGANGenerator(cond, js, T, latent_dim=latent, hidden=width, layers=int(b.get("layers", 2)),
                                        embed=embed, alpha=alpha, vel_scale=float(m.get("traj_vel_scale", 0.02)),
                                        zero_out=zero_out, pose_param=pose_param)
    elif arch == "two_stage":
        gen = TwoStageGenerator(cond, js, T, latent_dim=latent, hidden=width,
                                frame_latent_dim=int(b.get("frame_latent_dim") or 2 * latent),
                                spatial_hidden=int(b.get("spatial_hidden") or 2 * width),
                                spatial_layers=int(b.get("spatial_layers", 3)), embed=embed, alpha=alpha,
                                zero_out=zero_out, pose_param=pose_param)
    else:
        gen = DeterministicPredictor(cond, js, hidden=int(b.get("hidden") or m["hidden"]), alpha=alpha,
                                     pose_param=pose_param, **g)
    return {ARCH_GENERATOR[arch]: gen}


def build_critics(m: dict[str, Any], a: dict[str, Any], arch: str, js: JointSet, crop_size: int) -> dict[str, Critic]:
    """The enabled critics by name, in the order the critic step runs them (none for the
    deterministic predictor, whose row check refused P, C and the motion critic)."""
    feat, ch = int(m["feat_dim"]), int(m["critic_hidden"])
    cc = m["critic"]
    aa, vel = bool(cc["antialias"]), float(m["traj_vel_scale"])
    critics: dict[str, Critic] = {}
    if arch == "deterministic":
        return critics
    if a["motion_critic"]:
        critics["motion"] = MotionCritic(js, feat, hidden=int(cc["motion_hidden"] or 2 * ch), antialias=aa,
                                         traj_vel_scale=vel)
    else:
        critics["traj"] = TrajectoryCritic(feat, hidden=2 * ch, init_pose_joints=js.num_joints, vel_scale=vel,
                                           antialias=aa)
        critics["pose"] = PoseCritic(js, feat, hidden=int(cc["pose_hidden"] or ch), rich=bool(cc["pose_rich"]),
                                     antialias=aa, traj_vel_scale=vel)
    if cc.get("frame", False):
        critics["frame"] = FrameCritic(js, feat, hidden=int(cc.get("frame_hidden") or 2 * ch))
    if a["projection"]:
        critics["proj"] = build_projection_critic(m, js, crop_size)
    if a["context"]:
        c = m["context"]
        critics["context"] = ContextCritic(feat, image_size=crop_size, crop_size=c["crop_size"],
                                           ref_depth=float(c["ref_depth"]), window_m=c["window_m"], hidden=ch,
                                           antialias=aa)
    return critics


def build_projection_critic(m: dict[str, Any], js: JointSet, crop_size: int) -> ProjectionCritic:
    """D_proj of a model config; also the scene judge (``model.scene_terms.judge_weight``, beyond
    the paper), a projection critic of the same shape trained apart from the WGAN game
    (SGMModule.judge_objective)."""
    cc = m["critic"]
    return ProjectionCritic(js, int(m["feat_dim"]), image_size=crop_size, hidden=int(m["critic_hidden"]),
                            antialias=bool(cc["antialias"]), depth_cue=bool(cc.get("proj_depth", False)))
