"""Build the synthetic benchmark: scenes -> views -> rendered condition frames -> motions -> files.

Seeds: every scene, view and sequence draws from its own ``numpy.random.SeedSequence`` keyed
by (seed, kind, indices), so the bytes written depend only on the seed and the preset, not on
the number of worker processes or the order in which they finish.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from sgm.data.format import Sequence, save_sequence
from sgm.data.io import SEQUENCE_DIR, atomic_output_dir, index_entry, write_index
from sgm.data.synth.motion import MotionSettings, generate_motion
from sgm.data.synth.render import render
from sgm.data.synth.scenes import Scene, View, generate_scene, generate_views
from sgm.skeleton import get_joint_set

log = logging.getLogger(__name__)


@dataclass
class SynthConfig:
    """Size of a synthetic benchmark. Split protocol (as GTA-IM in the paper): the first
    ``train_scenes`` scenes are training scenes, the rest are test scenes never seen in
    training; in training scenes the last view is held out as the "seen scene, new camera
    view" split ``test_view``; ``val`` sequences come from training views."""

    scenes: int = 10
    train_scenes: int = 7
    views: int = 3
    train_seqs_per_view: int = 10
    val_seqs_per_view: int = 1
    test_seqs_per_view: int = 3
    test_view_seqs: int = 3
    height: int = 180
    width: int = 320
    legs: tuple[int, int] = (3, 5)
    fps: float = 30.0
    joint_set: str = "GTA19"  # GTA19 | PROX16 (the GTA19 motion's shared joints)
    camera: str = "gta"  # gta: fov 50-70 deg | kinect: PROX's colour camera matrix, scaled
    depth_model: str = "exact"  # exact | kinect (sgm.data.synth.kinect)
    scene_key: int = 0  # offsets every scene's seeds: other scenes than the default preset's
    scene_prefix: str = "synth"
    # every training, test_view and test sequence seen from a camera of its own (views is then
    # ignored); a val sequence shares the view of the training sequence of its number
    view_per_sequence: bool = False


#: PROX's colour camera (calibration/Color.json, 1920x1080): fx, fy, cx, cy in OpenCV pixels.
PROX_COLOUR = (1060.53, 1060.39, 951.30, 536.77)
PROX_SIZE = (1080, 1920)


def kinect_intrinsics(height: int, width: int) -> np.ndarray:
    """PROX's colour camera matrix at height x width (this project's pixel centres: +0.5)."""
    fx, fy, cx, cy = PROX_COLOUR
    sx, sy = width / PROX_SIZE[1], height / PROX_SIZE[0]
    return np.array([[fx * sx, 0.0, (cx + 0.5) * sx], [0.0, fy * sy, (cy + 0.5) * sy], [0.0, 0.0, 1.0]])


PRESETS: dict[str, SynthConfig] = {
    "tiny": SynthConfig(scenes=3, train_scenes=2, views=2, train_seqs_per_view=2, val_seqs_per_view=1,
                        test_seqs_per_view=1, test_view_seqs=1, height=90, width=160, legs=(2, 3)),
    "default": SynthConfig(),
    # PROX-like (the fine-tuning target of Tables 3 and 4): 12 scenes of its own, 10 train / 2
    # test as the paper splits PROX, one Kinect per scene, PROX's camera matrix at 320x180,
    # Kinect-like depth (noise, holes), PROX16 joints, 30 fps.
    "prox_like": SynthConfig(scenes=12, train_scenes=10, views=1, train_seqs_per_view=5, val_seqs_per_view=1,
                             test_seqs_per_view=3, test_view_seqs=0, height=180, width=320, legs=(3, 5),
                             joint_set="PROX16", camera="kinect", depth_model="kinect", scene_key=1000,
                             scene_prefix="prox_like"),
    # many distinct condition images (the scene-awareness issue): 14 training rooms, every
    # sequence its own camera: 14 x 8 = 112 training images instead of the default's 14
    "views": SynthConfig(scenes=18, train_scenes=14, train_seqs_per_view=8, val_seqs_per_view=1,
                         test_seqs_per_view=6, test_view_seqs=2, view_per_sequence=True),
    "large": SynthConfig(scenes=40, train_scenes=30, views=4, train_seqs_per_view=16, val_seqs_per_view=2,
                         test_seqs_per_view=4, test_view_seqs=4, height=360, width=640, legs=(4, 6)),
}


@dataclass
class _SceneBundle:
    scene: Scene
    views: list[View]
    images: list[tuple[np.ndarray, np.ndarray]]


@dataclass
class _Job:
    scene: int
    view: int
    index: int
    split: str
    name: str = field(init=False)

    def __post_init__(self):
        self.name = f"synth_s{self.scene:03d}_v{self.view}_{self.split}_{self.index:03d}"


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, *key]))


def views_of_scene(i: int, cfg: SynthConfig) -> int:
    """How many camera views scene ``i`` has."""
    if not cfg.view_per_sequence:
        return cfg.views
    if i >= cfg.train_scenes:
        return cfg.test_seqs_per_view
    return cfg.train_seqs_per_view + cfg.test_view_seqs


def make_scene(seed: int, i: int, cfg: SynthConfig, render_images: bool = True) -> _SceneBundle:
    """Scene ``i`` with its views; ``render_images=False`` leaves the images to ``view_image``
    (many views: each worker renders the views of its own jobs)."""
    key = i + cfg.scene_key
    rng = _rng(seed, 0, key)
    scene = generate_scene(rng)
    K = kinect_intrinsics(cfg.height, cfg.width) if cfg.camera == "kinect" else None
    n = views_of_scene(i, cfg)
    views = generate_views(rng, scene, n, cfg.height, cfg.width, intrinsics=K, max_tries=max(200, 50 * n))
    images = [view_image(seed, key, k, scene, v, cfg) for k, v in enumerate(views)] if render_images else []
    return _SceneBundle(scene, views, images)


def view_image(seed: int, key: int, k: int, scene: Scene, v: View, cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """The RGB and depth of view ``k`` of the scene keyed ``key`` (seeded by them only)."""
    rgb, depth = render(scene.geometry, v.camera, v.world2cam, v.intrinsics, cfg.height, cfg.width,
                        _rng(seed, 2, key, k))
    if cfg.depth_model == "kinect":
        from sgm.data.synth.kinect import kinect_depth

        depth = kinect_depth(depth, _rng(seed, 3, key, k))
    return rgb, depth


def plan_jobs(cfg: SynthConfig) -> list[_Job]:
    if cfg.view_per_sequence:
        return _plan_view_per_sequence(cfg)
    jobs = []
    for s in range(cfg.scenes):
        for v in range(cfg.views):
            if s >= cfg.train_scenes:
                jobs += [_Job(s, v, q, "test") for q in range(cfg.test_seqs_per_view)]
            elif cfg.views > 1 and v == cfg.views - 1:
                jobs += [_Job(s, v, q, "test_view") for q in range(cfg.test_view_seqs)]
            else:
                jobs += [_Job(s, v, q, "train") for q in range(cfg.train_seqs_per_view)]
                jobs += [_Job(s, v, q, "val") for q in range(cfg.val_seqs_per_view)]
    return jobs


def _plan_view_per_sequence(cfg: SynthConfig) -> list[_Job]:
    """Training sequence q of a training scene on view q, its val sequence q on the same view,
    test_view sequence q on view train_seqs + q; test sequence q of a test scene on view q."""
    jobs = []
    for s in range(cfg.scenes):
        if s >= cfg.train_scenes:
            jobs += [_Job(s, q, q, "test") for q in range(cfg.test_seqs_per_view)]
            continue
        jobs += [_Job(s, q, q, "train") for q in range(cfg.train_seqs_per_view)]
        jobs += [_Job(s, q, q, "val") for q in range(min(cfg.val_seqs_per_view, cfg.train_seqs_per_view))]
        jobs += [_Job(s, cfg.train_seqs_per_view + q, q, "test_view") for q in range(cfg.test_view_seqs)]
    return jobs


_WORKER: dict[str, Any] = {}


def _init_worker(bundles, cfg, seed, root):
    _WORKER.update(bundles=bundles, cfg=cfg, seed=seed, root=root)


def _run_job(job: _Job) -> dict[str, Any]:
    w = _WORKER
    cfg: SynthConfig = w["cfg"]
    bundle: _SceneBundle = w["bundles"][job.scene]
    view = bundle.views[job.view]
    split_code = {"train": 0, "val": 1, "test": 2, "test_view": 3}[job.split]
    rng = _rng(w["seed"], 1, job.scene + cfg.scene_key, job.view, split_code, job.index)
    joints, actions, info = generate_motion(bundle.scene, view, rng,
                                            MotionSettings(legs=tuple(cfg.legs), fps=cfg.fps))
    if cfg.joint_set != "GTA19":  # the motion is made on GTA19; keep the joints both share
        src, dst = get_joint_set("GTA19"), get_joint_set(cfg.joint_set)
        joints = np.ascontiguousarray(joints[:, [src.index(n) for n in dst.names]])
    if bundle.images:
        rgb, depth = bundle.images[job.view]
    else:
        rgb, depth = view_image(w["seed"], job.scene + cfg.scene_key, job.view, bundle.scene, view, cfg)
    seq = Sequence(
        name=job.name, joints_world=joints, joint_set=cfg.joint_set, fps=cfg.fps,
        world2cam=view.world2cam.astype(np.float64), intrinsics=view.intrinsics.astype(np.float64),
        image_frames=np.array([-1], np.int32), rgb=rgb[None], depth=depth[None],
        scene_id=f"{cfg.scene_prefix}_scene_{job.scene:03d}", split=job.split, actions=actions,
        geometry=bundle.scene.geometry, camera=view.camera,
        meta={"source": "synth", "seed": w["seed"], "scene": job.scene, "view": job.view, **info},
    )
    file = f"{SEQUENCE_DIR}/{job.name}.npz"
    save_sequence(seq, Path(w["root"]) / file)
    return index_entry(seq, file) | {"legs": info["legs"], "cruise_speeds": info["cruise_speeds"],
                                     "scale": info["scale"]}


def build_synth(out: str | os.PathLike, preset: str = "default", seed: int = 0, workers: int | None = None,
                overwrite: bool = False, progress: bool = True, config: SynthConfig | None = None,
                summary: bool = True) -> dict[str, Any]:
    """Generate the benchmark into ``out`` (written to a temporary folder, then renamed)."""
    if config is None:
        if preset not in PRESETS:
            raise ValueError(f"unknown synthetic preset {preset!r}; choose one of {sorted(PRESETS)}")
        config = PRESETS[preset]
    cfg = config
    if not 0 < cfg.train_scenes <= cfg.scenes:
        raise ValueError(f"train_scenes must lie in [1, scenes={cfg.scenes}], got {cfg.train_scenes}")
    workers = workers or min(os.cpu_count() or 1, 8)
    jobs = plan_jobs(cfg)
    with atomic_output_dir(out, overwrite) as tmp:
        bundles = [make_scene(seed, i, cfg, render_images=not cfg.view_per_sequence)
                   for i in tqdm(range(cfg.scenes), desc="scenes", disable=not progress, leave=False)]
        entries: list[dict[str, Any]] = []
        bar = tqdm(total=len(jobs), desc="sequences", disable=not progress)
        if workers <= 1:
            _init_worker(bundles, cfg, seed, str(tmp))
            for job in jobs:
                entries.append(_run_job(job))
                bar.update()
        else:
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                     initargs=(bundles, cfg, seed, str(tmp))) as ex:
                for entry in ex.map(_run_job, jobs, chunksize=1):
                    entries.append(entry)
                    bar.update()
        bar.close()
        info = {"preset": preset, "seed": seed, "config": asdict(cfg)}
        write_index(tmp, "synth", entries, info)
        result = {"out": str(Path(out).resolve()), "sequences": len(entries)}
        result.update(finalize(tmp, summary))
    return result


def finalize(root: Path, summary: bool) -> dict[str, Any]:
    """Training-split normalisation statistics and (optionally) the summary, written into root."""
    from sgm.data.stats import compute_stats, save_stats

    out: dict[str, Any] = {}
    try:
        save_stats(root, compute_stats(root))
    except ValueError as e:  # e.g. a converted subset with no training split
        log.warning("no normalisation statistics written: %s", e)
    if summary:
        from sgm.data.summary import write_summary

        out["summary"] = write_summary(root)
    return out
