"""SGMModule: the scene-aware generative network trained with WGAN-GP and up to four critics.

One training batch (manual optimisation, paper Sec. 3-4.2):

1. The scene encoder runs once on the crop: f_scene (and, with D, the estimated depth map).
2. ``n_critic`` critic steps reuse the *detached* f_scene: fresh fake motions are drawn under
   ``no_grad`` each step; every enabled critic adds E[D(fake)] - E[D(real)] + its gradient
   penalty (and an optional drift term); one Adam step updates all critics together.
3. One generator step: new fakes with gradients through the generators and the encoder; the
   loss is the weighted sum of -E[D(fake)] over the enabled critics, plus, with D, the berHu
   depth loss of the estimated crop depth. The context critic reads the estimated depth map
   *detached* in both steps, so that the encoder cannot fool it by repainting the depth.

Ablation flags (``ablation``): ``separate`` (M: trajectory and pose generators; otherwise one
joint CSGN-style generator), ``depth`` (D: depth head + berHu), ``projection`` (P), ``context``
(C, needs D), ``motion_critic`` (CSGN's single critic over the whole skeleton sequence instead of
the trajectory + pose pair; the ``csgn`` row). Without it the trajectory and pose critics exist
in every row (``csgn_split`` is the one-generator row with that pair).

Architectures (``model.arch``, the baselines in sgm.models.baselines): ``sgm`` (the generators
above), ``hp_gan`` and ``two_stage`` (Table 2's HP-GAN and Two-Stage GAN: one generator, the same
WGAN-GP steps and critics; ``model.critic.frame`` adds Two-Stage's per-frame pose critic) and
``deterministic`` (Fig. 7's regression baseline: no latent, no critic; a batch is one step on
the L1/L2 loss to the ground truth, ``loss.regression``). Each table row (``ablation``) names the
arch it belongs to (``ablation.arch``, default sgm).

Recipe options (``model``, each probed in docs/results/probes.md): ``noise`` (latent at every
generator block), ``zero_out`` (zero-initialised output heads), ``pose_param`` (free | fk),
``critic.antialias`` (blur-pooled temporal downsampling), ``critic.pose_rich`` (velocity, bone
length and trajectory inputs to D_pose), ``ema.decay`` / ``ema.warmup`` (an EMA copy of encoder +
generators used for every sample drawn outside training), ``loss.diversity_weight`` /
``diversity_tau`` (a mode-seeking term on two samples for each of half the batch's conditions;
``path_diversity_weight`` the same on their root trajectories alone), ``loss.gp_every`` (lazy
penalty) and ``loss.context_frames`` (the context critic on a random evenly spaced subset of
frames). Beyond the paper, off by default (``model.scene_terms``, sgm.training.scene_terms,
probed in docs/results/scene_probes.md): the gravity-aligned trajectory frame, the floor,
clearance and skating terms, the bird's-eye obstacle input and the scene critics' negatives
(real motions turned away from their path, ``scene_negatives``); ``model.critic.proj_depth``,
the projection critic's relative-depth cue; and ``optim.critic_warmup``, batches that train the
critics alone (``warmup_objective``).

Motion convention: T = window_length - 1 generated frames; ``traj[:, t]`` is the root of frame
t + 1 relative to the start root (camera frame of the condition image, metres), ``velocities``
its frame-to-frame differences, ``poses`` root-relative joints; the absolute motion is
``start_root + traj + poses``.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.data.ground import BevSpec
from sgm.training.losses import berhu_loss, critic_loss, generator_loss, gradient_penalty
from sgm.training.schedules import SCALES, base_value, check_schedules, factor_at
from sgm.training.scene_terms import (BevInput, bev_patch, check_path_terms_train, clearance, floor_contact,
                                      foot_skating, ground_velocities, heading_basis, jitter_gap, pace, reach,
                                      turned_negatives)
from sgm.metrics.diversity import apd
from sgm.metrics.motion_stats import compare_statistics, motion_statistics
from sgm.models.build import (ARCH_GENERATOR, build_critics, build_encoder, build_generators,
                              build_projection_critic, check_arch)
from sgm.models.critics import Condition, Motion
from sgm.models.generators import make_condition, velocities_to_traj
from sgm.skeleton import get_joint_set

log = logging.getLogger(__name__)


class DivergenceError(RuntimeError):
    """A loss became NaN or infinite; the state at that point was saved."""


def real_motion(batch: dict[str, Tensor]) -> Motion:
    """The generated part (frames 1..T) of a batch's windows in the generator's convention."""
    traj_full = batch["traj"]  # (B, L, 3), traj_full[:, 0] = 0
    return Motion(traj_full[:, 1:] - traj_full[:, :-1], traj_full[:, 1:], batch["poses"][:, 1:])


#: The mode-seeking terms: ``model.loss.<name>_weight`` (and ``weight_schedules.<name>``) -> what
#: ``diversity_loss`` pushes apart. The path term is beyond the recipe of docs/results/probes.md
#: (round 14 of docs/results/scene_probes.md: it keeps the paths apart, the bodies left to the critics).
DIVERSITY_TERMS = {"diversity": "motion", "path_diversity": "path"}


def diversity_loss(fake: Motion, tau: float = 1.0, on: str = "motion") -> Tensor:
    """Mode-seeking term (DSGAN, Yang et al. 2019; MSGAN, Mao et al. 2019) on two samples per
    condition (rows 2b, 2b + 1): -mean_b min(d_b, tau), d_b = mean over frames (and joints) of the
    distance (metres) between the two samples' ``on``: ``motion``, the root-relative-to-start
    motions traj + poses, or ``path``, the root trajectories alone. Minimising it
    pushes the samples of one condition apart, up to ``tau`` metres (beyond that the adversarial
    terms alone decide). The GP latents differ by a similar amount for every pair, so we do not
    divide by their distance."""
    if on == "motion":
        X = (fake.traj[:, :, None, :] + fake.poses).view(-1, 2, *fake.poses.shape[1:])
        d = (X[:, 0] - X[:, 1]).norm(dim=-1).mean(dim=(1, 2))
    elif on == "path":
        X = fake.traj.view(-1, 2, *fake.traj.shape[1:])
        d = (X[:, 0] - X[:, 1]).norm(dim=-1).mean(dim=1)
    else:
        raise ValueError(f"diversity_loss: on must be motion or path, got {on!r}")
    return -d.clamp(max=float(tau)).mean()


def regression_loss(fake: Motion, real: Motion, kind: str = "l1", traj_weight: float = 1.0,
                    pose_weight: float = 1.0) -> tuple[Tensor, Tensor]:
    """The deterministic predictor's loss: mean over frames (and joints) of the L1 (sum of the
    absolute coordinate errors) or L2 (squared Euclidean) error of the trajectory relative to the
    start and of the root-relative poses. Returns the weighted (trajectory term, pose term); the
    loss is their sum."""
    if kind == "l1":
        def err(a, b):
            return (a - b).abs().sum(-1).mean()
    elif kind == "l2":
        def err(a, b):
            return ((a - b) ** 2).sum(-1).mean()
    else:
        raise ValueError(f"model.loss.regression.kind must be l1 or l2, got {kind!r}")
    return traj_weight * err(fake.traj, real.traj), pose_weight * err(fake.poses, real.poses)


def absolute(motion: Motion, start_root: Tensor) -> Tensor:
    """(N, T, J, 3) camera-frame joints; start_root is (N, 3)."""
    return motion.poses + (start_root[:, None, :] + motion.traj)[:, :, None, :]


#: ``model.scene_terms`` of a model that uses none of them (checkpoints from before they existed)
SCENE_TERMS_OFF = {"clearance_weight": 0.0, "floor_weight": 0.0, "skate_weight": 0.0, "ground_frame": False,
                   "ground_heading": False,
                   "bev_input": False, "negatives": 0.0, "judge_weight": 0.0, "pace_weight": 0.0,
                   "reach_weight": 0.0, "jitter_weight": 0.0, "clearance_moves": "all", "clearance_body_frames": 0,
                   "path_terms_train": "all"}

#: ``model.ema.warmup`` of checkpoints from before it was an option
EMA_WARMUP_BEFORE = 10.0

#: The critics that judge a motion against its scene, the ones that read scene negatives
SCENE_CRITICS = ("proj", "context")


def needs_bev(model_cfg) -> bool:
    """Whether a model config's scene terms read the bird's-eye obstacle fields."""
    st = (model_cfg or {}).get("scene_terms") or {}
    return float(st.get("clearance_weight") or 0.0) > 0 or bool(st.get("bev_input"))


class SGMModule(L.LightningModule):
    """``data`` keeps the training windows' settings (``window_step``, ``crop_px``) in the
    checkpoint so that sgm-eval cuts its test windows the same way."""

    def __init__(self, model: dict[str, Any], ablation: dict[str, Any], loss: dict[str, Any],
                 optim: dict[str, Any], joint_set: str = "GTA19", window_length: int = 65,
                 crop_size: int = 64, fps: float = 30.0, seed: int = 0, val_samples: int = 3,
                 sample_dir: str | None = None, data: dict[str, Any] | None = None):
        super().__init__()
        self.save_hyperparameters()
        self.automatic_optimization = False
        m, a = model, ablation
        if a["context"] and not a["depth"]:
            raise ValueError("ablation.context=true needs ablation.depth=true: the context critic reads the "
                             "encoder's estimated depth map")
        self.arch = check_arch(m, a)
        self.flags = dict(separate=bool(a["separate"]), depth=bool(a["depth"]),
                          projection=bool(a["projection"]), context=bool(a["context"]))
        self.js = get_joint_set(joint_set)
        self.T, self.fps = window_length - 1, float(fps)
        self.encoder = build_encoder(m, self.flags["depth"])
        for name, gen in build_generators(m, self.arch, self.flags["separate"], self.js, self.T).items():
            setattr(self, name, gen)
        self.critics = nn.ModuleDict(build_critics(m, a, self.arch, self.js, crop_size))
        # beyond the paper (sgm.training.scene_terms): off in checkpoints from before they existed
        self.scene_terms = dict(SCENE_TERMS_OFF, **(m.get("scene_terms") or {}))
        self.bev_spec = BevSpec.from_config(self.scene_terms["bev"]) if self.scene_terms.get("bev") else None
        self.feet = ([self.js.index(n) for n in ("left_ankle", "right_ankle")]  # the skating term's joints
                     if float(self.scene_terms["skate_weight"]) > 0 else [])
        check_path_terms_train(self.scene_terms, self.arch == "sgm" and self.flags["separate"])
        self.weight_schedules = check_schedules(m)  # sgm.training.schedules
        if self.scene_terms.get("bev_input"):
            self.bev_net = BevInput(int(m["feat_dim"]), int(self.scene_terms["bev_patch"]["size"]))
        if float(self.scene_terms["judge_weight"]) > 0:  # a projection critic of its own (scene_objective)
            if self.arch == "deterministic":
                raise ValueError("model.scene_terms.judge_weight > 0 needs an adversarial model (the judge trains "
                                 "in the critic step, which the deterministic predictor has not)")
            self.judge = build_projection_critic(m, self.js, crop_size)
        # EMA copy of everything that generates (Karras et al. 2018): sampled outside training
        # (generator_names, which reads bev_net: built above)
        self.ema_decay = float(m["ema"]["decay"])
        self.ema_warmup = float(m["ema"].get("warmup", EMA_WARMUP_BEFORE))
        self.ema_start = int(m["ema"].get("start", 0))
        self.ema: nn.ModuleDict | None = None
        if self.ema_decay > 0:
            self.ema = nn.ModuleDict({n: copy.deepcopy(getattr(self, n)) for n in self.generator_names})
            self.ema.requires_grad_(False)
        self._critic_steps = 0
        self.batches_seen = 0
        self._noise: torch.Generator | None = None
        self._noise_state: Tensor | None = None
        self._val: dict[str, list] = {}

    @property
    def adversarial(self) -> bool:
        """False for the deterministic predictor (regression, no critic)."""
        return self.arch != "deterministic"

    # ---- randomness that resumes exactly ---------------------------------------------------------
    @property
    def noise(self) -> torch.Generator:
        """The generator of every latent and gradient-penalty draw (saved in checkpoints)."""
        if self._noise is None or self._noise.device != self.device:
            gen = torch.Generator(device=self.device)
            if self._noise_state is not None:
                gen.set_state(self._noise_state)
            else:  # ranks draw different latents (same seed, offset by rank)
                gen.manual_seed(int(self.hparams.seed) + 1_000_003 * int(self.global_rank))
            self._noise = gen
        return self._noise

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["sgm_state"] = {"batches_seen": self.batches_seen, "noise": self.noise.get_state(),
                                   "flags": self.flags, "joint_set": self.js.name,
                                   "critic_steps": self._critic_steps}
        for lg in self.loggers if self._trainer is not None else []:
            if type(lg).__name__ == "WandbLogger":  # a resumed run continues this wandb run
                checkpoint["sgm_state"]["wandb_id"] = str(lg.version)
                init = getattr(lg, "_wandb_init", None) or {}  # the group and project sgm-eval logs into
                checkpoint["sgm_state"].update({f"wandb_{k}": str(init[k]) for k in ("group", "project") if init.get(k)})

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        s = checkpoint.get("sgm_state")
        if s is None:
            raise ValueError("not an SGM checkpoint: it has no 'sgm_state'")
        self.batches_seen = int(s["batches_seen"])
        if self.ema is not None and 0 < self.ema_start == self.batches_seen:
            # the restart happened at the end of this very batch in a run that had the option from
            # the start (its copy is the live weights here): a run resumed at it restarts here too
            sd = checkpoint["state_dict"]
            for k in [k for k in sd if k.startswith("ema.")]:
                sd[k] = sd[k[len("ema."):]].clone()
        self._critic_steps = int(s.get("critic_steps", 0))
        self._noise_state, self._noise = s["noise"], None

    # ---- generation --------------------------------------------------------------------------------
    @property
    def generator_names(self) -> tuple[str, ...]:
        """The modules that make a sample (trained by the generator optimiser; EMA-averaged)."""
        extra = ("bev_net",) if hasattr(self, "bev_net") else ()
        if self.arch == "sgm" and self.flags["separate"]:
            return ("encoder", *extra, "traj_gen", "pose_gen")
        return ("encoder", *extra, ARCH_GENERATOR[self.arch])

    def _part(self, name: str, use_ema: bool) -> nn.Module:
        return self.ema[name] if use_ema and self.ema is not None else getattr(self, name)

    @torch.no_grad()
    def update_ema(self) -> None:
        """ema <- d * ema + (1 - d) * live, d = min(decay, (1 + n) / (warmup + n)) after n batches
        (a warm-up so the copy does not drag the random initialisation along); buffers copied.

        With ``ema.start`` s > 0 the copy is reset to the live weights after batch s and n counts
        the batches since then, so the copy averages no weights from before s (e.g. from before
        the end of a weight schedule)."""
        if self.ema is None:
            return
        n, s = self.batches_seen, self.ema_start
        if 0 < s <= n:
            n -= s
        d = 0.0 if 0 < s == self.batches_seen else min(self.ema_decay, (1.0 + n) / (self.ema_warmup + n))
        for name in self.generator_names:
            live, avg = getattr(self, name), self.ema[name]
            for pa, pl in zip(avg.parameters(), live.parameters()):
                pa.lerp_(pl.detach(), 1.0 - d)
            for ba, bl in zip(avg.buffers(), live.buffers()):
                ba.copy_(bl)

    def scene_feature(self, feature: Tensor, batch: dict[str, Tensor], use_ema: bool = False) -> Tensor:
        """The encoder's scene feature, plus with ``scene_terms.bev_input`` the bird's-eye
        obstacle patch around the start root (sgm.training.scene_terms.BevInput)."""
        if not hasattr(self, "bev_net"):
            return feature
        if "bev" not in batch:
            raise ValueError("model.scene_terms.bev_input=true needs the windows' obstacle fields (batch['bev']: "
                             "WindowDataset(bev=...), which sgm-train and sgm-eval set up for it)")
        p = self.scene_terms["bev_patch"]
        axes = self.velocity_frame(batch["ground"], batch["init_pose"]) if self.scene_terms["ground_heading"] else None
        patch = bev_patch(batch, self.bev_spec, int(p["size"]), float(p["span"]), float(p["height"]), axes=axes)
        return feature + self._part("bev_net", use_ema)(patch.to(feature.dtype))

    def velocity_frame(self, ground: Tensor, init_pose: Tensor) -> Tensor:
        """(B, 3, 3) the frame the trajectory generator's velocities are read in: the windows'
        gravity-aligned frames, with ``scene_terms.ground_heading`` turned to face the way the
        initial poses do (``sgm.training.scene_terms.heading_basis``)."""
        if not self.scene_terms["ground_heading"]:
            return ground
        return heading_basis(ground, init_pose.to(ground.dtype), self.js)

    def _level(self, v: Tensor, traj: Tensor, ground: Tensor | None, num_samples: int,
               init_pose: Tensor) -> tuple[Tensor, Tensor]:
        """With ``scene_terms.ground_frame``: the generator's velocities ``v`` read in the windows'
        gravity-aligned frames ``ground`` (B, 3, 3) (``velocity_frame``), and their path; else
        ``(v, traj)`` as given."""
        st = self.scene_terms
        if not st["ground_frame"]:
            return v, traj
        if ground is None:
            raise ValueError("model.scene_terms.ground_frame=true needs the windows' ground frames "
                             "(batch['ground'], given by sgm.data.datamodule.WindowDataset)")
        frame = self.velocity_frame(ground, init_pose).to(v.dtype).repeat_interleave(num_samples, 0)
        v = ground_velocities(v, frame, float(st["vertical_scale"]))
        return v, velocities_to_traj(v)

    def generate(self, feature: Tensor, init_pose: Tensor, num_samples: int = 1,
                 generator: torch.Generator | None = None, use_ema: bool = False,
                 ground: Tensor | None = None, traj_latent: Tensor | None = None) -> Motion:
        """Sample motions for each condition; rows are grouped per condition (repeat_interleave).
        ``use_ema`` samples the EMA generators (when the model keeps them). ``ground`` (B, 3, 3):
        the windows' gravity-aligned frames (``batch["ground"]``), read with
        ``scene_terms.ground_frame``. ``traj_latent`` fixes the trajectory generator's latent."""
        generator = self.noise if generator is None else generator
        cond = make_condition(feature, init_pose)
        if self.arch == "sgm" and self.flags["separate"]:
            t = self._part("traj_gen", use_ema)(cond, num_samples=num_samples, latent=traj_latent, generator=generator)
            v, traj = self._level(t.velocities, t.traj, ground, num_samples, init_pose)
            p = self._part("pose_gen", use_ema)(cond, traj, init_pose, num_samples=num_samples, generator=generator,
                                                velocities=v)
            return Motion(v, traj, p.poses)
        s = self._part(self.generator_names[1], use_ema)(cond, init_pose, num_samples=num_samples, generator=generator)
        v, traj = self._level(s.velocities, s.traj, ground, num_samples, init_pose)
        return Motion(v, traj, s.poses)

    def own_path(self, feature: Tensor, init_pose: Tensor, num_samples: int, traj_latent: Tensor,
                 ground: Tensor | None) -> tuple[Tensor, Tensor]:
        """``scene_terms.path_terms_train=trajectory_generator``: the live trajectory generator's
        path (velocities, traj) for ``traj_latent`` from the condition with the scene feature
        detached, so that a loss on it trains the trajectory generator's own weights and reaches
        neither the scene encoder nor the bird's-eye CNN that the pose generator and the critics
        also read (the same path as ``generate``'s for that latent, in value)."""
        cond = make_condition(feature.detach(), init_pose)
        t = self.traj_gen(cond, num_samples=num_samples, latent=traj_latent)
        return self._level(t.velocities, t.traj, ground, num_samples, init_pose)

    @torch.no_grad()
    def sample(self, batch: dict[str, Tensor], num_samples: int = 1, seed: int | None = None,
               use_ema: bool | None = None, depth: bool = True) -> dict[str, Tensor]:
        """K motions per condition of ``batch``: ``motion`` (B, K, T, J, 3) absolute camera-frame
        joints (metres), ``traj`` (B, K, T, 3) relative to the start root, ``poses`` root-relative,
        ``depth`` the predicted depth map (None with ``depth=False``, which skips the decoder).
        ``use_ema=None`` samples the EMA generators whenever the model keeps them."""
        use_ema = self.ema is not None if use_ema is None else bool(use_ema)
        gen = None
        if seed is not None:
            gen = torch.Generator(device=self.device)
            gen.manual_seed(int(seed))
        encoder = self._part("encoder", use_ema)
        was = encoder.training
        encoder.eval()  # batch-norm running statistics, whatever mode the live model is in
        enc = encoder(batch["rgb"], depth=depth)
        encoder.train(was)
        enc = enc._replace(feature=self.scene_feature(enc.feature, batch, use_ema))
        m = self.generate(enc.feature, batch["init_pose"], num_samples, generator=gen or self.noise, use_ema=use_ema,
                          ground=batch.get("ground"))
        B = batch["rgb"].shape[0]
        start = batch["start_root"].repeat_interleave(num_samples, 0)
        X = absolute(m, start)
        shape = (B, num_samples)
        return {"motion": X.view(*shape, *X.shape[1:]), "traj": m.traj.view(*shape, *m.traj.shape[1:]),
                "poses": m.poses.view(*shape, *m.poses.shape[1:]),
                "depth": enc.depth}

    # ---- critics -----------------------------------------------------------------------------------
    def _context_frames(self) -> Tensor | None:
        """Evenly spaced frames (random phase) for the context critic, or None for all T frames."""
        k = self.hparams.loss["context_frames"]
        if not k or int(k) >= self.T:
            return None
        stride = self.T // int(k)
        phase = int(torch.randint(stride, (1,), generator=self.noise, device=self.noise.device))
        return torch.arange(phase, self.T, stride, device=self.device)[: int(k)]

    def critic_scores(self, m: Motion, cond: Condition) -> dict[str, Tensor]:
        """Scores of every enabled critic for motions ``m`` (rows matching ``cond``'s)."""
        return {n: D.score(m, cond) for n, D in self.critics.items()}

    # ---- training ------------------------------------------------------------------------------------
    def configure_optimizers(self):
        o = self.hparams.optim
        betas = tuple(o["betas"])
        gen_params = [p for n, p in self.named_parameters() if not n.startswith(("critics.", "judge.", "ema."))]
        lr_c = o["lr_critic"]
        opt_g = torch.optim.Adam(gen_params, lr=float(o["lr"]), betas=betas)
        if not self.adversarial:
            return opt_g
        critic_params = [*self.critics.parameters(), *(self.judge.parameters() if hasattr(self, "judge") else ())]
        opt_d = torch.optim.Adam(critic_params, lr=float(o["lr"] if lr_c is None else lr_c), betas=betas)
        return [opt_g, opt_d]

    def _context(self, batch, feature: Tensor, depth: Tensor | None) -> Condition:
        """The critics' condition of a batch (the scene feature and depth map as given: the
        training step passes them detached)."""
        return Condition(feature, batch["init_pose"], batch["start_root"], batch["intrinsics"],
                         None if depth is None else depth.float())

    def _check_finite(self, values: dict[str, Tensor]) -> None:
        bad = [k for k, v in values.items() if not torch.isfinite(v.detach()).all()]
        if bad:
            path = None
            if self._trainer is not None:
                path = Path(self.trainer.default_root_dir) / "diverged.ckpt"
                try:
                    self.trainer.save_checkpoint(path)
                except Exception as e:  # saving must not hide the divergence itself
                    log.error("could not save the diverged state: %s", e)
                    path = None
            raise DivergenceError(f"training diverged at batch {self.batches_seen}: non-finite "
                                  f"{', '.join(bad)}" + (f"; state saved to {path}" if path else ""))

    def critic_objective(self, batch: dict[str, Tensor], cond: Condition, real: Motion,
                         logs: dict[str, Tensor]) -> Tensor:
        """Sum over enabled critics of E[D(fake)] - E[D(real)] + GP (+ drift), fresh fakes."""
        lcfg = self.hparams.loss
        with torch.no_grad():
            fake = self.generate(cond.feature, batch["init_pose"], ground=batch.get("ground"))
        cond = cond._replace(frames=self._context_frames())
        negatives = self.scene_negatives(batch, real)
        # lazy regularisation (StyleGAN2): the penalty every k-th critic step, weighted by k
        every = max(1, int(lcfg["gp_every"]))
        with_gp = self._critic_steps % every == 0
        self._critic_steps += 1
        total = torch.zeros((), device=self.device)
        for name, D in self.critics.items():
            fn = D.penalty_fn(cond)
            f, n = fake, 0  # n: the last rows of the fakes that are scene negatives
            if negatives is not None and name in SCENE_CRITICS:
                n = negatives.traj.shape[0]
                f = Motion(*(torch.cat([a[:-n], b]) for a, b in zip(fake, negatives)))
            r_in, f_in = D.inputs(real), D.inputs(f)
            s_real, s_fake = fn(*r_in), fn(*f_in)
            lc = critic_loss(s_real.float(), s_fake.float(), drift=float(lcfg["drift"]))
            total = total + lc
            if with_gp:
                gp = gradient_penalty(fn, tuple(x.float() for x in r_in), tuple(x.float() for x in f_in),
                                      weight=float(lcfg["gp_weight"]) * every, target=float(lcfg["gp_target"]),
                                      scale_by_target=bool(lcfg["gp_scale_by_target"]), generator=self.noise)
                total = total + gp
                logs[f"critic/{name}/gp"] = gp.detach() / every
            gen_rows = s_fake[:len(s_fake) - n]
            logs[f"critic/{name}/wdist"] = (s_real.mean() - gen_rows.mean()).detach().float()
            if n:  # how far the real rows score above their own turned copies
                logs[f"critic/{name}/neg_gap"] = (s_real[-n:] - s_fake[-n:]).mean().detach().float()
            logs[f"critic/{name}/loss"] = lc.detach()
        if hasattr(self, "judge"):
            total = total + self.judge_objective(batch, cond, real, logs)
        return total

    def judge_objective(self, batch: dict[str, Tensor], cond: Condition, real: Motion,
                        logs: dict[str, Tensor]) -> Tensor:
        """With ``scene_terms.judge_weight`` > 0: the judge's logistic loss, every real motion of
        the batch against its own copy turned by a yaw >= ``negatives_min_yaw`` (never a generated
        one, so that the WGAN game cannot make it forget the scene; round 5 of
        docs/results/scene_probes.md). ``judge/pair_acc`` is the share of rows scored above their
        turned copy (the critic check of sgm.eval.critic_check, on training windows)."""
        turned = turned_negatives(real, batch["floor"], self.js.name, float(self.scene_terms["negatives_min_yaw"]),
                                  self.noise)
        s_real, s_turned = self.judge.score(real, cond).float(), self.judge.score(turned, cond).float()
        loss = F.softplus(-s_real).mean() + F.softplus(s_turned).mean()
        logs["judge/loss"] = loss.detach()
        logs["judge/pair_acc"] = (s_real > s_turned).float().mean().detach()
        return loss

    def scene_negatives(self, batch: dict[str, Tensor], real: Motion) -> Motion | None:
        """With ``scene_terms.negatives`` = w > 0: the real motions of the last round(w B) rows
        turned by a yaw >= ``negatives_min_yaw`` (sgm.training.scene_terms.turned_negatives),
        which replace the fakes of those rows for the scene critics; else None."""
        w = float(self.scene_terms["negatives"])
        n = min(int(round(w * real.traj.shape[0])), real.traj.shape[0] - 1)  # keep one generated row
        if w <= 0 or n == 0 or not any(c in self.critics for c in SCENE_CRITICS):
            return None
        tail = Motion(*(x[-n:] for x in real))
        return turned_negatives(tail, batch["floor"][-n:], self.js.name, float(self.scene_terms["negatives_min_yaw"]),
                                self.noise)

    def weight(self, name: str, base: float, logs: dict[str, Tensor] | None = None) -> float:
        """The configured weight ``base`` at this batch: times the factor of its schedule
        ``model.weight_schedules.<name>`` (sgm.training.schedules) where one is set, which is
        logged as ``schedule/<name>``."""
        points = self.weight_schedules.get(name)
        if points is None:
            return base
        f = factor_at(points, self.batches_seen)
        if logs is not None:
            logs[f"schedule/{name}"] = torch.tensor(f)
        return base * f

    def schedule_lrs(self, opt_g, opt_d, logs: dict[str, Tensor]) -> None:
        """This batch's learning rates where ``model.weight_schedules.lr`` / ``lr_critic`` are set
        (the configured rate times the factor, logged as ``schedule/<name>``); unscheduled rates are
        left as the optimisers hold them."""
        for name, opt in (("lr", opt_g), ("lr_critic", opt_d)):
            if opt is None or name not in self.weight_schedules:
                continue
            lr = self.weight(name, base_value(self.hparams, SCALES[name]), logs)
            for group in opt.optimizer.param_groups:
                group["lr"] = lr

    def generator_objective(self, batch: dict[str, Tensor], enc, cond: Condition,
                            logs: dict[str, Tensor]) -> Tensor:
        """Weighted -E[D(fake)] over enabled critics (+ berHu depth loss with D)."""
        lcfg = self.hparams.loss
        # a schedule scales the mode-seeking terms, the config turns them on
        div_on = any(float(lcfg.get(f"{n}_weight") or 0.0) > 0 for n in DIVERSITY_TERMS)
        gcond = cond._replace(feature=enc.feature, frames=self._context_frames())  # critics detach f
        if div_on:
            # two samples for each of the first half of the conditions: as many rows (and as much
            # time) as one sample per condition, and the pairs the mode-seeking term needs
            h = max(1, enc.feature.shape[0] // 2)
            gcond = gcond.pairs(h)
            rows, k = h, 2
        else:
            rows, k = enc.feature.shape[0], 1
        ground = batch.get("ground")
        ground = None if ground is None else ground[:rows]
        own = self.scene_terms["path_terms_train"] == "trajectory_generator"
        z = self.traj_gen.sample_latent(rows * k, self.noise) if own else None
        fake = self.generate(enc.feature[:rows], batch["init_pose"][:rows], num_samples=k, ground=ground,
                             traj_latent=z)
        scores = self.critic_scores(fake, gcond)
        total = torch.zeros((), device=self.device)
        for name, s in scores.items():
            lg = generator_loss(s.float())
            # a critic's weight may follow a schedule (SCALES: the per-frame critic's)
            total = total + self.weight(name, float(lcfg["weights"][name]), logs) * lg
            logs[f"gen/{name}"] = lg.detach()
        for name, on in DIVERSITY_TERMS.items() if div_on else ():
            w = self.weight(name, float(lcfg.get(f"{name}_weight") or 0.0), logs)
            if w > 0:  # a term at weight 0 (e.g. a schedule's off phase) stays out of the graph
                ld = diversity_loss(fake, tau=float(lcfg["diversity_tau"]), on=on)
                total = total + w * ld
                logs[f"gen/{name}"] = -ld.detach()
        if self.flags["depth"]:
            ld = berhu_loss(enc.depth.float(), batch["depth"], mask=batch["depth"] > 0)
            total = total + float(lcfg["berhu_weight"]) * ld
            logs["gen/berhu"] = ld.detach()
        path = self.own_path(enc.feature[:rows], batch["init_pose"][:rows], k, z, ground) if own else None
        return total + self.scene_objective(fake, batch, rows, k, gcond, logs, path)

    def warmup_objective(self, batch: dict[str, Tensor], enc, logs: dict[str, Tensor]) -> Tensor | None:
        """A batch of ``optim.critic_warmup``: the generators are not judged yet (so that the scene
        critics first learn real paths against their turned copies, ``scene_terms.negatives``,
        before their verdicts reach a generator); with D the encoder still takes its berHu step,
        so that the scene feature the critics read is the depth-trained one. None without D."""
        if not self.flags["depth"]:
            return None
        ld = berhu_loss(enc.depth.float(), batch["depth"], mask=batch["depth"] > 0)
        logs["gen/berhu"] = ld.detach()
        return float(self.hparams.loss["berhu_weight"]) * ld

    def scene_objective(self, fake: Motion, batch: dict[str, Tensor], rows: int, k: int, gcond: Condition,
                        logs: dict[str, Tensor], path: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """The weighted scene terms (sgm.training.scene_terms) of ``fake``: k samples for each of
        the first ``rows`` windows of ``batch`` (``gcond`` their critics' condition); with the
        judge, ``judge_weight * softplus(-judge(fake))`` (the non-saturating generator loss).
        ``path`` (``own_path``'s velocities and traj of the same samples): the path terms
        (clearance, pace, reach) read it instead of ``fake``'s, with ``fake``'s poses held; the
        jitter term reads ``fake``'s poses against the batch's real ones."""
        st = self.scene_terms
        # which terms are on is the config's; a schedule scales their weights (sgm.training.schedules)
        cw, fw, sw, pw, rw, jw = (self.weight(n, float(st[f"{n}_weight"]), logs)
                                  if float(st[f"{n}_weight"]) > 0 else 0.0
                                  for n in ("clearance", "floor", "skate", "pace", "reach", "jitter"))
        total = torch.zeros((), device=self.device)
        if hasattr(self, "judge"):
            lj = F.softplus(-self.judge.score(fake, gcond).float()).mean()
            total = total + float(st["judge_weight"]) * lj
            logs["gen/judge"] = lj.detach()
        if jw > 0:
            # frame 0 is the initial pose, so that the first generated frame's jerk counts too
            init = batch["init_pose"][:rows].repeat_interleave(k, 0)
            ljit = jitter_gap(torch.cat([init[:, None], fake.poses], 1).float(),
                              batch["poses"][:rows].repeat_interleave(k, 0).float(), self.fps)
            total = total + jw * ljit
            logs["gen/jitter"] = ljit.detach()
        if cw <= 0 and fw <= 0 and sw <= 0 and pw <= 0 and rw <= 0:
            return total
        if cw > 0 and "bev" not in batch:
            raise ValueError("model.scene_terms.clearance_weight > 0 needs the windows' obstacle fields "
                             "(batch['bev']: WindowDataset(bev=...), which sgm-train sets up for it)")
        keys = ("start_root", "floor", "ground", "bev", "bev_origin") + (("traj",) if pw > 0 or rw > 0 else ())
        sub = {n: batch[n][:rows].repeat_interleave(k, 0) for n in keys if n in batch}
        X = absolute(fake, sub["start_root"]).float()
        walk = fake if path is None else fake._replace(velocities=path[0], traj=path[1])
        if cw > 0:
            # "path": the body is held where the pose generator put it, so the hinge moves the path
            Xc = X if st["clearance_moves"] == "all" else absolute(walk._replace(poses=fake.poses.detach()),
                                                                      sub["start_root"]).float()
            nb = st["clearance_body_frames"] if st["clearance_moves"] == "path" else 0
            nb = round(self.weight("clearance_body", float(nb), logs)) if nb > 0 else 0
            if nb > 0:
                # the same values, but on the first frames the gradient reaches the poses too: a path
                # that starts beside a box cannot walk a swinging knee out of it in time
                Xall = X if path is None else absolute(walk, sub["start_root"]).float()
                Xc = torch.cat([Xall[:, :nb], Xc[:, nb:]], 1)
            lc = clearance(Xc, sub, self.bev_spec, float(st["margin"]), float(st["radius"]))
            total = total + cw * lc
            logs["gen/clearance"] = lc.detach()
        if fw > 0:
            lf = floor_contact(X, sub["floor"], float(st["floor_low"]), float(st["floor_high"]))
            total = total + fw * lf
            logs["gen/floor"] = lf.detach()
        if sw > 0:
            ls = foot_skating(X, sub["floor"], self.feet, self.fps, float(st["skate_height"]), float(st["skate_speed"]))
            total = total + sw * ls
            logs["gen/skate"] = ls.detach()
        if pw > 0:
            # batch["traj"] holds frames 0..T (frame 0 at the start root), a fake's frames 1..T
            lpace = pace(walk.traj.float(), sub["traj"][:, 1:].float(), sub["floor"], self.fps)
            total = total + pw * lpace
            logs["gen/pace"] = lpace.detach()
        if rw > 0:
            lreach = reach(walk.traj.float(), sub["traj"][:, 1:].float(), sub["floor"])
            total = total + rw * lreach
            logs["gen/reach"] = lreach.detach()
        return total

    def regression_step(self, batch: dict[str, Tensor]) -> None:
        """The deterministic predictor's batch: one optimiser step on the regression loss (+ berHu
        with D); no latent, no critic."""
        opt_g = self.optimizers()
        logs: dict[str, Tensor] = {}
        self.schedule_lrs(opt_g, None, logs)
        r = (self.hparams.loss or {}).get("regression") or {}
        enc = self.encoder(batch["rgb"])
        enc = enc._replace(feature=self.scene_feature(enc.feature, batch))
        fake = self.generate(enc.feature, batch["init_pose"], ground=batch.get("ground"))
        lt, lp = regression_loss(fake, real_motion(batch), str(r.get("kind", "l1")), float(r.get("traj_weight", 1.0)),
                                 float(r.get("pose_weight", 1.0)))
        total = lt + lp
        logs.update({"reg/traj": lt.detach(), "reg/pose": lp.detach()})
        if self.flags["depth"]:
            ld = berhu_loss(enc.depth.float(), batch["depth"], mask=batch["depth"] > 0)
            total = total + float(self.hparams.loss["berhu_weight"]) * ld
            logs["gen/berhu"] = ld.detach()
        self._check_finite({"regression_loss": total})
        opt_g.zero_grad(set_to_none=True)
        self.manual_backward(total)
        opt_g.step()
        self.batches_seen += 1
        self.update_ema()
        logs["gen/total"], logs["batches_seen"] = total.detach(), torch.tensor(float(self.batches_seen))
        bs = batch["rgb"].shape[0]
        self.log_dict({f"train/{k}": v for k, v in logs.items()}, on_step=True, on_epoch=False, batch_size=bs)
        self.log("train/regression", total.detach(), prog_bar=True, on_step=True, on_epoch=False, batch_size=bs)

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        if not self.adversarial:
            return self.regression_step(batch)
        opt_g, opt_d = self.optimizers()
        real = real_motion(batch)
        enc = self.encoder(batch["rgb"])  # once per batch; critic steps reuse it detached
        enc = enc._replace(feature=self.scene_feature(enc.feature, batch))
        depth_det = enc.depth.detach() if enc.depth is not None else None
        cond = self._context(batch, enc.feature.detach(), depth_det)
        logs: dict[str, Tensor] = {}
        self.schedule_lrs(opt_g, opt_d, logs)

        self.toggle_optimizer(opt_d)
        for _ in range(int(self.hparams.optim["n_critic"])):
            c_total = self.critic_objective(batch, cond, real, logs)
            self._check_finite({"critic_loss": c_total})
            opt_d.zero_grad(set_to_none=True)
            self.manual_backward(c_total)
            opt_d.step()
        self.untoggle_optimizer(opt_d)

        self.toggle_optimizer(opt_g)
        if self.batches_seen < int(self.hparams.optim.get("critic_warmup") or 0):
            g_total = self.warmup_objective(batch, enc, logs)
        else:
            g_total = self.generator_objective(batch, enc, cond, logs)
        if g_total is not None:
            self._check_finite({"generator_loss": g_total})
            opt_g.zero_grad(set_to_none=True)
            self.manual_backward(g_total)
            opt_g.step()
        self.untoggle_optimizer(opt_g)

        self.batches_seen += 1
        self.update_ema()
        logs["critic/total"] = c_total.detach()
        logs["gen/total"] = torch.zeros((), device=self.device) if g_total is None else g_total.detach()
        logs["batches_seen"] = torch.tensor(float(self.batches_seen))
        bs = batch["rgb"].shape[0]
        self.log_dict({f"train/{k}": v for k, v in logs.items()}, on_step=True, on_epoch=False, batch_size=bs)
        wd = sum(logs[f"critic/{n}/wdist"] for n in self.critics)
        self.log("train/wdist", wd, prog_bar=True, on_step=True, on_epoch=False, batch_size=bs)

    # ---- validation ------------------------------------------------------------------------------------
    def on_validation_epoch_start(self) -> None:
        self._val = {"fake": [], "real": [], "apd": []}

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        K = int(self.hparams.val_samples)
        out = self.sample(batch, K, seed=int(self.hparams.seed) * 100003 + batch_idx)
        real = absolute(real_motion(batch), batch["start_root"])
        self._val["fake"].append(out["motion"][:, 0].float().cpu())
        self._val["real"].append(real.float().cpu())
        if K > 1:
            self._val["apd"] += [apd(out["motion"][i].flatten(1)) for i in range(out["motion"].shape[0])]
        if batch_idx == 0:
            self._log_samples(batch, out["motion"], real)

    def on_validation_epoch_end(self) -> None:
        if not self._val.get("fake"):
            return
        js, fps = self.js.name, self.fps
        fake, real = torch.cat(self._val["fake"]), torch.cat(self._val["real"])
        apds = torch.stack(self._val["apd"]) if self._val["apd"] else None
        if self._trainer is not None and self.trainer.world_size > 1:
            # under DDP each rank validated its own shard (DistributedSampler pads them to one
            # size): every rank computes the statistics of all shards, so all log the same numbers
            fake, real = (self.all_gather(x.to(self.device)).flatten(0, 1).cpu() for x in (fake, real))
            if apds is not None:
                apds = self.all_gather(apds.to(self.device)).flatten().cpu()
        fs = motion_statistics(fake, js, fps)
        rs = motion_statistics(real, js, fps)
        cmp = compare_statistics(fs, rs)
        gaps = [cmp[f"gap_{k}"] for k in ("speed", "turn_rate", "displacement", "bone_len", "jitter")]
        metrics = {f"val/{k}": v for k, v in cmp.items()}
        metrics["val/stat_gap"] = float(np.mean(gaps))
        if apds is not None:
            metrics["val/apd"] = float(apds.mean())
        gap = metrics.pop("val/stat_gap")
        self.log_dict(metrics, prog_bar=False)
        self.log("val/stat_gap", gap, prog_bar=True)

    def _log_samples(self, batch, fake: Tensor, real: Tensor) -> None:
        if self.trainer is None or getattr(self.trainer, "sanity_checking", False):
            return
        from sgm.viz import motion_gif, sample_sheet

        sample_dir = self.hparams.sample_dir
        tag = f"val_b{self.batches_seen:06d}"
        path = None if sample_dir is None else Path(sample_dir) / f"{tag}.png"
        rgb, K = batch["rgb"].float().cpu().numpy(), batch["intrinsics"].float().cpu().numpy()
        real_np, fake_np = real.float().cpu().numpy(), fake.float().cpu().numpy()
        img = sample_sheet(rgb, K, real_np, fake_np, self.js.name, path,
                           title=f"epoch {self.current_epoch}, batch {self.batches_seen}")
        wandb_loggers = [lg for lg in self.loggers if type(lg).__name__ == "WandbLogger"]
        for lg in self.loggers:
            if hasattr(lg, "log_image"):
                lg.log_image("val/samples", [img], step=self.global_step)
        if wandb_loggers and sample_dir is not None:
            import wandb

            gif = motion_gif(rgb[0], K[0], real_np[0], fake_np[0], self.js.name, Path(sample_dir) / f"{tag}.gif")
            for lg in wandb_loggers:
                lg.experiment.log({"val/samples_gif": wandb.Video(str(gif), format="gif"),
                                   "trainer/global_step": self.global_step})


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def describe(module: SGMModule) -> dict[str, int]:
    parts = {n: getattr(module, n) for n in module.generator_names}
    parts.update({f"critic_{k}": v for k, v in module.critics.items()})
    if hasattr(module, "judge"):
        parts["judge"] = module.judge
    return {k: count_parameters(v) for k, v in parts.items()}

