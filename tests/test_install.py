"""A non-editable ``pip install .`` into a fresh virtual environment ships the top-level
``configs/`` inside the package (pyproject's package-dir mapping): the installed ``sgm-train``
(not this checkout) trains from an unrelated folder. An editable install of the same sources
reads the checkout's ``configs/`` itself."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from helpers import SMALL

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_non_editable_install_trains_from_an_unrelated_folder(tiny_synth, tmp_path):
    # the sources as a user gets them (no build leftovers of this checkout)
    src = tmp_path / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / f, src / f)
    for d in ("sgm", "configs"):
        shutil.copytree(REPO / d, src / d, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    # a fresh venv; its dependencies (torch, lightning, ...) come from this interpreter's
    # site-packages through a .pth line: site processes .pth files only in site directories, so
    # this environment's own sgm (an editable install) stays invisible there
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    vpy = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    site = subprocess.run([str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True, env=env).stdout.strip()
    deps = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    Path(site, "_sgm_test_dependencies.pth").write_text("\n".join(deps) + "\n")
    p = subprocess.run([str(vpy), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--no-build-isolation",
                        "--ignore-installed", str(src)], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run([str(vpy), "-c", "import sgm; print(sgm.__file__); print(sgm.CONFIG_DIR)"], cwd=elsewhere,
                           check=True, capture_output=True, text=True, env=env).stdout.split()
    assert all(Path(w).is_relative_to(Path(site)) for w in where), where  # the installed package, not the checkout
    assert (Path(where[1]) / "train.yaml").is_file() and (Path(where[1]) / "ablation" / "mdpc.yaml").is_file()
    run = elsewhere / "run"
    p = subprocess.run([str(venv / "bin" / "sgm-train"), f"data.root={tiny_synth}", f"run_dir={run}", "debug=fdr",
                        "ablation=md", *SMALL], cwd=elsewhere, capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["batches_seen"] == 1 and out["run_dir"] == str(run)
    assert (run / ".hydra" / "config.yaml").is_file()

    # an editable install of the same sources: the package is the checkout's, its configs are the
    # top-level configs/ (no copy), and a composed config reads them
    p = subprocess.run([str(vpy), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--no-build-isolation",
                        "-e", str(src)], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    probe = ("import sgm; from sgm.config import compose; print(sgm.__file__); print(sgm.CONFIG_DIR); "
             "print(compose('train', ['ablation=md']).ablation.name)")
    where = subprocess.run([str(vpy), "-c", probe], cwd=elsewhere, check=True, capture_output=True, text=True,
                           env=env).stdout.split()
    assert where == [str(src / "sgm" / "__init__.py"), str(src / "configs"), "md"], where
