"""Helpers shared by the test files (configs, a GAN-step recorder, synthetic bodies, sweep files)."""

import os
import sys

import lightning as L
import numpy as np
import torch
import yaml

from sgm.config import compose
from sgm.data.synth.body import BodyControls, BodyShape, build_joints
from sgm.geometry import look_at_world2cam, transform_points

# Small networks so that CPU tests take seconds.
SMALL = [
    "model.feat_dim=32", "model.latent_channels=8", "model.hidden=32", "model.joint_hidden=40",
    "model.critic_hidden=16", "model.scene_encoder.decoder_width=8", "data.crop_size=32",
    "data.batch_size=4", "logger=none", "trainer.enable_progress_bar=false", "trainer.precision=32-true",
]


def compose_cfg(root, tmp_path, *overrides):
    """train.yaml on the data root ``root`` with the small networks, run_dir under ``tmp_path``."""
    return compose("train", [f"data.root={root}", f"run_dir={tmp_path}/run", *SMALL, *overrides])


def eval_cfg(*overrides):
    return compose("eval", list(overrides))


class _Recorder(torch.optim.Adam):
    """Adam that records which module parameters each step changed."""

    log: list = []

    def __init__(self, params, module, tag, **kw):
        super().__init__(params, **kw)
        self.module, self.tag = module, tag

    def step(self, closure=None):
        before = {n: p.detach().clone() for n, p in self.module.named_parameters()}
        out = super().step(closure)
        changed = {n for n, p in self.module.named_parameters() if not torch.equal(before[n], p.detach())}
        _Recorder.log.append((self.tag, changed))
        return out


def record_gan_steps(module) -> None:
    """Give ``module`` a generator and a critic ``_Recorder`` (tags g, d) and clear the log."""

    def configure_optimizers():
        gen = [p for n, p in module.named_parameters() if not n.startswith(("critics.", "ema."))]
        return [_Recorder(gen, module, "g", lr=1e-3, betas=(0.5, 0.999)),
                _Recorder(module.critics.parameters(), module, "d", lr=1e-3, betas=(0.5, 0.999))]

    module.configure_optimizers = configure_optimizers
    _Recorder.log = []


#: a camera looking down at the scene from 2.5 m, yawed: the floor is not a camera axis plane
W2C = look_at_world2cam(np.array([0.3, -0.4, 2.5]), 35.0, 30.0)


def standing(T, xy=(2.0, 2.0), heading=0.0, left=None, right=None):
    """A standing GTA19 body (T, 19, 3), world frame (z up, floor z = 0), scale 1, ankles at
    0.08 m above the floor (the soles on it) unless ``left`` / ``right`` (T, 3) ankle targets."""
    shape = BodyShape(1.0)
    c, s = np.cos(heading), np.sin(heading)
    lat = np.array([-s, c, 0.0]) * shape.hip_half_width
    base = np.array([xy[0], xy[1], shape.ankle_height])
    ankles = np.stack([np.tile(base + lat, (T, 1)) if left is None else left,
                       np.tile(base - lat, (T, 1)) if right is None else right], axis=1)
    ctrl = BodyControls(pelvis=np.tile([xy[0], xy[1], shape.standing_pelvis_height], (T, 1)),
                        heading=np.full(T, heading), lean=np.full(T, 0.04), ankles=ankles,
                        arm_swing=np.zeros((T, 2)), elbow_flex=np.full((T, 2), 0.15), torso_twist=np.zeros(T))
    return build_joints(ctrl, shape)


def to_cam(world, W=W2C):
    return torch.from_numpy(transform_points(W, world))


def write_sweep(tmp_path, tiny_synth, tiny_erd, name="tiny", base_extra=(), **extra):
    """A tiny sweep file: 3-batch trials with a validation every 2 batches. The quick validation
    samples 4 windows x 2 (not the default 128 x 3, which was a third of a trial's time on a
    slow CPU) with the tiny ERD bundle, so trials still log val/fid_ave and diversity."""
    spec = {
        "name": name,
        "base": [f"data.root={tiny_synth}", *[s for s in SMALL if not s.startswith("logger=")], "logger=wandb",
                 "max_batches=3", "trainer.val_check_interval=2", "trainer.limit_val_batches=1", "sample_sheet=false",
                 "quick_eval.windows=4", "quick_eval.num_samples=2", "quick_eval.reference_windows=48",
                 f"quick_eval.bundle_path={tiny_erd}", *base_extra],
        "grid": {"ablation": ["m", "mdpc"], "seed": [0]},
        "objective": {"metric": "test/fid_ave", "direction": "minimize"},
        "eval": {"splits": ["test"], "max_windows": 6, "num_samples": 2, "reference_windows": 48, "controls.rows": [],
                 "erd.path": str(tiny_erd), "erd.lengths": [16, 32]},
        "dir": str(tmp_path / "sweep"),
    }
    spec.update(extra)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def states(study):
    return [t.state for t in study.get_trials(deepcopy=False)]


def _sweep_cmd(path, *extra):
    return [sys.executable, "-m", "sgm.cli.sweep", str(path), *extra]


def _env():
    return dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline", WANDB_SILENT="true")



class CountBatches(L.Callback):
    """A tiny Lightning callback for the callbacks-from-config test (``_target_: helpers.CountBatches``):
    writes how many training batches ended (and its ``tag``) to ``path`` when training ends."""

    def __init__(self, path, tag="x"):
        self.path, self.tag, self.n = str(path), str(tag), 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.n += 1

    def on_train_end(self, trainer, pl_module):
        with open(self.path, "w") as f:
            f.write(f"{self.n} {self.tag}")
