"""``sgm-fig7`` / ``python -m sgm.cli.fig7``: the paper's Fig. 7 from checkpoints (sgm.eval.fig7)."""

from __future__ import annotations

import json

import hydra
from omegaconf import DictConfig

from sgm import CONFIG_DIR
from sgm.cli.common import one_line_errors


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="fig7")
@one_line_errors("sgm-fig7")
def main(cfg: DictConfig) -> None:
    from sgm.eval.fig7 import fig7

    d = cfg.data
    res = fig7(list(cfg.ckpts or []), None if cfg.names is None else [str(n) for n in cfg.names], d.root, cfg.out,
               split=str(cfg.split), num_samples=int(cfg.num_samples), max_windows=int(cfg.max_windows),
               seed=int(cfg.seed), batch_size=int(cfg.batch_size),
               window_step=None if d.window_step is None else int(d.window_step),
               crop_px=None if d.crop_px is None else int(d.crop_px), progress=bool(cfg.progress))
    for r in res["rows"]:
        c = r["curve"]
        print(f"{r['name']}: std at the last frame {c[-1]:.4f} m, mean over time {sum(c) / len(c):.4f} m "
              f"({r['windows']} windows)")
    print(json.dumps({"png": res["png"]}))


if __name__ == "__main__":
    main()
