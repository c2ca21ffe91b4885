"""``sgm-data``: build the synthetic benchmark or convert GTA-IM / PROX into the canonical format."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from sgm import CONFIG_DIR
from sgm.cli.common import hydra_cli, one_line_errors

log = logging.getLogger("sgm-data")
SOURCES = ("synth", "gta_im", "prox")


def check_data_config(cfg: DictConfig) -> Path:
    """Every check that needs no building (the CLI runs it before Hydra starts); returns ``out``."""
    from sgm.data.io import check_replaceable
    from sgm.training.checks import check_creatable, get_checked

    if cfg.source not in SOURCES:
        raise ValueError(f"source={cfg.source!r} is not a known data source; choose one of {', '.join(SOURCES)}")
    if cfg.out is None:
        raise ValueError("out is required: the folder to write the processed dataset to")
    out = Path(str(cfg.out))
    if out.exists() and not cfg.overwrite:
        raise FileExistsError(f"out={out} already exists (add overwrite=true to replace it)")
    if out.exists():
        check_replaceable(out.resolve())
    check_creatable(out.resolve(), "out")
    get_checked(cfg, "seed", int)
    get_checked(cfg, "workers", int, 1, nullable=True)
    if cfg.source == "synth":
        from sgm.data.synth.build import PRESETS

        if cfg.preset not in PRESETS:
            raise ValueError(f"preset={cfg.preset!r} is not a synthetic preset; choose one of {', '.join(PRESETS)}")
    elif cfg.source == "prox":
        if cfg.raw is None:
            raise ValueError("raw is required for source=prox: the PROX root (calibration/, recordings/, ...)")
        if not Path(str(cfg.raw)).exists():
            raise FileNotFoundError(f"raw={cfg.raw} does not exist")
    else:
        if cfg.raw is None:
            raise ValueError("raw is required for source=gta_im: the folder holding the GTA-IM sequences")
        if not Path(str(cfg.raw)).exists():
            raise FileNotFoundError(f"raw={cfg.raw} does not exist")
        get_checked(cfg, "gta_im.height", int, 1, nullable=True)
        get_checked(cfg, "gta_im.window_step", int, 1)
        get_checked(cfg, "gta_im.min_frames", int, 1)
        get_checked(cfg, "gta_im.fps", float, 0, above=True)
    return out


def _overwrite(cfg: DictConfig) -> bool | str:
    """``overwrite`` as the writers take it: ``"all"`` also replaces the ERD bundle (keep_erd=false)."""
    return bool(cfg.overwrite) and (True if cfg.get("keep_erd", True) else "all")


def run_data(cfg: DictConfig) -> dict:
    """Build/convert as ``cfg`` says (the same function the CLI and the tests call)."""
    out = check_data_config(cfg)
    if cfg.source == "synth":
        from sgm.data.synth.build import PRESETS, build_synth

        if cfg.preset not in PRESETS:
            raise ValueError(f"preset={cfg.preset!r} is not a synthetic preset; choose one of {', '.join(PRESETS)}")
        result = build_synth(out, preset=cfg.preset, seed=int(cfg.seed), workers=cfg.workers,
                             overwrite=_overwrite(cfg), progress=bool(cfg.progress),
                             summary=bool(cfg.summary))
    elif cfg.source == "prox":
        from sgm.data.prox import convert_prox
        from sgm.data.synth.build import finalize

        if cfg.raw is None:
            raise ValueError("raw is required for source=prox: the PROX root (calibration/, recordings/, ...)")
        p = cfg.prox
        recs = OmegaConf.to_container(p.recordings) if p.recordings is not None else None
        result = convert_prox(Path(str(cfg.raw)), out, smplx_dir=p.smplx_dir, joints_dir=p.joints_dir,
                              height=p.height, window_step=p.window_step, min_frames=p.min_frames,
                              splits=OmegaConf.to_container(p.splits) or None, split_file=p.split_file,
                              default_split=p.default_split, recordings=recs,
                              overwrite=_overwrite(cfg), progress=bool(cfg.progress))
        result.update(finalize(out, bool(cfg.summary)))
    else:
        from sgm.data.gta_im import convert_gta_im
        from sgm.data.synth.build import finalize

        if cfg.raw is None:
            raise ValueError("raw is required for source=gta_im: the folder holding the GTA-IM sequences")
        g = cfg.gta_im
        result = convert_gta_im(Path(str(cfg.raw)), out, height=g.height, window_step=g.window_step,
                                splits=OmegaConf.to_container(g.splits) or None, default_split=g.default_split,
                                overwrite=_overwrite(cfg), progress=bool(cfg.progress), fps=g.fps,
                                min_frames=g.min_frames, scenes=g.get("scenes"),
                                split_file=g.get("split_file"))
        result.update(finalize(out, bool(cfg.summary)))
    if "summary" in result:
        for split, s in result["summary"]["splits"].items():
            log.info("%-9s %4d sequences %7d frames %6d windows | walking speed p50 %.2f m/s",
                     split, s["sequences"], s["frames"], s["windows"],
                     s["walking_speed_m_s"].get("p50", float("nan")))
        log.info("summary: %s  contact sheet: %s", out / "summary.json", out / "contact_sheet.png")
    return result


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="data")
@one_line_errors("sgm-data")
def _main(cfg: DictConfig) -> None:
    try:
        result = run_data(cfg)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the temporary folder is already removed
        print(f"sgm-data: interrupted; out={cfg.out} was left as it was", file=sys.stderr)
        sys.exit(130)
    print(json.dumps({k: v for k, v in result.items() if k != "summary"}, default=str))


def main(argv: list[str] | None = None) -> None:
    hydra_cli("sgm-data", "data", _main, argv, check_data_config)


if __name__ == "__main__":
    main()
