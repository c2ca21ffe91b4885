"""Evaluation speed of this checkout against an older revision, part by part, in one run.

    python benchmarks/eval_speed.py [--old 2cf8f44] [--parts fid,compute,collision,erd,eval,anchors]
        [--motions 10000] [--root data/synth_default] [--ckpt runs/main_job/checkpoints/final.ckpt]

Each part runs in a fresh subprocess whose ``PYTHONPATH`` is either this checkout or a temporary
git worktree of ``--old``, old then new, so both meet the same neighbours; every line printed is
JSON. Parts:

- ``fid``: Motion FID features of ``--motions`` 64-frame motions (real training windows + 2 cm
  noise) with the default bundle (3 extractors x 6 clip lengths) and ``compute()`` against a
  reference of 4000 training windows filled beforehand (not timed), each revision's defaults
  (new: bf16 features where the CPU runs bf16 natively, one thread); also the FID values, to check they agree within 1 %;
- ``collision``: the non-collision ratio of 10,000 walkers against 320x180-point clouds
  (``benchmarks/collision_speed.py``'s scene; new: two threads over chunks), with the counts;
- ``erd``: training the ERD bundle of ``--root`` (each revision's ``erd.workers``), and whether the
  two bundles' weights are bitwise the same;
- ``eval``: ``sgm-eval`` of ``--ckpt`` with ``--eval-windows`` windows x K = 5 on both test splits,
  this checkout both times: "old" with the speed options off (``SLOW_EVAL``: no feature thread,
  float32 features, no reference cache; the old revision cannot load today's checkpoints), "new"
  once with an empty reference cache and once with it filled;
- ``anchors``: the README's Motion FID sanity anchors (750 real test windows, 750 other training
  windows, those with shuffled joints and with joint noise of 1 / 2 / 5 / 15 cm, against 2000
  training windows) for the bundle each revision trained in ``erd`` (both measured by this
  checkout's code), so a faster bundle is seen to measure what the old one did.

Needs a quiet machine (no tests, helpers or probes on the cores); the ratios of one run are what
count. Prints a summary line per part at the end.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- one part, in-process
def _fid_part(root: str, motions: int, bundle_path: str) -> dict:
    import torch

    from sgm.metrics.erd import load_erd_bundle, load_window_motions
    from sgm.metrics.motion_fid import MotionFID

    torch.set_num_threads(1)
    bundle = load_erd_bundle(bundle_path)
    ref, _ = load_window_motions(root, "train", max_windows=4000, seed=0)
    fake, _ = load_window_motions(root, "train", max_windows=motions, seed=1)
    fake = torch.from_numpy(fake)
    fake = fake + 0.02 * torch.randn(fake.shape, generator=torch.Generator().manual_seed(0))
    params = inspect.signature(MotionFID).parameters
    # bf16 where the CPU runs it natively (what "auto" resolves to; spelled out for old revisions)
    native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    kw = {"amp": "bf16" if native else None} if "amp" in params else {}
    if "workers" in params:
        kw["workers"] = 2
    fid = MotionFID(bundle, **kw)
    for s in range(0, len(ref), 512):
        fid.update(torch.from_numpy(ref[s:s + 512]), real=True)
    t0 = time.perf_counter()
    for s in range(0, len(fake), 512):
        fid.update(fake[s:s + 512], real=False)
    t_feat = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = fid.compute()
    t_comp = time.perf_counter() - t0
    return {"part": "fid", "motions": int(len(fake)), "features_s": round(t_feat, 2), "compute_s": round(t_comp, 3),
            "total_s": round(t_feat + t_comp, 2), "amp": kw.get("amp"), "workers": kw.get("workers", 1),
            "fid_ave": float(res["ave"]),
            "fid": {k: float(v) for k, v in res["fid"].items()}}


def _collision_part(motions: int) -> dict:
    import numpy as np
    import torch

    sys.path.insert(0, str(REPO / "benchmarks"))
    from collision_speed import room_depth, walkers

    from sgm.metrics.collision import NonCollisionRatio, scene_points_from_depth

    torch.set_num_threads(1)
    depth, K = room_depth(seed=0)
    pts = scene_points_from_depth(depth, K)
    m = walkers(motions, 64, seed=0)
    kw = {"workers": 2} if "workers" in inspect.signature(NonCollisionRatio).parameters else {}
    metric = NonCollisionRatio(**kw)
    t0 = time.perf_counter()
    for lo in range(0, motions, 256):
        mb = m[lo:lo + 256]
        metric.update(torch.from_numpy(mb), [pts[:] for _ in range(len(mb))])
    res = metric.compute()
    return {"part": "collision", "motions": motions, "total_s": round(time.perf_counter() - t0, 2), **kw,
            "collision_free": np.asarray(metric.collision_free).tolist(), "non_collision_ave": float(res["mean"])}


def _erd_workers() -> dict:
    """The revision's own ``erd.workers`` (its configs/eval.yaml), 2 before that key existed but the
    argument did, nothing before the argument existed."""
    import sgm
    from sgm.metrics.erd import train_erd_bundle

    if "workers" not in inspect.signature(train_erd_bundle).parameters:
        return {}
    cfg = Path(sgm.__file__).resolve().parent.parent / "configs" / "eval.yaml"
    from omegaconf import OmegaConf

    workers = OmegaConf.select(OmegaConf.load(cfg), "erd.workers") if cfg.is_file() else None
    return {"workers": int(workers) if workers is not None else 2}


def _erd_part(root: str, out: str) -> dict:
    from sgm.metrics.erd import train_erd_bundle

    kw = _erd_workers()
    t0 = time.perf_counter()
    train_erd_bundle(root, path=out, progress=False, **kw)
    return {"part": "erd", "total_s": round(time.perf_counter() - t0, 1), **kw, "bundle": out}


def _anchors_part(root: str, bundle_path: str) -> dict:
    import torch

    from sgm.metrics.erd import load_erd_bundle, load_window_motions

    torch.set_num_threads(1)
    bundle = load_erd_bundle(bundle_path)
    train, _ = load_window_motions(root, "train", max_windows=2750, seed=0)
    test, _ = load_window_motions(root, "test", max_windows=750, seed=0)
    ref, held = torch.from_numpy(train[:2000]), torch.from_numpy(train[2000:])
    g = torch.Generator().manual_seed(0)
    perm = torch.randperm(held.shape[2], generator=g)
    sets = {"real test": torch.from_numpy(test), "other training half": held, "joints shuffled": held[:, :, perm]}
    for s in (0.01, 0.02, 0.05, 0.15):
        sets[f"noise {s:g} m"] = held + s * torch.randn(held.shape, generator=g)
    from sgm.metrics.motion_fid import extract_clip_features, motion_fid_from_features

    feats = {k: extract_clip_features(bundle, v, amp="auto") for k, v in {"ref": ref, **sets}.items()}
    out = {k: round(float(motion_fid_from_features(feats["ref"], feats[k])["ave"]), 2) for k in sets}
    return {"part": "anchors", "bundle": bundle_path, "fid_ave": out}


#: sgm-eval with the speed options off: the evaluation path of the old revision (which cannot load
#: today's checkpoints: it predates the EMA and the recipe options), except the skipped depth decoder.
SLOW_EVAL = ["feature_thread=false", "erd.amp=null", "cache_reference=false", "threads=null"]


def _eval_part(root: str, ckpt: str, windows: int, out: str, bundle_path: str, cold: bool, slow: bool) -> dict:
    from hydra import compose, initialize_config_dir

    from sgm import CONFIG_DIR
    from sgm.eval.evaluate import evaluate

    if cold:  # the new revision's reference cache lives beside the bundle
        for p in Path(bundle_path).parent.glob("fid_ref_*.pt"):
            p.unlink()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIG_DIR)):
        cfg = compose("eval", overrides=[f"ckpt={ckpt}", f"data.root={root}", f"erd.path={bundle_path}",
                                         f"out={out}", f"max_windows={windows}", "progress=false",
                                         # what the main job trains with (older checkpoints do not record it)
                                         "data.window_step=5", "data.crop_px=null"]
                      + (SLOW_EVAL if slow else []))
    t0 = time.perf_counter()
    res = evaluate(cfg)
    return {"part": "eval", "windows": windows, "total_s": round(time.perf_counter() - t0, 1), "cold": cold,
            "speed_options": not slow,
            "fid_ave": {s: r["generated"]["motion_fid"]["ave"] for s, r in res["splits"].items()},
            "seconds": {s: r.get("seconds") for s, r in res["splits"].items()}}


def _run_part(args: argparse.Namespace) -> dict:
    if args.part == "fid":
        return _fid_part(args.root, args.motions, args.bundle)
    if args.part == "collision":
        return _collision_part(args.motions)
    if args.part == "erd":
        return _erd_part(args.root, args.out)
    if args.part == "anchors":
        return _anchors_part(args.root, args.bundle)
    if args.part == "eval":
        return _eval_part(args.root, args.ckpt, args.eval_windows, args.out, args.bundle, args.cold, args.slow)
    raise SystemExit(f"eval_speed.py: error: unknown part {args.part!r}")


# ----------------------------------------------------------------------------------------- driver
def _same_weights(a: str, b: str) -> bool:
    """Whether two ERD bundle files hold bitwise the same extractors."""
    import torch

    from sgm.metrics.erd import load_erd_bundle

    x, y = load_erd_bundle(a), load_erd_bundle(b)
    if x.lengths != y.lengths:
        return False
    return all(torch.equal(p, q) for L in x.lengths
               for p, q in zip(x.models[L].state_dict().values(), y.models[L].state_dict().values()))


def _spawn(tree: Path, part: str, extra: list[str], env: dict) -> dict:
    cmd = [sys.executable, str(REPO / "benchmarks" / "eval_speed.py"), "--part", part, *extra]
    e = dict(env, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=REPO, env=e, capture_output=True, text=True)
    if p.returncode:
        return {"part": part, "error": (p.stderr.strip().splitlines() or ["?"])[-1], "wall_s": time.perf_counter() - t0}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="2cf8f44")
    ap.add_argument("--parts", default="fid,collision,erd,anchors,eval")
    ap.add_argument("--root", default="data/synth_default")
    ap.add_argument("--ckpt", default="runs/main_job/checkpoints/final.ckpt", help="checkpoint for the eval part")
    ap.add_argument("--motions", type=int, default=10_000)
    ap.add_argument("--eval-windows", type=int, default=500)
    ap.add_argument("--old-eval-windows", type=int, default=None,
                    help="windows of the old revision's sgm-eval (default --eval-windows; fewer to save time: "
                         "the per-window ratio is then what compares)")
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--bundle", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--cold", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--slow", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.part:
        print(json.dumps(_run_part(args)))
        return
    root = str((REPO / args.root).resolve())
    bundle = str(Path(root) / "erd" / "erd_bundle.pt")
    if not Path(bundle).is_file():
        raise SystemExit(f"eval_speed.py: error: no ERD bundle at {bundle} (sgm-eval task=train_erd data.root={root})")
    work = Path(tempfile.mkdtemp(prefix="sgm_eval_speed_"))
    old_tree = work / "old"
    subprocess.run(["git", "worktree", "add", "--detach", str(old_tree), args.old], cwd=REPO, check=True,
                   capture_output=True)
    env = dict(os.environ, WANDB_MODE="disabled", MPLBACKEND="Agg")
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    print(json.dumps({"new": rev, "old": args.old, "machine": os.uname().nodename, "cpus": os.cpu_count(),
                      "started": time.strftime("%Y-%m-%d %H:%M:%S")}))
    results: dict[str, dict[str, dict]] = {}
    try:
        parts = args.parts.split(",")
        for part in parts:
            for name, tree in (("old", old_tree), ("new", REPO)):
                if part in ("anchors", "eval"):  # anchors: the bundles differ, not the code measuring them;
                    tree = REPO                    # eval: the old revision cannot load today's checkpoints
                extra = ["--root", root, "--motions", str(args.motions), "--bundle", bundle]
                if part == "erd":
                    extra += ["--out", str(work / f"erd_{name}.pt")]
                if part == "anchors":
                    b = work / f"erd_{name}.pt"
                    extra[-1] = str(b if b.is_file() else bundle)
                if part == "eval":
                    # a copy of the bundle per revision, so caches cannot cross over
                    b = work / f"eval_{name}" / "erd_bundle.pt"
                    b.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(bundle, b)
                    nw = args.old_eval_windows if name == "old" and args.old_eval_windows else args.eval_windows
                    extra = ["--root", root, "--ckpt", str((REPO / args.ckpt).resolve()), "--bundle", str(b),
                             "--eval-windows", str(nw), "--out", str(work / f"eval_{name}" / "out")]
                    if name == "old":
                        extra.append("--slow")
                    if name == "new":
                        r = _spawn(tree, part, extra + ["--cold"], env)
                        print(json.dumps({"revision": name, **r}))
                        results.setdefault(part + "_cold", {})[name] = r
                r = _spawn(tree, part, extra, env)
                print(json.dumps({"revision": name, **r}))
                results.setdefault(part, {})[name] = r
        for part, rr in results.items():
            o, n = rr.get("old", {}), rr.get("new", {})
            line = {"part": part, "old_s": o.get("total_s"), "new_s": n.get("total_s")}
            if o.get("total_s") and n.get("total_s") and o.get("windows") == n.get("windows"):
                line["speedup"] = round(o["total_s"] / n["total_s"], 2)
            if part.startswith("eval"):  # the reference is a fixed cost: no per-window scaling
                line["windows"] = [o.get("windows"), n.get("windows")]
            if part == "fid" and "fid_ave" in o and "fid_ave" in n:
                line["fid_ave_rel_diff"] = round(abs(n["fid_ave"] - o["fid_ave"]) / o["fid_ave"], 5)
                line["compute_s"] = [o.get("compute_s"), n.get("compute_s")]
            if part == "collision":
                line["counts_identical"] = o.get("collision_free") == n.get("collision_free")
            if part == "erd" and o.get("bundle") and n.get("bundle"):
                line["weights_identical"] = _same_weights(o["bundle"], n["bundle"])
            print(json.dumps({"summary": line}))
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(old_tree)], cwd=REPO, capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
